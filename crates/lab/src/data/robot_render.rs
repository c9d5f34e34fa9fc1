//! Renders robot programs to SE(2) body-velocity trajectories at 20 fps, the way an expert
//! tele-operator drives: smooth acceleration ramps to a cruise speed, a small reaction pause
//! between steps, slight stick noise and gait ripple while moving, and an explicit stop at
//! the end.

use std::f32::consts::{FRAC_PI_2, PI, TAU};

use motionglot_core::motion::robot::{BodyVelocity, VelocityLimits, FPS};

use super::curves::raised_cosine;
use super::rng::{normal, uniform, SampleRng};
use super::robot_commands::{Amount, Gait, RobotProgram, Step, StepMotion};
use super::{FrameSpan, Pace, Side};

/// 20 s: the model emits at most 100 tokens of 4 frames.
pub const MAX_ROBOT_FRAMES: usize = 400;
/// 1 s.
pub const MIN_ROBOT_FRAMES: usize = 20;
/// Frames per motion token; trajectories are padded with standing frames to a multiple.
pub const FRAMES_PER_TOKEN: usize = 4;

/// A rendered trajectory and the frames each program step occupies.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Rendered {
    pub velocities: Vec<BodyVelocity>,
    pub spans: Vec<FrameSpan>,
}

/// Which velocity component a travel target is measured on.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Axis {
    Forward,
    Left,
    Yaw,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Extent {
    /// Metres (or radians for [`Axis::Yaw`]) to cover on one axis.
    Travel(Axis, f32),
    Duration(f32),
}

/// Accelerations a Spot-like robot reaches comfortably (m/s^2, rad/s^2).
const LINEAR_ACCEL: [f32; 2] = [2.0, 2.5];
const YAW_ACCEL: f32 = 3.0;
const MIN_RAMP_S: f32 = 0.3;
/// Operators hit commanded amounts to within a few percent.
const AMOUNT_ERROR_SIGMA: f32 = 0.03;
const STICK_NOISE: [f32; 3] = [0.02, 0.015, 0.03];
const NOISE_CORRELATION: f32 = 0.9;

/// Renders a program; `None` when it would last longer than [`MAX_ROBOT_FRAMES`].
pub(crate) fn render_program(program: &RobotProgram, rng: &mut SampleRng) -> Option<Rendered> {
    let mut velocities = vec![BodyVelocity::ZERO; pause_frames(rng, 2, 5)];
    let mut spans = Vec::with_capacity(program.steps.len());
    for (index, step) in program.steps.iter().enumerate() {
        if index > 0 {
            velocities.extend(vec![BodyVelocity::ZERO; pause_frames(rng, 2, 6)]);
        }
        let start = velocities.len();
        velocities.extend(render_step(step, program.gait, rng));
        spans.push(FrameSpan {
            start,
            end: velocities.len(),
        });
    }
    velocities.extend(vec![BodyVelocity::ZERO; pause_frames(rng, 3, 6)]);
    pad_to_tokens(&mut velocities);
    let limits = VelocityLimits::default();
    for v in &mut velocities {
        *v = limits.clamp(*v).0;
    }
    (velocities.len() <= MAX_ROBOT_FRAMES).then_some(Rendered { velocities, spans })
}

fn pause_frames(rng: &mut SampleRng, low: usize, high: usize) -> usize {
    low + super::rng::below(rng, high - low + 1)
}

/// Standing frames at the end up to a whole number of tokens and at least one second.
fn pad_to_tokens(velocities: &mut Vec<BodyVelocity>) {
    let target = velocities
        .len()
        .max(MIN_ROBOT_FRAMES)
        .next_multiple_of(FRAMES_PER_TOKEN);
    velocities.resize(target, BodyVelocity::ZERO);
}

