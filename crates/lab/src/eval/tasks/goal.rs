//! Goal reaching: sampled paths to goal cells, their success rate, end distance, Diversity and
//! per-cell MMod.

use std::collections::BTreeSet;

use motionglot_core::model::bundle::MotionTokenizer;
use motionglot_core::model::template::Task;
use motionglot_core::motion::robot::{integrate, BodyVelocity, Pose2};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{percent, through_robot_tokenizer};
use crate::eval::metrics::{self, mmod, Standardizer};
use crate::eval::report::GoalReport;
use crate::eval::robot_checks::robot_features;
use crate::eval::runner::{Job, Prompt, Sample};
use crate::eval::{phase_seed, Context, EvalData, Phase};

pub(in crate::eval) fn goal_reaching(cx: &Context, data: &EvalData) -> GoalReport {
    let grid = &cx.bundle.config.goal_grid;
    // Cells are re-derived from the end poses with the bundle's grid.
    let goals: Vec<(u32, &crate::data::GoalSample)> = data
        .goals
        .iter()
        .filter_map(|g| grid.cell_of(g.end.x, g.end.y).map(|c| (c, g)))
        .collect();
    let held_out: BTreeSet<u32> = goals
        .iter()
        .filter(|(_, g)| g.held_out_cell)
        .map(|(c, _)| *c)
        .collect();
    let seen: BTreeSet<u32> = goals
        .iter()
        .map(|(c, _)| *c)
        .filter(|c| !held_out.contains(c))
        .collect();
    let cells = draw_cells(
        &held_out,
        &seen,
        cx.options.goal_cells,
        phase_seed(cx.options.seed, Phase::GoalCells, 0),
    );
    let per_cell = if cells.is_empty() {
        0
    } else {
        cx.options.goal_samples
    };
    cx.note(&format!(
        "goal reaching: {} cells x {per_cell}",
        cells.len()
    ));
    let chosen: BTreeSet<u32> = cells.iter().copied().collect();
    let real: Vec<Vec<f64>> = goals
        .iter()
        .filter(|(c, _)| chosen.contains(c))
        .map(|(_, g)| robot_features(&g.velocities, cx.fps))
        .collect();
    let scaler = Standardizer::fit(&real);
    let standardise = |f: &[f64]| scaler.as_ref().map_or_else(|| f.to_vec(), |s| s.apply(f));
    let sample = |replan_tokens| {
        let jobs: Vec<Job> = cells
            .iter()
            .enumerate()
            .map(|(i, &cell)| Job {
                task: Task::Goal,
                input: Prompt::GoalCell {
                    cell,
                    replan_tokens,
                },
                samples: per_cell,
                seed: phase_seed(cx.options.seed, Phase::Goal, i),
                sampling: cx.options.sampling,
                best_of: 1,
            })
            .collect();
        let label = match replan_tokens {
            Some(0) => "goal reaching, open loop",
            _ => "goal reaching",
        };
        score(cx, &cells, &held_out, &cx.run(&jobs, label), &standardise)
    };
    let planned = sample(None);
    let open_loop = sample(Some(0));
    let real: Vec<Vec<f64>> = real.iter().map(|f| standardise(f)).collect();
    let round_trip = round_trip(cx, goals.iter().filter(|(c, _)| chosen.contains(c)));
    GoalReport {
        cells: cells.len(),
        samples_per_cell: per_cell,
        replan_tokens: cx.bundle.config.motion.goal_replan_tokens,
        samples: planned.samples,
        failed: planned.failed,
        success: planned.success,
        held_out_cells: cells.iter().filter(|c| held_out.contains(c)).count(),
        success_held_out_cells: planned.success_held_out_cells,
        success_seen_cells: planned.success_seen_cells,
        mean_end_distance_m: planned.mean_end_distance_m,
        mean_duration_s: planned.mean_duration_s,
        open_loop_success: open_loop.success,
        open_loop_success_held_out_cells: open_loop.success_held_out_cells,
        open_loop_mean_end_distance_m: open_loop.mean_end_distance_m,
        diversity: cx.diversity(&planned.features, 3),
        real_diversity: cx.diversity(&real, 4),
        mmod: mmod(&planned.groups),
        round_trip_success: round_trip.success,
        round_trip_end_error_m: round_trip.end_error_m,
    }
}

/// Success and end distance of one way of sampling, with the samples' standardised features
/// (overall and per cell) for Diversity and MMod.
struct Scored {
    samples: usize,
    failed: usize,
    success: Option<f64>,
    success_held_out_cells: Option<f64>,
    success_seen_cells: Option<f64>,
    mean_end_distance_m: Option<f64>,
    mean_duration_s: Option<f64>,
    features: Vec<Vec<f64>>,
    groups: Vec<Vec<Vec<f64>>>,
}

