//! Receding-horizon goal reaching. A GPT that has to land a whole path in a 0.5 m cell from a
//! single goal token must integrate every velocity it emits, which a small model does not
//! learn (its open-loop samples end metres away). So the service does the integration: every
//! `every` motion codes it decodes the codes so far, takes the pose they reach, and re-asks the
//! model for the goal as seen from there (a fresh goal prompt, never nearer than
//! [`MIN_AIM_M`]; the codes emitted so far stay the answer). The answer ends as soon as a look finds the robot inside the goal cell, when the
//! model ends it, or at the length limit. (Holding the model's end token back until arrival
//! was measured too: it overshoots more than it saves, 75 against 79 % on the shipped model.)

use std::collections::BTreeMap;

use candle_core::Tensor;

use super::generate::GenerateError;
use super::stepper::Sequence;
use crate::model::bundle::ModelBundle;
use crate::model::template::{Task, TaskInput};
use crate::motion::robot::{integrate, velocities_from_flat, GoalGrid, Pose2};

/// Where a goal sample is headed and how often it looks again.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalPlan {
    /// The goal cell; arriving inside it ends the answer.
    pub cell: u32,
    /// The point aimed at, in the start frame (the requested point, or the cell's centre).
    pub aim: (f32, f32),
    /// Motion codes between two looks.
    pub every: usize,
    /// Codes of the answer when the model was last re-aimed.
    aimed_at: usize,
}

impl GoalPlan {
    pub fn new(cell: u32, aim: (f32, f32), every: usize) -> Self {
        Self {
            cell,
            aim,
            every: every.max(1),
            aimed_at: 0,
        }
    }

    fn is_due(&self, codes: usize) -> bool {
        codes >= self.aimed_at + self.every
    }
}

/// What a look at the pose decided.
#[derive(Debug, Clone, PartialEq)]
enum Look {
    Arrived,
    /// Continue toward this cell, relative to the current pose.
    Toward(u32),
}

/// A goal nearer than this is shown to the model this far away, in the same direction. Its
/// pieces toward nearby cells are its weakest (learned from short stretches that mostly stand
/// or turn in place): asked for a cell 0.4 m off, the robot circles it. Aimed past it, it walks
/// through, and a look finds it inside. Measured on the shipped model (test-split cells, 50 x 8
/// samples): 75 % reached without, 91 / 91 / 87 / 81 % with 0.75 / 1 / 1.5 / 2 m.
pub const MIN_AIM_M: f32 = 1.0;

/// The goal `aim` seen from `pose`, as a cell of `grid`: at least [`MIN_AIM_M`] away, and a
/// goal beyond the grid's reach (the robot has wandered far off) pulled onto its edge, in the
/// same direction.
fn relative_cell(grid: &GoalGrid, pose: Pose2, aim: (f32, f32)) -> u32 {
    let (mut dx, mut dy) = (aim.0 - pose.x, aim.1 - pose.y);
    let distance = dx.hypot(dy);
    if distance > f32::EPSILON && distance < MIN_AIM_M {
        (dx, dy) = (dx * MIN_AIM_M / distance, dy * MIN_AIM_M / distance);
    }
    let (sin, cos) = pose.heading.sin_cos();
    let (forward, left) = (cos * dx + sin * dy, -sin * dx + cos * dy);
    let reach = grid.size_m() / 2.0 - grid.cell_m() / 2.0;
    let scale = (reach / forward.abs().max(left.abs()).max(f32::MIN_POSITIVE)).min(1.0);
    let (x, y) = (forward * scale, left * scale);
    grid.cell_of(x, y)
        .or_else(|| grid.cell_of(0.0, 0.0))
        .unwrap_or(0)
}

/// Arrival ends the answer only once it `may_end` (a request's minimum length); until then
/// the robot is kept near the goal.
fn look_from(grid: &GoalGrid, plan: &GoalPlan, pose: Pose2, may_end: bool) -> Look {
    if may_end && grid.contains(plan.cell, pose.x, pose.y) {
        Look::Arrived
    } else {
        Look::Toward(relative_cell(grid, pose, plan.aim))
    }
}

/// Whether `sequence` follows a plan that is due for a look after its latest token.
pub fn is_due(sequence: &Sequence) -> bool {
    !sequence.is_finished()
        && sequence
            .plan
            .as_ref()
            .is_some_and(|plan| plan.is_due(sequence.generated.len()))
}

/// Looks where each of `due` (sequences [`is_due`]) stands: ends it on arrival, or restarts
/// its prompt toward the goal as seen from there. Their motions are decoded in shared VQ-VAE
/// batches, one per length (the samples of a request share theirs), since a look costs one
/// decode of the whole motion so far and most of that is per-call overhead on small decoders.
pub fn look(bundle: &ModelBundle, due: &mut [&mut Sequence]) -> Result<(), GenerateError> {
    let range = &bundle.template.layout.robot_motion;
    let codes: Vec<Vec<u32>> = due
        .iter()
        .map(|s| {
            s.generated
                .iter()
                .filter_map(|&id| range.code(id))
                .collect()
        })
        .collect();
    let mut by_length: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, c) in codes.iter().enumerate() {
        by_length.entry(c.len()).or_default().push(i);
    }
    let mut poses = vec![Pose2::default(); due.len()];
    for (length, members) in by_length {
        if length == 0 {
            continue;
        }
        let batch: Vec<&[u32]> = members.iter().map(|&i| codes[i].as_slice()).collect();
        let features = bundle.robot.decode_batch(&batch)?;
        for (&i, features) in members.iter().zip(features) {
            poses[i] = end_pose(bundle, &features)?;
        }
    }
    for (sequence, pose) in due.iter_mut().zip(poses) {
        follow(bundle, sequence, pose)?;
    }
    Ok(())
}

