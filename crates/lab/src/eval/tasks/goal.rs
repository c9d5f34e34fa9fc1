//! Goal reaching: sampled paths to goal cells, their success rate, end distance, Diversity and
//! per-cell MMod.

use std::collections::BTreeSet;

use motionglot_core::model::template::Task;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::percent;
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
    let distinct: BTreeSet<u32> = goals.iter().map(|(c, _)| *c).collect();
    let mut cells: Vec<u32> = distinct.into_iter().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(phase_seed(cx.options.seed, Phase::GoalCells, 0));
    cells.shuffle(&mut rng);
    cells.truncate(cx.options.goal_cells);
    let per_cell = if cells.is_empty() {
        0
    } else {
        cx.options.goal_samples
    };
    cx.note(&format!(
        "goal reaching: {} cells x {per_cell}",
        cells.len()
    ));
    let jobs: Vec<Job> = cells
        .iter()
        .enumerate()
        .map(|(i, &cell)| Job {
            task: Task::Goal,
            input: Prompt::GoalCell(cell),
            samples: per_cell,
            seed: phase_seed(cx.options.seed, Phase::Goal, i),
            sampling: cx.options.sampling,
        })
        .collect();
    let results = cx.run(&jobs, "goal reaching");
    let chosen: BTreeSet<u32> = cells.iter().copied().collect();
    let real: Vec<Vec<f64>> = goals
        .iter()
        .filter(|(c, _)| chosen.contains(c))
        .map(|(_, g)| robot_features(&g.velocities, cx.fps))
        .collect();
    let scaler = Standardizer::fit(&real);
    let standardise = |f: &[f64]| scaler.as_ref().map_or_else(|| f.to_vec(), |s| s.apply(f));
    let (mut reached, mut failed, mut total) = (0, 0, 0);
    let mut distances = Vec::new();
    let mut all = Vec::new();
    let mut groups = Vec::new();
    for (&cell, outs) in cells.iter().zip(&results) {
        let centre = grid.cell_center(cell).ok();
        let mut group = Vec::new();
        for out in outs {
            total += 1;
            let Ok(Sample::Robot(s)) = out else {
                failed += 1;
                continue;
            };
            reached += usize::from(s.goal.as_ref().is_some_and(|g| g.reached));
            if let Some((x, y)) = centre {
                let d = f64::from(s.end_pose.x - x).hypot(f64::from(s.end_pose.y - y));
                if d.is_finite() {
                    distances.push(d);
                }
            }
            let f = standardise(&robot_features(&s.velocities, cx.fps));
            all.push(f.clone());
            group.push(f);
        }
        groups.push(group);
    }
    let real: Vec<Vec<f64>> = real.iter().map(|f| standardise(f)).collect();
    GoalReport {
        cells: cells.len(),
        samples_per_cell: per_cell,
        samples: total,
        failed,
        success: percent(reached, total),
        mean_end_distance_m: metrics::mean(&distances),
        diversity: cx.diversity(&all, 3),
        real_diversity: cx.diversity(&real, 4),
        mmod: mmod(&groups),
    }
}