fn render_step(step: &Step, gait: Gait, rng: &mut SampleRng) -> Vec<BodyVelocity> {
    let cruise = cruise_velocity(step, gait, rng);
    let extent = match extent(step, rng) {
        Extent::Travel(axis, target) => {
            let error = normal(rng, AMOUNT_ERROR_SIGMA).clamp(-0.08, 0.08);
            Extent::Travel(axis, target * (1.0 + error))
        }
        duration => duration,
    };
    if step.motion == StepMotion::Stop {
        let Extent::Duration(seconds) = extent else {
            return Vec::new();
        };
        return vec![BodyVelocity::ZERO; seconds_to_frames(seconds)];
    }
    let ramp = ramp_seconds(cruise, gait);
    let (envelope, scale) = envelope_for(extent, cruise, ramp);
    let mut noise = StickNoise::default();
    let ripple = Ripple::new(gait, rng);
    envelope
        .iter()
        .enumerate()
        .map(|(frame, &e)| {
            let [nf, nl, ny] = noise.next(rng);
            let [rf, rl] = ripple.at(frame);
            BodyVelocity::new(
                scale * cruise.forward * e + (nf + rf) * e,
                scale * cruise.left * e + (nl + rl) * e,
                scale * cruise.yaw_rate * e + ny * e,
            )
        })
        .collect()
}

fn seconds_to_frames(seconds: f32) -> usize {
    (seconds * FPS).round().max(1.0) as usize
}

/// The cruise command of a step: a speed for its pace (with the operator's own variation),
/// faster under the bounding gait, signed by its direction.
fn cruise_velocity(step: &Step, gait: Gait, rng: &mut SampleRng) -> BodyVelocity {
    let pace = match step.pace {
        Pace::Slow => 0,
        Pace::Normal => 1,
        Pace::Fast => 2,
    };
    let (linear_gain, yaw_gain) = match gait {
        Gait::Trot => (1.0, 1.0),
        Gait::Gallop => (1.15, 1.1),
    };
    let jitter = uniform(rng, 0.9, 1.1);
    let linear = |table: [f32; 3]| table[pace] * linear_gain * jitter;
    let yaw = |table: [f32; 3]| table[pace] * yaw_gain * jitter;
    let sign = |side: Side| match side {
        Side::Left => 1.0,
        Side::Right => -1.0,
    };
    let command = match step.motion {
        StepMotion::Forward => BodyVelocity::new(linear([0.4, 0.8, 1.3]), 0.0, 0.0),
        StepMotion::Backward => BodyVelocity::new(-linear([0.3, 0.5, 0.8]), 0.0, 0.0),
        StepMotion::SideStep { side } => {
            BodyVelocity::new(0.0, sign(side) * linear([0.25, 0.4, 0.65]), 0.0)
        }
        StepMotion::Turn { side } | StepMotion::TurnAround { side } => {
            BodyVelocity::new(0.0, 0.0, sign(side) * yaw([0.45, 0.75, 1.1]))
        }
        StepMotion::Spin { side } => BodyVelocity::new(0.0, 0.0, sign(side) * yaw([0.6, 0.9, 1.3])),
        StepMotion::Arc { side } => {
            let speed = linear([0.4, 0.7, 1.0]);
            let radius = uniform(rng, 1.0, 2.0);
            BodyVelocity::new(speed, 0.0, sign(side) * speed / radius)
        }
        StepMotion::Circle { side } => {
            let radius = match step.amount {
                Amount::Radius(r) if r > 0.0 => r,
                _ => uniform(rng, 0.8, 1.5),
            };
            // Tight circles are driven slower so the turn rate stays within the robot's limit.
            let speed = linear([0.4, 0.7, 0.95]).min(1.3 * radius);
            BodyVelocity::new(speed, 0.0, sign(side) * speed / radius)
        }
        StepMotion::Stop => BodyVelocity::ZERO,
    };
    within_limits(command)
}

