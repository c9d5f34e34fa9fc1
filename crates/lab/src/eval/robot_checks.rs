//! Robot-motion checks: does a trajectory do what its command program says, step by step
//! (direction adherence), and the summary feature vector robot Diversity and MMod use.
//!
//! # Direction adherence
//!
//! Each program step is given a frame span of the motion: the reference sample's own span
//! for that step (`RobotSample::spans`), scaled by `generated frames / reference frames`
//! (rounded), so a motion of the right length is checked where the reference did the step;
//! where the spans are unusable (a count other than the step count, past the reference's
//! end, or a reference of zero frames) the generated motion is cut into equal shares.
//!
//! Over a span the motion is integrated on SE(2) (`motion::robot::integrate`) and measured in
//! the body frame at the span's start: forward displacement `dx`, leftward displacement `dy`,
//! heading change `dθ` (counter-clockwise positive, not wrapped) and the forward odometer
//! `s = Σ v_forward / fps`. With `L` = [`MIN_TRAVEL_M`] and `A` = [`MIN_TURN_RAD`], and
//! `side` = +1 for left, -1 for right, a step passes when:
//!
//! | step | passes when |
//! |---|---|
//! | forward | `dx > L`, `|dx| >= |dy|`, `|dθ| <= `[`MAX_DRIFT_TURN_RAD`] |
//! | backward | `dx < -L`, `|dx| >= |dy|`, `|dθ| <= `[`MAX_DRIFT_TURN_RAD`] |
//! | side step | `side·dy > L`, `|dy| >= |dx|`, `|dθ| <= `[`MAX_DRIFT_TURN_RAD`] |
//! | turn, turn around, spin | `side·dθ > A`, `hypot(dx, dy) <= `[`MAX_IN_PLACE_TRAVEL_M`] |
//! | arc, circle | `side·dθ > A` and `s > L` (a full circle ends where it began, so its travel is the odometer's) |
//! | stop | `hypot(dx, dy) <= `[`MAX_STOP_TRAVEL_M`] and `|dθ| <= `[`MAX_STOP_TURN_RAD`] |
//!
//! Where the command names an amount, the step must also come within
//! [`AMOUNT_TOLERANCE`] (a third) of it: `side·dy` or `±dx` of the metres of a straight or
//! sideways step, `side·dθ` of the degrees of a turn or an arc, of π for a turn around, of
//! 2π·n for a spin of n turns, of 2π for a circle and, for a circle of radius `r`, the
//! odometer of 2π·r. Durations are not judged (free timing lets a motion choose its own),
//! and a step without an amount ("turn left") is judged on direction alone.
//!
//! A motion follows its program when every step passes.
//!
//! # Free timing
//!
//! [`follows_in_some_timing`] asks the same rule table whether the motion performs the steps
//! in order with spans of its own choosing (on token boundaries; a stop at least half its
//! requested time): a motion that walks faster and turns slower than the reference is still
//! doing what the command says. Both rates are reported; the span-aligned one is the
//! stricter. Paces are not checked. Real test trajectories pass (see the tests), so the
//! reference value is 100 %.

use serde::Serialize;

use std::f64::consts::{PI, TAU};

use crate::data::{Amount, FrameSpan, RobotProgram, Side, Step, StepMotion};
use motionglot_core::motion::robot::{integrate, BodyVelocity, Pose2};

/// Least displacement (m) that counts as moving in a direction.
pub const MIN_TRAVEL_M: f64 = 0.1;
/// Least heading change (rad, about 5.7 degrees) that counts as turning.
pub const MIN_TURN_RAD: f64 = 0.1;
/// Most heading change (rad, about 29 degrees) a straight or sideways step may drift.
pub const MAX_DRIFT_TURN_RAD: f64 = 0.5;
/// Most displacement (m) a turn in place may drift.
pub const MAX_IN_PLACE_TRAVEL_M: f64 = 0.5;
/// Most displacement (m) and heading change (rad) while standing.
pub const MAX_STOP_TRAVEL_M: f64 = 0.2;
pub const MAX_STOP_TURN_RAD: f64 = 0.2;
/// How far (as a share of the named amount) a step may miss a distance or angle the
/// command names.
pub const AMOUNT_TOLERANCE: f64 = 1.0 / 3.0;

