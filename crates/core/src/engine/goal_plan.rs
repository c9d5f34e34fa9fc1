//! Receding-horizon goal reaching. A GPT that has to land a whole path in a 0.5 m cell from a
//! single goal token must integrate every velocity it emits, which a small model does not
//! learn (its open-loop samples end metres away). So the service does the integration: every
//! `every` motion codes it decodes the codes so far, takes the pose they reach, and re-asks the
//! model for the goal as seen from there (a fresh goal prompt, never nearer than
//! [`MIN_AIM_M`]; the codes emitted so far stay the answer). The answer ends as soon as a look finds the robot inside the goal cell, when the
//! model ends it, or at the length limit. (Holding the model's end token back until arrival
//! was measured too: it overshoots more than it saves, 75 against 79 % on the shipped model.)

use std::collections::BTreeMap;

use super::generate::GenerateError;
use super::stepper::Sequence;
use crate::model::bundle::ModelBundle;
use crate::model::template::{Task, TaskInput};
use crate::motion::robot::{integrate, velocities_from_flat, BodyVelocity, GoalGrid, Pose2};

/// Where a goal sample is headed and how often it looks again.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalPlan {
    /// The goal cell; arriving inside it ends the answer.
    cell: u32,
    /// The point aimed at, in the start frame (the requested point, or the cell's centre).
    aim: (f32, f32),
    /// Motion codes between two looks.
    every: usize,
    /// Codes of the answer when the model was last re-aimed.
    aimed_at: usize,
    /// Leading codes whose frames no later code can change (the decoder's reach), and the pose
    /// at the end of those frames: a look decodes only what follows them.
    settled_codes: usize,
    settled_pose: Pose2,
}