/// Cruise commands keep a margin below the limits for noise, ripple and the exact-travel
/// rescale, so that clamping never eats into a commanded amount.
fn within_limits(v: BodyVelocity) -> BodyVelocity {
    const MARGIN: f32 = 0.9;
    let limits = VelocityLimits::default();
    let forward_max = if v.forward >= 0.0 {
        limits.forward_max
    } else {
        limits.backward_max
    };
    let factor = [
        (v.forward.abs(), forward_max),
        (v.left.abs(), limits.lateral_max),
        (v.yaw_rate.abs(), limits.yaw_rate_max),
    ]
    .into_iter()
    .filter(|(speed, _)| *speed > 0.0)
    .fold(1.0f32, |f, (speed, limit)| f.min(MARGIN * limit / speed));
    BodyVelocity::new(v.forward * factor, v.left * factor, v.yaw_rate * factor)
}

fn extent(step: &Step, rng: &mut SampleRng) -> Extent {
    let degrees = |d: f32| d.to_radians();
    let linear_axis = match step.motion {
        StepMotion::SideStep { .. } => Axis::Left,
        _ => Axis::Forward,
    };
    match (step.motion, step.amount) {
        (StepMotion::Stop, Amount::Seconds(s)) => Extent::Duration(s),
        (StepMotion::Stop, _) => Extent::Duration(uniform(rng, 1.0, 2.0)),
        (StepMotion::Forward | StepMotion::Backward | StepMotion::SideStep { .. }, amount) => {
            match amount {
                Amount::Meters(m) => Extent::Travel(linear_axis, m),
                Amount::Seconds(s) => Extent::Duration(s),
                _ => Extent::Duration(uniform(rng, 2.0, 4.0)),
            }
        }
        (StepMotion::Turn { .. } | StepMotion::Arc { .. }, Amount::Degrees(d)) => {
            Extent::Travel(Axis::Yaw, degrees(d))
        }
        (StepMotion::Turn { .. } | StepMotion::Arc { .. }, _) => {
            Extent::Travel(Axis::Yaw, FRAC_PI_2)
        }
        (StepMotion::TurnAround { .. }, _) => Extent::Travel(Axis::Yaw, PI),
        (StepMotion::Spin { .. }, Amount::Turns(n)) => {
            Extent::Travel(Axis::Yaw, TAU * f32::from(n))
        }
        (StepMotion::Spin { .. }, _) => Extent::Travel(Axis::Yaw, TAU),
        (StepMotion::Circle { .. }, _) => Extent::Travel(Axis::Yaw, TAU),
    }
}

fn ramp_seconds(cruise: BodyVelocity, gait: Gait) -> f32 {
    let accel = LINEAR_ACCEL[usize::from(gait == Gait::Gallop)];
    let linear = cruise.forward.abs().max(cruise.left.abs()) / accel;
    let yaw = cruise.yaw_rate.abs() / YAW_ACCEL;
    linear.max(yaw).max(MIN_RAMP_S)
}

/// The per-frame speed envelope (raised-cosine ramps around a cruise at 1) and the factor on
/// the cruise velocity that makes a travel target come out exactly.
fn envelope_for(extent: Extent, cruise: BodyVelocity, ramp: f32) -> (Vec<f32>, f32) {
    match extent {
        Extent::Duration(seconds) => (envelope(seconds, ramp.min(seconds / 2.0)), 1.0),
        Extent::Travel(axis, target) => {
            let speed = match axis {
                Axis::Forward => cruise.forward,
                Axis::Left => cruise.left,
                Axis::Yaw => cruise.yaw_rate,
            }
            .abs();
            if speed <= 0.0 {
                return (Vec::new(), 0.0);
            }
            // Area of the envelope is (total - ramp) seconds at cruise speed.
            let total = (target / speed + ramp).max(2.0 * ramp);
            let shape = envelope(total, ramp);
            let area: f32 = shape.iter().sum::<f32>() * speed / FPS;
            let scale = if area > 0.0 { target / area } else { 0.0 };
            (shape, scale)
        }
    }
}