/// What one step of a motion did, in the body frame at the step's start.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepCheck {
    pub step: &'static str,
    pub start: usize,
    pub end: usize,
    pub forward_m: f64,
    pub left_m: f64,
    pub turn_rad: f64,
    pub odometer_m: f64,
    /// The direction rule alone held (the named amount aside).
    pub direction_passed: bool,
    /// The command names an amount for this step.
    pub names_amount: bool,
    pub passed: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProgramCheck {
    pub steps: Vec<StepCheck>,
    /// Every step passed (false for a program without steps).
    pub follows: bool,
}

/// The frame span of each of `steps` steps in a generated motion of `generated` frames (see
/// the module documentation).
pub fn step_spans(
    spans: &[FrameSpan],
    reference_frames: usize,
    generated: usize,
    steps: usize,
) -> Vec<(usize, usize)> {
    let usable = spans.len() == steps
        && reference_frames > 0
        && spans
            .iter()
            .all(|s| s.start <= s.end && s.end <= reference_frames);
    let scale = |frame: usize, total: usize| -> usize {
        if total == 0 {
            return 0;
        }
        let scaled = (frame as f64 * generated as f64 / total as f64).round() as usize;
        scaled.min(generated)
    };
    if usable {
        spans
            .iter()
            .map(|s| {
                (
                    scale(s.start, reference_frames),
                    scale(s.end, reference_frames),
                )
            })
            .collect()
    } else {
        (0..steps)
            .map(|i| (scale(i, steps), scale(i + 1, steps)))
            .collect()
    }
}

fn side_sign(side: Option<Side>) -> f64 {
    match side {
        Some(Side::Right) => -1.0,
        _ => 1.0,
    }
}

/// A motion integrated once, so that any frame span can be measured in O(1).
struct Trajectory {
    /// Pose at the start of each frame and after the last (`frames + 1` poses); `None` when
    /// the velocities are not finite.
    poses: Option<Vec<Pose2>>,
    /// Forward odometer (m) at the start of each frame and after the last.
    odometer: Vec<f64>,
}

/// What a frame span of a motion did, in the body frame at the span's start.
#[derive(Debug, Clone, Copy)]
struct SpanMeasure {
    forward_m: f64,
    left_m: f64,
    turn_rad: f64,
    odometer_m: f64,
}

impl Trajectory {
    fn new(velocities: &[BodyVelocity], fps: f32) -> Self {
        let poses = integrate(velocities, fps, Pose2::default())
            .ok()
            .map(|path| std::iter::once(Pose2::default()).chain(path).collect());
        let mut odometer = Vec::with_capacity(velocities.len() + 1);
        odometer.push(0.0);
        let mut total = 0.0;
        for v in velocities {
            total += f64::from(v.forward) / f64::from(fps);
            odometer.push(total);
        }
        Self { poses, odometer }
    }

    fn frames(&self) -> usize {
        self.odometer.len() - 1
    }

    /// NaN measurements when the motion is not finite or the span is out of range.
    fn measure(&self, start: usize, end: usize) -> SpanMeasure {
        let poses = self.poses.as_ref();
        let (Some(a), Some(b)) = (
            poses.and_then(|p| p.get(start)),
            poses.and_then(|p| p.get(end)),
        ) else {
            return SpanMeasure {
                forward_m: f64::NAN,
                left_m: f64::NAN,
                turn_rad: f64::NAN,
                odometer_m: f64::NAN,
            };
        };
        let (dx, dy) = (f64::from(b.x - a.x), f64::from(b.y - a.y));
        let (sin, cos) = f64::from(a.heading).sin_cos();
        SpanMeasure {
            forward_m: cos * dx + sin * dy,
            left_m: -sin * dx + cos * dy,
            turn_rad: f64::from(b.heading - a.heading),
            odometer_m: self.odometer[end] - self.odometer[start],
        }
    }

    fn passes(&self, step: &Step, start: usize, end: usize) -> bool {
        let m = self.measure(start, end);
        step_passes(step, m.forward_m, m.left_m, m.turn_rad, m.odometer_m)
    }
}

