//! Goal-reaching pairs: a goal-grid cell and a robot trajectory that ends in it.
//!
//! Every trajectory gives its whole path and [`SEGMENTS_PER_TRAJECTORY`] of its stretches
//! (prefixes and sub-segments, cut on code boundaries): body velocities are relative to the
//! robot, so any stretch is itself a path from the origin, ending somewhere else. One cell in
//! [`HELD_OUT_CELL_PERIOD`] (by a hash of its index) is a test-only goal: training and
//! validation pairs that end there are dropped, so the test split asks for held-out cells
//! along held-out routes.

use serde::{Deserialize, Serialize};

use motionglot_core::motion::robot::{integrate, BodyVelocity, GoalGrid, Pose2, FPS};

use super::rng::{below, keyed_rng, Stream};
use super::robot_commands::Gait;
use super::robot_set::RobotSample;
use super::splits::Split;
use super::DataError;

/// Stretches of one trajectory that become goal pairs besides the whole trajectory.
pub const SEGMENTS_PER_TRAJECTORY: usize = 6;
/// Stretch boundaries fall on multiples of this many frames: one robot motion code.
const SEGMENT_STEP_FRAMES: usize = 4;
/// The shortest stretch (1.2 s, the shortest whole trajectory).
const MIN_SEGMENT_FRAMES: usize = 24;
/// One cell in this many is a test-only goal.
pub const HELD_OUT_CELL_PERIOD: u64 = 8;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalSample {
    pub id: String,
    pub split: Split,
    /// The robot sample the trajectory comes from.
    pub robot_id: String,
    /// First frame of the stretch within that sample (0 for the whole trajectory).
    #[serde(default)]
    pub start_frame: usize,
    /// The goal cell of the end position (see [`GoalGrid`] for the cell order).
    pub cell: u32,
    /// Whether `cell` is a test-only goal ([`is_held_out_cell`]).
    #[serde(default)]
    pub held_out_cell: bool,
    /// End pose in the start frame (x forward, y left).
    pub end: Pose2,
    pub gait: Gait,
    pub frames: usize,
    #[serde(skip)]
    pub velocities: Vec<BodyVelocity>,
}

/// Whether goal `cell` is test-only. Hashed rather than a block of the grid, so that held-out
/// cells lie among seen ones at every distance and direction.
pub fn is_held_out_cell(cell: u32) -> bool {
    super::rng::splitmix(u64::from(cell) ^ 0x676f_616c).is_multiple_of(HELD_OUT_CELL_PERIOD)
}

/// The goal pairs of `robot`: each trajectory and its stretches that end inside `grid`, less
/// those ending in held-out cells outside the test split.
pub fn goal_samples(
    robot: &[RobotSample],
    grid: &GoalGrid,
    seed: u64,
) -> Result<Vec<GoalSample>, DataError> {
    let mut goals = Vec::with_capacity(robot.len() * (SEGMENTS_PER_TRAJECTORY + 1));
    for sample in robot {
        for (k, (start, end)) in stretches(sample, seed).into_iter().enumerate() {
            let velocities = sample.velocities[start..end].to_vec();
            let last = integrate(&velocities, FPS, Pose2::default())?
                .last()
                .copied()
                .unwrap_or_default();
            let Some(cell) = grid.cell_of(last.x, last.y) else {
                continue;
            };
            let held_out_cell = is_held_out_cell(cell);
            if held_out_cell && sample.split != Split::Test {
                continue;
            }
            let base = sample.id.replacen("robot", "goal", 1);
            goals.push(GoalSample {
                id: if k == 0 { base } else { format!("{base}-s{k}") },
                split: sample.split,
                robot_id: sample.id.clone(),
                start_frame: start,
                cell,
                held_out_cell,
                end: last,
                gait: sample.program.gait,
                frames: velocities.len(),
                velocities,
            });
        }
    }
    Ok(goals)
}