fn envelope(seconds: f32, ramp: f32) -> Vec<f32> {
    let frames = seconds_to_frames(seconds);
    let total = frames as f32 / FPS;
    (0..frames)
        .map(|frame| {
            let t = (frame as f32 + 0.5) / FPS;
            raised_cosine(t / ramp) * raised_cosine((total - t) / ramp)
        })
        .collect()
}

/// Correlated (first-order autoregressive) joystick noise on the three axes.
#[derive(Default)]
struct StickNoise {
    state: [f32; 3],
}

impl StickNoise {
    fn next(&mut self, rng: &mut SampleRng) -> [f32; 3] {
        let fresh = (1.0 - NOISE_CORRELATION * NOISE_CORRELATION).sqrt();
        for (state, sigma) in self.state.iter_mut().zip(STICK_NOISE) {
            *state = NOISE_CORRELATION * *state + fresh * normal(rng, sigma);
        }
        self.state
    }
}

/// The body oscillation of the gait as the velocity estimate sees it: a trot sways sideways
/// at its step rate, a bound surges forward and back.
struct Ripple {
    forward: f32,
    left: f32,
    hz: f32,
    phase: f32,
}

impl Ripple {
    fn new(gait: Gait, rng: &mut SampleRng) -> Self {
        let phase = uniform(rng, 0.0, TAU);
        match gait {
            Gait::Trot => Self {
                forward: 0.0,
                left: 0.015,
                hz: uniform(rng, 1.7, 2.0),
                phase,
            },
            Gait::Gallop => Self {
                forward: 0.05,
                left: 0.0,
                hz: uniform(rng, 2.4, 2.8),
                phase,
            },
        }
    }

    fn at(&self, frame: usize) -> [f32; 2] {
        let wave = (TAU * self.hz * frame as f32 / FPS + self.phase).sin();
        [self.forward * wave, self.left * wave]
    }
}

/// The same path driven `factor` times faster (slower below 1): velocities are resampled so
/// that every new frame carries exactly the displacement of the time it covers.
pub(crate) fn time_scaled(rendered: &Rendered, factor: f32) -> Rendered {
    let source = &rendered.velocities;
    let frames = (source.len() as f32 / factor).ceil() as usize;
    let mut velocities: Vec<BodyVelocity> = (0..frames)
        .map(|frame| {
            let (from, to) = (frame as f32 * factor, (frame + 1) as f32 * factor);
            let mut sum = BodyVelocity::ZERO;
            let first = from.floor() as usize;
            for (index, v) in source.iter().enumerate().skip(first) {
                if index as f32 >= to {
                    break;
                }
                let overlap = (to.min(index as f32 + 1.0) - from.max(index as f32)).max(0.0);
                sum.forward += v.forward * overlap;
                sum.left += v.left * overlap;
                sum.yaw_rate += v.yaw_rate * overlap;
            }
            sum
        })
        .collect();
    pad_to_tokens(&mut velocities);
    let spans = rendered
        .spans
        .iter()
        .map(|span| FrameSpan {
            start: (span.start as f32 / factor).floor() as usize,
            end: ((span.end as f32 / factor).ceil() as usize).min(frames),
        })
        .collect();
    Rendered { velocities, spans }
}

/// The fastest playback factor that keeps every axis within the robot's limits.
pub(crate) fn max_speedup(velocities: &[BodyVelocity]) -> f32 {
    let limits = VelocityLimits::default();
    velocities.iter().fold(f32::INFINITY, |factor, v| {
        let forward_limit = if v.forward >= 0.0 {
            limits.forward_max
        } else {
            limits.backward_max
        };
        [
            (v.forward.abs(), forward_limit),
            (v.left.abs(), limits.lateral_max),
            (v.yaw_rate.abs(), limits.yaw_rate_max),
        ]
        .into_iter()
        .filter(|(speed, _)| *speed > 1e-6)
        .fold(factor, |f, (speed, limit)| f.min(limit / speed))
    })
}