fn score(
    cx: &Context,
    cells: &[u32],
    held_out: &BTreeSet<u32>,
    results: &[Vec<crate::eval::runner::Outcome>],
    standardise: &dyn Fn(&[f64]) -> Vec<f64>,
) -> Scored {
    let grid = &cx.bundle.config.goal_grid;
    let (mut reached, mut failed, mut total) = (0, 0, 0);
    let (mut reached_held_out, mut total_held_out) = (0, 0);
    let (mut distances, mut durations) = (Vec::new(), Vec::new());
    let mut features = Vec::new();
    let mut groups = Vec::new();
    for (&cell, outs) in cells.iter().zip(results) {
        let centre = grid.cell_center(cell).ok();
        let mut group = Vec::new();
        let is_held_out = held_out.contains(&cell);
        for out in outs {
            total += 1;
            total_held_out += usize::from(is_held_out);
            let Ok(Sample::Robot(s)) = out else {
                failed += 1;
                continue;
            };
            let hit = usize::from(s.goal.as_ref().is_some_and(|g| g.reached));
            reached += hit;
            reached_held_out += if is_held_out { hit } else { 0 };
            if let Some((x, y)) = centre {
                let d = f64::from(s.end_pose.x - x).hypot(f64::from(s.end_pose.y - y));
                if d.is_finite() {
                    distances.push(d);
                }
            }
            durations.push(f64::from(s.duration_s));
            let f = standardise(&robot_features(&s.velocities, cx.fps));
            features.push(f.clone());
            group.push(f);
        }
        groups.push(group);
    }
    Scored {
        samples: total,
        failed,
        success: percent(reached, total),
        success_held_out_cells: percent(reached_held_out, total_held_out),
        success_seen_cells: percent(reached - reached_held_out, total - total_held_out),
        mean_end_distance_m: metrics::mean(&distances),
        mean_duration_s: metrics::mean(&durations),
        features,
        groups,
    }
}

struct RoundTrip {
    success: Option<f64>,
    end_error_m: Option<f64>,
}

/// Real goal paths after a round trip through the bundle's robot VQ-VAE (encode, decode,
/// integrate): the % that still end in their cell (a path the VQ-VAE cannot take counts as a
/// miss) and how far from the real end they end on average. What the tokenizer alone does to a
/// path: real ends lie anywhere in their cell, so even a small error takes those near an edge
/// out of it.
fn round_trip<'a>(
    cx: &Context,
    goals: impl Iterator<Item = &'a (u32, &'a crate::data::GoalSample)>,
) -> RoundTrip {
    let robot = &cx.bundle.robot;
    let grid = &cx.bundle.config.goal_grid;
    let (mut reached, mut total, mut errors) = (0, 0, Vec::new());
    for (cell, goal) in goals {
        total += 1;
        let Some(end) = round_trip_end(robot, &goal.velocities, cx.fps) else {
            continue;
        };
        reached += usize::from(grid.cell_of(end.x, end.y) == Some(*cell));
        errors.push(f64::from(end.x - goal.end.x).hypot(f64::from(end.y - goal.end.y)));
    }
    RoundTrip {
        success: percent(reached, total),
        end_error_m: metrics::mean(&errors),
    }
}

fn round_trip_end(robot: &MotionTokenizer, velocities: &[BodyVelocity], fps: f32) -> Option<Pose2> {
    let decoded = through_robot_tokenizer(robot, velocities)?;
    integrate(&decoded, fps, Pose2::default())
        .ok()?
        .last()
        .copied()
}

/// `count` cells: half of them (as far as there are) test-only goals, the rest seen ones, each
/// half drawn at random, so that a split with held-out cells reports both kinds.
fn draw_cells(held_out: &BTreeSet<u32>, seen: &BTreeSet<u32>, count: usize, seed: u64) -> Vec<u32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut held_out: Vec<u32> = held_out.iter().copied().collect();
    let mut seen: Vec<u32> = seen.iter().copied().collect();
    held_out.shuffle(&mut rng);
    seen.shuffle(&mut rng);
    let from_held_out = count
        .div_ceil(2)
        .max(count.saturating_sub(seen.len()))
        .min(held_out.len());
    let from_seen = (count - from_held_out).min(seen.len());
    held_out.truncate(from_held_out);
    held_out.extend_from_slice(&seen[..from_seen]);
    held_out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drawn_cells_mix_held_out_and_seen_cells() {
        let held: BTreeSet<u32> = (0..10).collect();
        let seen: BTreeSet<u32> = (100..200).collect();
        let cells = draw_cells(&held, &seen, 6, 1);
        assert_eq!(cells.len(), 6);
        assert_eq!(cells.iter().filter(|c| held.contains(c)).count(), 3);
        let only_seen = draw_cells(&BTreeSet::new(), &seen, 6, 1);
        assert_eq!(only_seen.len(), 6);
        let few_seen: BTreeSet<u32> = (100..102).collect();
        let cells = draw_cells(&held, &few_seen, 6, 1);
        assert_eq!(cells.iter().filter(|c| held.contains(c)).count(), 4);
        assert_eq!(draw_cells(&held, &seen, 200, 1).len(), 110);
        let unique: BTreeSet<u32> = draw_cells(&held, &seen, 50, 2).into_iter().collect();
        assert_eq!(unique.len(), 50);
    }
}