/// The pose at the end of a motion's raw features, integrated from the start.
fn end_pose(bundle: &ModelBundle, features: &Tensor) -> Result<Pose2, GenerateError> {
    let velocities = velocities_from_flat(&features.flatten_all()?.to_vec1::<f32>()?)?;
    let path = integrate(&velocities, bundle.config.motion.fps, Pose2::default())?;
    Ok(path.last().copied().unwrap_or_default())
}

fn follow(bundle: &ModelBundle, sequence: &mut Sequence, pose: Pose2) -> Result<(), GenerateError> {
    let Some(plan) = sequence.plan.as_ref() else {
        return Ok(());
    };
    match look_from(&bundle.config.goal_grid, plan, pose, sequence.may_end()) {
        Look::Arrived => sequence.end_now(bundle.template.end_token(Task::Goal)),
        Look::Toward(cell) => {
            let prompt = bundle.template.prompt(
                &bundle.text,
                Task::Goal,
                &TaskInput::GoalCell(cell),
                None,
            )?;
            let codes = sequence.generated.len();
            sequence.restart(prompt);
            if let Some(plan) = sequence.plan.as_mut() {
                plan.aimed_at = codes;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f32, y: f32, heading: f32) -> Pose2 {
        Pose2 { x, y, heading }
    }

    #[test]
    fn the_goal_is_seen_from_the_robots_pose() {
        let grid = GoalGrid::default();
        let ahead = |cell| grid.cell_center(cell).unwrap();
        // Standing at the start, the goal is where it was asked.
        let cell = grid.cell_of(2.2, -1.3).unwrap();
        assert_eq!(relative_cell(&grid, Pose2::default(), (2.2, -1.3)), cell);
        // Two metres on and turned left by 90 degrees, a goal 3 m ahead of the start lies 1 m
        // to the robot's right.
        let (x, y) = ahead(relative_cell(
            &grid,
            pose(2.0, 0.0, std::f32::consts::FRAC_PI_2),
            (3.0, 0.0),
        ));
        assert!(x.abs() < 0.3 && (y + 1.0).abs() < 0.3, "({x}, {y})");
        // Behind the robot.
        let (x, y) = ahead(relative_cell(&grid, pose(1.0, 1.0, 0.0), (-2.0, 1.0)));
        assert!((x + 3.0).abs() < 0.3 && y.abs() < 0.3, "({x}, {y})");
    }

    #[test]
    fn a_goal_close_by_is_shown_farther_in_its_direction() {
        let grid = GoalGrid::default();
        // 0.3 m to the left: shown 1 m to the left.
        let (x, y) = grid
            .cell_center(relative_cell(&grid, pose(2.0, 2.0, 0.0), (2.0, 2.3)))
            .unwrap();
        assert!(x.abs() < 0.3 && (y - MIN_AIM_M).abs() < 0.3, "({x}, {y})");
        // Standing on the aim itself (a point goal reached exactly) changes nothing.
        let here = relative_cell(&grid, pose(1.0, 1.0, 0.5), (1.0, 1.0));
        assert_eq!(Some(here), grid.cell_of(0.0, 0.0));
    }

    #[test]
    fn a_goal_out_of_reach_is_pulled_onto_the_grid_edge_in_its_direction() {
        let grid = GoalGrid::default();
        let cell = relative_cell(&grid, pose(-6.0, -3.0, 0.0), (6.5, 0.0));
        let (x, y) = grid.cell_center(cell).unwrap();
        assert!(x > 6.4, "at the far edge: {x}");
        // 12.5 m ahead and 3 m to the left, scaled to the edge: about 1.6 m to the left.
        assert!((y - 3.0 * 6.5 / 12.5).abs() < 0.3, "{y}");
        for heading in [0.0f32, 1.0, 2.5, -2.0] {
            let far = relative_cell(&grid, pose(0.0, 0.0, heading), (1e6, -1e6));
            assert!(far < grid.cell_count());
        }
    }

    #[test]
    fn a_look_from_inside_the_cell_is_an_arrival() {
        let grid = GoalGrid::default();
        let cell = grid.cell_of(1.1, 0.6).unwrap();
        let plan = GoalPlan::new(cell, grid.cell_center(cell).unwrap(), 4);
        assert_eq!(
            look_from(&grid, &plan, pose(1.05, 0.55, 2.0), true),
            Look::Arrived
        );
        assert!(matches!(
            look_from(&grid, &plan, pose(1.05, 0.55, 2.0), false),
            Look::Toward(_)
        ));
        assert!(matches!(
            look_from(&grid, &plan, pose(0.0, 0.0, 0.0), true),
            Look::Toward(_)
        ));
    }

    #[test]
    fn a_look_is_due_every_so_many_codes() {
        let mut plan = GoalPlan::new(0, (0.0, 0.0), 4);
        assert!(!plan.is_due(3));
        assert!(plan.is_due(4));
        plan.aimed_at = 4;
        assert!(!plan.is_due(7));
        assert!(plan.is_due(8));
        assert_eq!(GoalPlan::new(0, (0.0, 0.0), 0).every, 1);
    }
}