/// Checks a motion against a program (see the module documentation). Non-finite velocities
/// fail every step.
pub fn check_program(
    program: &RobotProgram,
    spans: &[FrameSpan],
    reference_frames: usize,
    velocities: &[BodyVelocity],
    fps: f32,
) -> ProgramCheck {
    let trajectory = Trajectory::new(velocities, fps);
    let spans = step_spans(
        spans,
        reference_frames,
        velocities.len(),
        program.steps.len(),
    );
    let steps: Vec<StepCheck> = program
        .steps
        .iter()
        .zip(spans)
        .map(|(step, (start, end))| {
            let m = trajectory.measure(start, end);
            let motion = step.motion;
            StepCheck {
                step: motion.step_type().label(),
                start,
                end,
                forward_m: m.forward_m,
                left_m: m.left_m,
                turn_rad: m.turn_rad,
                odometer_m: m.odometer_m,
                direction_passed: direction_passes(
                    motion,
                    m.forward_m,
                    m.left_m,
                    m.turn_rad,
                    m.odometer_m,
                ),
                names_amount: !named_amounts(step).is_empty(),
                passed: trajectory.passes(step, start, end),
            }
        })
        .collect();
    let follows = !steps.is_empty() && steps.iter().all(|s| s.passed);
    ProgramCheck { steps, follows }
}

/// The least frames the free-timing check gives a step: half its requested time for a stop
/// (1 s when unspecified, the operator's habit), so that a pause in passing does not count
/// as a stop; one token for any other step.
fn least_step_frames(step: &Step, fps: f32, frames_per_token: usize) -> usize {
    let token = frames_per_token.max(1);
    match (step.motion, step.amount) {
        (StepMotion::Stop, Amount::Seconds(seconds)) if seconds.is_finite() && seconds > 0.0 => {
            ((seconds * fps * 0.5) as usize).max(token)
        }
        (StepMotion::Stop, _) => ((fps * 0.5) as usize).max(token),
        _ => token,
    }
}

/// Direction adherence with free timing: whether the motion performs the program's steps in
/// order under *some* split into consecutive spans, the split points on token boundaries
/// (every `frames_per_token` frames, and the last frame), each span at least
/// [`least_step_frames`] long and passing the rule table. Unlike [`check_program`] it does
/// not assume the reference's relative step durations, which a correct motion with other
/// paces (the command rarely fixes them) does not share. Dynamic programming over the split
/// points: O(steps x points²) span checks.
pub fn follows_in_some_timing(
    program: &RobotProgram,
    velocities: &[BodyVelocity],
    fps: f32,
    frames_per_token: usize,
) -> bool {
    let trajectory = Trajectory::new(velocities, fps);
    let frames = trajectory.frames();
    if program.steps.is_empty() || frames == 0 || trajectory.poses.is_none() {
        return false;
    }
    let mut points: Vec<usize> = (0..frames).step_by(frames_per_token.max(1)).collect();
    points.push(frames);
    // reachable[j]: the steps so far can end exactly at points[j].
    let mut reachable = vec![false; points.len()];
    reachable[0] = true;
    for step in &program.steps {
        let least = least_step_frames(step, fps, frames_per_token);
        let mut next = vec![false; points.len()];
        for (a, &start) in points.iter().enumerate().filter(|(a, _)| reachable[*a]) {
            for (b, &end) in points.iter().enumerate().skip(a + 1) {
                if !next[b] && end - start >= least && trajectory.passes(step, start, end) {
                    next[b] = true;
                }
            }
        }
        reachable = next;
    }
    reachable[points.len() - 1]
}

/// The rule table and amount rule of the module documentation. NaN measurements fail every
/// comparison.
pub fn step_passes(step: &Step, dx: f64, dy: f64, turn: f64, odometer: f64) -> bool {
    let side = side_sign(step.motion.side());
    let direction = direction_passes(step.motion, dx, dy, turn, odometer);
    let amounts_hit = named_amounts(step).into_iter().all(|(measure, target)| {
        let done = match measure {
            Measure::Forward => dx,
            Measure::Backward => -dx,
            Measure::Sideways => side * dy,
            Measure::Turn => side * turn,
            Measure::Odometer => odometer,
        };
        (done - target).abs() <= AMOUNT_TOLERANCE * target
    });
    direction && amounts_hit
}

/// What a named amount is measured on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Measure {
    Forward,
    Backward,
    Sideways,
    /// Heading change towards the step's side.
    Turn,
    Odometer,
}