impl GoalPlan {
    pub fn new(cell: u32, aim: (f32, f32), every: usize) -> Self {
        Self {
            cell,
            aim,
            every: every.max(1),
            aimed_at: 0,
            settled_codes: 0,
            settled_pose: Pose2::default(),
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
/// its prompt toward the goal as seen from there. A look decodes only the codes whose frames
/// can still change, with the decoder's left reach as context (the pose before them is kept
/// from earlier looks), and the looks of a step share VQ-VAE batches, one per window length
/// (the samples of a request share theirs).
pub fn look(bundle: &ModelBundle, due: &mut [&mut Sequence]) -> Result<(), GenerateError> {
    let poses = current_poses(bundle, due)?;
    for (sequence, pose) in due.iter_mut().zip(poses) {
        follow(bundle, sequence, pose)?;
    }
    Ok(())
}

/// Where each of `due` stands after its codes so far; moves their settled codes on.
fn current_poses(
    bundle: &ModelBundle,
    due: &mut [&mut Sequence],
) -> Result<Vec<Pose2>, GenerateError> {
    let range = &bundle.template.layout.robot_motion;
    let reach = bundle.robot.vqvae.reach();
    let windows: Vec<Window> = due
        .iter()
        .map(|s| {
            let codes: Vec<u32> = s
                .generated
                .iter()
                .filter_map(|&id| range.code(id))
                .collect();
            let settled = s.plan.as_ref().map_or(0, |p| p.settled_codes);
            Window::new(codes, settled, reach.left, reach.right)
        })
        .collect();
    let mut by_length: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for (i, w) in windows.iter().enumerate() {
        by_length.entry(w.codes.len()).or_default().push(i);
    }
    let mut frames: Vec<Vec<BodyVelocity>> = vec![Vec::new(); due.len()];
    for (length, members) in by_length {
        if length == 0 {
            continue;
        }
        let batch: Vec<&[u32]> = members
            .iter()
            .map(|&i| windows[i].codes.as_slice())
            .collect();
        let features = bundle.robot.decode_batch(&batch)?;
        for (&i, features) in members.iter().zip(features) {
            let all = velocities_from_flat(&features.flatten_all()?.to_vec1::<f32>()?)?;
            let skip = windows[i].context_codes * bundle.robot.vqvae.frames_per_token();
            frames[i] = all.get(skip..).unwrap_or_default().to_vec();
        }
    }
    let fps = bundle.config.motion.fps;
    let fpt = bundle.robot.vqvae.frames_per_token();
    let mut poses = Vec::with_capacity(due.len());
    for ((sequence, window), frames) in due.iter_mut().zip(&windows).zip(frames) {
        let Some(plan) = sequence.plan.as_mut() else {
            poses.push(Pose2::default());
            continue;
        };
        let start = plan.settled_pose;
        poses.push(end_of(&frames, fps, start)?);
        let newly_settled = (window.settles - plan.settled_codes) * fpt;
        plan.settled_pose = end_of(&frames[..newly_settled.min(frames.len())], fps, start)?;
        plan.settled_codes = window.settles;
    }
    Ok(poses)
}

/// The codes one look decodes: `context_codes` of left context, then the codes from the first
/// unsettled one to the end; `settles` is how many leading codes are settled after it.
#[derive(Debug, Clone, PartialEq)]
struct Window {
    codes: Vec<u32>,
    context_codes: usize,
    settles: usize,
}

impl Window {
    fn new(codes: Vec<u32>, settled: usize, left: usize, right: usize) -> Self {
        let settled = settled.min(codes.len());
        let start = settled.saturating_sub(left);
        Self {
            settles: codes.len().saturating_sub(right).max(settled),
            context_codes: settled - start,
            codes: codes[start..].to_vec(),
        }
    }
}

/// The pose after `frames`, integrated from `start`.
fn end_of(frames: &[BodyVelocity], fps: f32, start: Pose2) -> Result<Pose2, GenerateError> {
    let path = integrate(frames, fps, start)?;
    Ok(path.last().copied().unwrap_or(start))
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

    #[test]
    fn a_window_starts_the_decoders_reach_before_the_first_unsettled_code() {
        let codes: Vec<u32> = (0..30).collect();
        let w = Window::new(codes.clone(), 12, 9, 9);
        assert_eq!((w.context_codes, w.codes[0], w.settles), (9, 3, 21));
        let first = Window::new(codes.clone(), 0, 9, 9);
        assert_eq!(
            (first.context_codes, first.codes.len(), first.settles),
            (0, 30, 21)
        );
        let short = Window::new(codes[..5].to_vec(), 0, 9, 9);
        assert_eq!(short.settles, 0);
    }

    #[test]
    fn windowed_looks_find_the_pose_of_the_whole_decode() {
        use crate::engine::sampling::SamplingParams;
        use crate::engine::stepper::AnswerLength;
        let (_dir, bundle) = crate::test_support::random_tiny_bundle(4);
        let base = bundle.template.layout.robot_motion.ids().next().unwrap();
        let codes: Vec<u32> = (0..60u32).map(|i| (i * 37 + 11) % 128).collect();
        let length = AnswerLength { min: 0, max: 100 };
        let mut sequence = Sequence::new(
            &bundle.gpt,
            Task::Goal,
            None,
            vec![base],
            SamplingParams::default(),
            0,
            length,
        )
        .with_plan(Some(GoalPlan::new(0, (6.9, 6.9), 4)));
        let fps = bundle.config.motion.fps;
        let mut settled_ever = false;
        for n in (4..=60).step_by(4) {
            sequence.generated = codes[..n].iter().map(|&c| base + c).collect();
            let seen = current_poses(&bundle, &mut [&mut sequence]).unwrap()[0];
            let features = bundle.robot.decode(&codes[..n]).unwrap();
            let flat = features.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let whole = end_of(&velocities_from_flat(&flat).unwrap(), fps, Pose2::default());
            let whole = whole.unwrap();
            assert!(
                (seen.x - whole.x).abs() < 1e-3
                    && (seen.y - whole.y).abs() < 1e-3
                    && (seen.heading - whole.heading).abs() < 1e-3,
                "{n} codes: windowed {seen:?}, whole {whole:?}"
            );
            settled_ever |= sequence.plan.as_ref().unwrap().settled_codes > 0;
        }
        assert!(settled_ever, "60 codes settle some");
    }
}