/// The same trajectory with left and right exchanged.
pub(crate) fn mirrored(rendered: &Rendered) -> Rendered {
    let velocities = rendered
        .velocities
        .iter()
        .map(|v| BodyVelocity::new(v.forward, -v.left, -v.yaw_rate))
        .collect();
    Rendered {
        velocities,
        spans: rendered.spans.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::rng::{sample_rng, Stream};
    use crate::data::splits::Split;
    use motionglot_core::motion::robot::{integrate, Pose2};

    fn single(motion: StepMotion, amount: Amount, pace: Pace) -> RobotProgram {
        RobotProgram {
            steps: vec![Step {
                motion,
                amount,
                pace,
            }],
            gait: Gait::Trot,
        }
    }

    fn end_pose(rendered: &Rendered) -> Pose2 {
        *integrate(&rendered.velocities, FPS, Pose2::default())
            .unwrap()
            .last()
            .unwrap()
    }

    #[test]
    fn distances_and_angles_come_out_within_operator_error() {
        let mut rng = sample_rng(1, Stream::Robot, Split::Train, 0);
        let forward = single(StepMotion::Forward, Amount::Meters(2.0), Pace::Normal);
        let end = end_pose(&render_program(&forward, &mut rng).unwrap());
        assert!((end.x - 2.0).abs() < 0.25 && end.y.abs() < 0.2, "{end:?}");
        let turn = single(
            StepMotion::Turn { side: Side::Right },
            Amount::Degrees(90.0),
            Pace::Fast,
        );
        let end = end_pose(&render_program(&turn, &mut rng).unwrap());
        assert!((end.heading + FRAC_PI_2).abs() < 0.2, "{end:?}");
        assert!(end.x.hypot(end.y) < 0.2);
    }

    #[test]
    fn trajectories_start_and_end_standing_in_whole_tokens() {
        let mut rng = sample_rng(2, Stream::Robot, Split::Train, 0);
        let program = single(StepMotion::Stop, Amount::Seconds(1.0), Pace::Normal);
        let rendered = render_program(&program, &mut rng).unwrap();
        assert!(rendered.velocities.len() >= MIN_ROBOT_FRAMES);
        assert!(rendered.velocities.len().is_multiple_of(FRAMES_PER_TOKEN));
        assert!(rendered.velocities.iter().all(|v| *v == BodyVelocity::ZERO));
        let walk = single(StepMotion::Forward, Amount::Unspecified, Pace::Fast);
        let rendered = render_program(&walk, &mut rng).unwrap();
        assert_eq!(rendered.velocities[0], BodyVelocity::ZERO);
        assert_eq!(*rendered.velocities.last().unwrap(), BodyVelocity::ZERO);
    }

    #[test]
    fn time_scaling_keeps_the_path_and_shortens_the_clock() {
        let mut rng = sample_rng(3, Stream::Robot, Split::Train, 0);
        let arc = single(
            StepMotion::Arc { side: Side::Left },
            Amount::Degrees(90.0),
            Pace::Normal,
        );
        let rendered = render_program(&arc, &mut rng).unwrap();
        let fast = time_scaled(&rendered, 1.2);
        let slow = time_scaled(&rendered, 0.8);
        assert!(fast.velocities.len() < rendered.velocities.len());
        assert!(slow.velocities.len() > rendered.velocities.len());
        let reference = end_pose(&rendered);
        for scaled in [fast, slow] {
            let end = end_pose(&scaled);
            assert!((end.x - reference.x).abs() < 0.05 && (end.y - reference.y).abs() < 0.05);
            assert!((end.heading - reference.heading).abs() < 0.02);
        }
        assert!(max_speedup(&rendered.velocities) > 1.0);
    }
}