/// The amounts a step's command names, as (measure, target in metres or radians).
fn named_amounts(step: &Step) -> Vec<(Measure, f64)> {
    let degrees = |d: f32| f64::from(d).to_radians();
    match (step.motion, step.amount) {
        (StepMotion::Forward, Amount::Meters(m)) => vec![(Measure::Forward, f64::from(m))],
        (StepMotion::Backward, Amount::Meters(m)) => vec![(Measure::Backward, f64::from(m))],
        (StepMotion::SideStep { .. }, Amount::Meters(m)) => {
            vec![(Measure::Sideways, f64::from(m))]
        }
        (StepMotion::Turn { .. } | StepMotion::Arc { .. }, Amount::Degrees(d)) => {
            vec![(Measure::Turn, degrees(d))]
        }
        (StepMotion::TurnAround { .. }, _) => vec![(Measure::Turn, PI)],
        (StepMotion::Spin { .. }, Amount::Turns(n)) => vec![(Measure::Turn, TAU * f64::from(n))],
        (StepMotion::Circle { .. }, Amount::Radius(r)) => vec![
            (Measure::Turn, TAU),
            (Measure::Odometer, TAU * f64::from(r)),
        ],
        (StepMotion::Circle { .. }, _) => vec![(Measure::Turn, TAU)],
        _ => Vec::new(),
    }
}

/// The direction rule table of the module documentation.
fn direction_passes(motion: StepMotion, dx: f64, dy: f64, turn: f64, odometer: f64) -> bool {
    let side = side_sign(motion.side());
    let straight = |along: f64, across: f64, sign: f64| {
        sign * along > MIN_TRAVEL_M
            && along.abs() >= across.abs()
            && turn.abs() <= MAX_DRIFT_TURN_RAD
    };
    match motion {
        StepMotion::Forward => straight(dx, dy, 1.0),
        StepMotion::Backward => straight(dx, dy, -1.0),
        StepMotion::SideStep { .. } => straight(dy, dx, side),
        StepMotion::Turn { .. } | StepMotion::TurnAround { .. } | StepMotion::Spin { .. } => {
            side * turn > MIN_TURN_RAD && dx.hypot(dy) <= MAX_IN_PLACE_TRAVEL_M
        }
        StepMotion::Arc { .. } | StepMotion::Circle { .. } => {
            side * turn > MIN_TURN_RAD && odometer > MIN_TRAVEL_M
        }
        StepMotion::Stop => dx.hypot(dy) <= MAX_STOP_TRAVEL_M && turn.abs() <= MAX_STOP_TURN_RAD,
    }
}

/// Names of [`robot_features`], in order.
pub const ROBOT_FEATURE_NAMES: [&str; 16] = [
    "forward_mean",
    "forward_std",
    "forward_min",
    "forward_max",
    "left_mean",
    "left_std",
    "left_min",
    "left_max",
    "yaw_mean",
    "yaw_std",
    "yaw_min",
    "yaw_max",
    "duration_s",
    "end_x",
    "end_y",
    "end_heading",
];