/// Frame ranges of the pairs of one trajectory: the whole of it first, then alternately
/// prefixes and sub-segments (drawn from a stream keyed by the sample's id).
fn stretches(sample: &RobotSample, seed: u64) -> Vec<(usize, usize)> {
    let frames = sample.velocities.len();
    let whole = (0, frames);
    if frames < MIN_SEGMENT_FRAMES + SEGMENT_STEP_FRAMES {
        return vec![whole];
    }
    let mut rng = keyed_rng(seed, Stream::Goal, &sample.id);
    let steps = frames / SEGMENT_STEP_FRAMES;
    let min_steps = MIN_SEGMENT_FRAMES / SEGMENT_STEP_FRAMES;
    let mut cuts = std::collections::BTreeSet::new();
    for k in 0..SEGMENTS_PER_TRAJECTORY {
        let start_step = if k % 2 == 0 {
            0
        } else {
            below(&mut rng, steps - min_steps + 1)
        };
        let len_steps = min_steps + below(&mut rng, steps - start_step - min_steps + 1);
        let start = start_step * SEGMENT_STEP_FRAMES;
        let end = (start + len_steps * SEGMENT_STEP_FRAMES).min(frames);
        if end - start >= MIN_SEGMENT_FRAMES && (start, end) != whole {
            cuts.insert((start, end));
        }
    }
    // The whole trajectory first: it keeps the unsuffixed id.
    std::iter::once(whole).chain(cuts).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::robot_set::generate_robot_samples;

    #[test]
    fn goals_are_the_cells_where_trajectories_and_their_stretches_end() {
        let grid = GoalGrid::default();
        let robot = generate_robot_samples(9, Split::Train, 120);
        let goals = goal_samples(&robot, &grid, 9).unwrap();
        assert!(
            goals.len() > robot.len() * SEGMENTS_PER_TRAJECTORY / 2,
            "{} of {}",
            goals.len(),
            robot.len()
        );
        for goal in &goals {
            assert!(goal.cell < grid.cell_count());
            assert!(grid.contains(goal.cell, goal.end.x, goal.end.y));
            let source = robot.iter().find(|r| r.id == goal.robot_id).unwrap();
            let stretch = &source.velocities[goal.start_frame..goal.start_frame + goal.frames];
            assert_eq!(stretch, goal.velocities.as_slice());
            assert_eq!(goal.start_frame % SEGMENT_STEP_FRAMES, 0);
            assert!(goal.frames >= MIN_SEGMENT_FRAMES.min(source.frames));
        }
        let whole = goals.iter().filter(|g| !g.id.contains("-s")).count();
        assert!(whole > robot.len() / 2, "{whole} whole trajectories");
        let standing = goals
            .iter()
            .filter(|g| g.end.x.hypot(g.end.y) < 0.25)
            .count();
        assert!(
            standing < goals.len(),
            "some goals must lie away from the start"
        );
        let ids: std::collections::BTreeSet<&str> = goals.iter().map(|g| g.id.as_str()).collect();
        assert_eq!(ids.len(), goals.len(), "ids are unique");
        assert_eq!(
            goals,
            goal_samples(&robot, &grid, 9).unwrap(),
            "deterministic"
        );
    }

    #[test]
    fn held_out_cells_are_test_only() {
        let grid = GoalGrid::default();
        let held: Vec<u32> = (0..grid.cell_count())
            .filter(|&c| is_held_out_cell(c))
            .collect();
        let share = held.len() as f64 / f64::from(grid.cell_count());
        assert!((0.08..0.17).contains(&share), "{share}");
        let near: Vec<&u32> = held
            .iter()
            .filter(|&&c| {
                let (x, y) = grid.cell_center(c).unwrap();
                x.hypot(y) < 3.0
            })
            .collect();
        assert!(!near.is_empty(), "some held-out cells lie within reach");
        let train = goal_samples(&generate_robot_samples(9, Split::Train, 120), &grid, 9).unwrap();
        assert!(train
            .iter()
            .all(|g| !g.held_out_cell && !is_held_out_cell(g.cell)));
        let test = goal_samples(&generate_robot_samples(9, Split::Test, 120), &grid, 9).unwrap();
        assert!(test.iter().any(|g| g.held_out_cell));
        assert!(test
            .iter()
            .all(|g| g.held_out_cell == is_held_out_cell(g.cell)));
    }
}