/// The summary of a robot motion that robot Diversity and MMod measure distances between:
/// per velocity channel (forward m/s, left m/s, yaw rad/s) the mean, standard deviation, min
/// and max over frames, then the duration (s) and the end pose (x m, y m, heading rad) of
/// the integrated path. Zeros for an empty motion; non-finite values become 0. The evaluator
/// standardises these with the real data's per-dimension mean and spread before measuring.
pub fn robot_features(velocities: &[BodyVelocity], fps: f32) -> Vec<f64> {
    let mut out = Vec::with_capacity(ROBOT_FEATURE_NAMES.len());
    for channel in 0..3 {
        let values: Vec<f64> = velocities
            .iter()
            .map(|v| f64::from(v.to_array()[channel]))
            .map(|x| if x.is_finite() { x } else { 0.0 })
            .collect();
        if values.is_empty() {
            out.extend([0.0; 4]);
            continue;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        out.extend([mean, var.sqrt(), min, max]);
    }
    let fps = if fps.is_finite() && fps > 0.0 {
        fps
    } else {
        motionglot_core::motion::robot::FPS
    };
    out.push(velocities.len() as f64 / f64::from(fps));
    let end = integrate(velocities, fps, Pose2::default())
        .ok()
        .and_then(|p| p.last().copied())
        .unwrap_or_default();
    out.extend([end.x, end.y, end.heading].map(f64::from));
    out.iter()
        .map(|x| if x.is_finite() { *x } else { 0.0 })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{generate_robot_samples, Amount, Gait, Pace, Split, Step};

    fn step(motion: StepMotion) -> Step {
        Step {
            motion,
            amount: Amount::Unspecified,
            pace: Pace::Normal,
        }
    }

    fn frames(n: usize, v: BodyVelocity) -> Vec<BodyVelocity> {
        vec![v; n]
    }

    /// Walk forward 1 m (20 frames at 1 m/s), turn left 90 degrees (20 frames at pi/2 rad/s),
    /// then side-step right 0.5 m.
    fn program() -> (RobotProgram, Vec<FrameSpan>) {
        let program = RobotProgram {
            steps: vec![
                step(StepMotion::Forward),
                step(StepMotion::Turn { side: Side::Left }),
                step(StepMotion::SideStep { side: Side::Right }),
            ],
            gait: Gait::Trot,
        };
        let spans = vec![
            FrameSpan { start: 0, end: 20 },
            FrameSpan { start: 20, end: 40 },
            FrameSpan { start: 40, end: 60 },
        ];
        (program, spans)
    }

    #[test]
    fn a_path_that_follows_the_program_passes_every_step() {
        let (program, spans) = program();
        let mut v = frames(20, BodyVelocity::new(1.0, 0.0, 0.0));
        v.extend(frames(
            20,
            BodyVelocity::new(0.0, 0.0, std::f32::consts::FRAC_PI_2),
        ));
        v.extend(frames(20, BodyVelocity::new(0.0, -0.5, 0.0)));
        let check = check_program(&program, &spans, 60, &v, 20.0);
        assert!(check.follows, "{:#?}", check.steps);
        let s = &check.steps;
        assert!((s[0].forward_m - 1.0).abs() < 1e-5);
        assert!((s[1].turn_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-5);
        // After the turn the robot faces +y: its side step to the right moves along -x of
        // the start frame and is measured in its own body frame, as 0.5 m to the right.
        assert!((s[2].left_m + 0.5).abs() < 1e-5, "{:?}", s[2]);
        // The same motion played twice as slowly is checked on scaled spans.
        let slow: Vec<BodyVelocity> = v
            .iter()
            .flat_map(|x| {
                let half = BodyVelocity::new(x.forward / 2.0, x.left / 2.0, x.yaw_rate / 2.0);
                [half, half]
            })
            .collect();
        assert!(check_program(&program, &spans, 60, &slow, 20.0).follows);
    }

    #[test]
    fn a_path_that_violates_the_program_fails() {
        let (program, spans) = program();
        // Turns right instead of left.
        let mut v = frames(20, BodyVelocity::new(1.0, 0.0, 0.0));
        v.extend(frames(20, BodyVelocity::new(0.0, 0.0, -1.5)));
        v.extend(frames(20, BodyVelocity::new(0.0, -0.5, 0.0)));
        let check = check_program(&program, &spans, 60, &v, 20.0);
        assert!(!check.follows);
        assert_eq!(
            check.steps.iter().map(|s| s.passed).collect::<Vec<_>>(),
            [true, false, true]
        );
        // Walking backward, or standing still, fails the forward step.
        let still = frames(60, BodyVelocity::ZERO);
        assert!(!check_program(&program, &spans, 60, &still, 20.0).follows);
        let back = frames(60, BodyVelocity::new(-1.0, 0.0, 0.0));
        assert!(!check_program(&program, &spans, 60, &back, 20.0).steps[0].passed);
        // No motion at all, or a broken one, fails without panicking.
        assert!(!check_program(&program, &spans, 60, &[], 20.0).follows);
        let nan = frames(60, BodyVelocity::new(f32::NAN, 0.0, 0.0));
        assert!(!check_program(&program, &spans, 60, &nan, 20.0).follows);
    }

    #[test]
    fn free_timing_accepts_other_paces_and_rejects_wrong_orders() {
        let (program, spans) = program();
        // Walks 1 m in 40 frames (slow), turns in 8 frames (fast), side-steps in 12: the
        // reference spans (20/20/20 of 60) misplace the steps, free timing finds them.
        let mut v = frames(40, BodyVelocity::new(0.5, 0.0, 0.0));
        v.extend(frames(
            8,
            BodyVelocity::new(0.0, 0.0, std::f32::consts::FRAC_PI_2 / 0.4),
        ));
        v.extend(frames(12, BodyVelocity::new(0.0, -1.0, 0.0)));
        assert!(!check_program(&program, &spans, 60, &v, 20.0).follows);
        assert!(follows_in_some_timing(&program, &v, 20.0, 4));
        // The same steps in another order, a missing step or no motion do not pass.
        let mut swapped = frames(40, BodyVelocity::new(0.0, 0.0, 0.8));
        swapped.extend(frames(20, BodyVelocity::new(1.0, 0.0, 0.0)));
        swapped.extend(frames(12, BodyVelocity::new(0.0, -1.0, 0.0)));
        assert!(!follows_in_some_timing(&program, &swapped, 20.0, 4));
        assert!(!follows_in_some_timing(&program, &v[..48], 20.0, 4));
        assert!(!follows_in_some_timing(&program, &[], 20.0, 4));
        let nan = frames(60, BodyVelocity::new(f32::NAN, 0.0, 0.0));
        assert!(!follows_in_some_timing(&program, &nan, 20.0, 4));
    }

    #[test]
    fn a_stop_in_free_timing_must_last_half_its_time() {
        let program = RobotProgram {
            steps: vec![
                step(StepMotion::Forward),
                Step {
                    motion: StepMotion::Stop,
                    amount: Amount::Seconds(2.0),
                    pace: Pace::Normal,
                },
                step(StepMotion::Forward),
            ],
            gait: Gait::Trot,
        };
        let walk = |n| frames(n, BodyVelocity::new(1.0, 0.0, 0.0));
        let with_pause = |pause: usize| {
            let mut v = walk(20);
            v.extend(frames(pause, BodyVelocity::ZERO));
            v.extend(walk(20));
            v
        };
        // 2 s asked: a 1.2 s stop counts, a 0.4 s pause does not.
        assert!(follows_in_some_timing(&program, &with_pause(24), 20.0, 4));
        assert!(!follows_in_some_timing(&program, &with_pause(8), 20.0, 4));
    }

    fn judged(motion: StepMotion, amount: Amount, velocities: &[BodyVelocity]) -> bool {
        let program = RobotProgram {
            steps: vec![Step {
                motion,
                amount,
                pace: Pace::Normal,
            }],
            gait: Gait::Trot,
        };
        let spans = [FrameSpan {
            start: 0,
            end: velocities.len(),
        }];
        let spanned = check_program(&program, &spans, velocities.len(), velocities, 20.0).follows;
        assert_eq!(
            spanned,
            follows_in_some_timing(&program, velocities, 20.0, 4)
        );
        spanned
    }

    #[test]
    fn named_distances_must_come_within_a_third() {
        // 40 frames at 1 m/s: 2 m.
        let walk = frames(40, BodyVelocity::new(1.0, 0.0, 0.0));
        let forward = |m| judged(StepMotion::Forward, Amount::Meters(m), &walk);
        assert!(forward(2.0) && forward(1.6) && forward(2.9));
        assert!(!forward(1.4) && !forward(3.1) && !forward(0.5));
        // Without an amount any forward progress does.
        assert!(judged(StepMotion::Forward, Amount::Unspecified, &walk[..4]));
        let strafe = frames(20, BodyVelocity::new(0.0, -0.5, 0.0));
        let side = |m| {
            judged(
                StepMotion::SideStep { side: Side::Right },
                Amount::Meters(m),
                &strafe,
            )
        };
        assert!(side(0.5) && !side(1.0));
        let back = frames(20, BodyVelocity::new(-1.0, 0.0, 0.0));
        assert!(judged(StepMotion::Backward, Amount::Meters(1.0), &back));
        assert!(!judged(StepMotion::Backward, Amount::Meters(2.0), &back));
    }

    #[test]
    fn named_angles_must_come_within_a_third() {
        let yaw = |radians: f32| frames(20, BodyVelocity::new(0.0, 0.0, radians));
        let left = |degrees: f32, turned: f32| {
            judged(
                StepMotion::Turn { side: Side::Left },
                Amount::Degrees(degrees),
                &yaw(turned.to_radians()),
            )
        };
        assert!(left(90.0, 90.0) && left(90.0, 70.0) && !left(90.0, 50.0) && !left(90.0, 130.0));
        assert!(!left(90.0, -90.0));
        // "Turn around" names half a turn: 6 degrees no longer pass, 170 do.
        let around = |turned: f32| {
            judged(
                StepMotion::TurnAround { side: Side::Left },
                Amount::Unspecified,
                &yaw(turned.to_radians()),
            )
        };
        assert!(!around(6.0) && around(170.0) && !around(250.0));
        // A turn without an amount is judged on its direction.
        assert!(judged(
            StepMotion::Turn { side: Side::Left },
            Amount::Unspecified,
            &yaw(20f32.to_radians())
        ));
        let spin = |n, turned: f32| {
            judged(
                StepMotion::Spin { side: Side::Right },
                Amount::Turns(n),
                &yaw(-turned.to_radians()),
            )
        };
        assert!(spin(2, 700.0) && !spin(2, 360.0) && spin(1, 360.0));
    }

    #[test]
    fn a_circle_of_a_named_radius_must_travel_its_circumference() {
        // A full circle in 4 s at 0.8 m/s: radius 0.51 m.
        let circle = frames(80, BodyVelocity::new(0.8, 0.0, std::f32::consts::TAU / 4.0));
        let radius = |r| {
            judged(
                StepMotion::Circle { side: Side::Left },
                Amount::Radius(r),
                &circle,
            )
        };
        assert!(radius(0.5) && !radius(1.5));
        assert!(judged(
            StepMotion::Circle { side: Side::Left },
            Amount::Unspecified,
            &circle
        ));
        assert!(!judged(
            StepMotion::Circle { side: Side::Left },
            Amount::Unspecified,
            &circle[..40]
        ));
    }

    #[test]
    fn unusable_spans_fall_back_to_equal_shares() {
        assert_eq!(
            step_spans(&[], 60, 30, 3),
            vec![(0, 10), (10, 20), (20, 30)]
        );
        let spans = [FrameSpan { start: 0, end: 90 }];
        assert_eq!(step_spans(&spans, 60, 30, 1), vec![(0, 30)]);
        assert_eq!(step_spans(&spans, 100, 50, 1), vec![(0, 45)]);
    }

    #[test]
    fn circles_stops_and_arcs() {
        let circle = RobotProgram {
            steps: vec![
                step(StepMotion::Circle { side: Side::Right }),
                step(StepMotion::Stop),
            ],
            gait: Gait::Gallop,
        };
        // A full clockwise circle ends where it began; then standing.
        let mut v = frames(
            80,
            BodyVelocity::new(0.8, 0.0, -std::f32::consts::TAU / 4.0),
        );
        v.extend(frames(20, BodyVelocity::ZERO));
        let spans = [
            FrameSpan { start: 0, end: 80 },
            FrameSpan {
                start: 80,
                end: 100,
            },
        ];
        assert!(check_program(&circle, &spans, 100, &v, 20.0).follows);
        assert!(!check_program(&circle.mirrored(), &spans, 100, &v, 20.0).follows);
    }

    #[test]
    fn real_test_trajectories_follow_their_programs() {
        let mut samples = generate_robot_samples(11, Split::Test, 240);
        samples.extend(generate_robot_samples(11, Split::Train, 240));
        let failed: Vec<_> = samples
            .iter()
            .map(|s| {
                let c = check_program(&s.program, &s.spans, s.frames, &s.velocities, 20.0);
                assert!(
                    follows_in_some_timing(&s.program, &s.velocities, 20.0, 4),
                    "{}",
                    s.id
                );
                (s, c)
            })
            .filter(|(_, c)| !c.follows)
            .map(|(s, c)| (s.id.clone(), c.steps))
            .collect();
        assert!(failed.is_empty(), "{failed:#?}");
    }

    #[test]
    fn robot_features_summarise_a_motion() {
        let v = frames(40, BodyVelocity::new(1.0, 0.0, 0.0));
        let f = robot_features(&v, 20.0);
        assert_eq!(f.len(), ROBOT_FEATURE_NAMES.len());
        assert_eq!(&f[..4], &[1.0, 0.0, 1.0, 1.0]);
        assert_eq!(f[12], 2.0);
        assert!((f[13] - 2.0).abs() < 1e-5);
        assert_eq!(robot_features(&[], 20.0), vec![0.0; 16]);
    }
}
