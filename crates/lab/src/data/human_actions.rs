//! The human actions: labelled, parameterised procedural motions on the HumanML3D skeleton.
//!
//! Every action starts in the neutral standing pose and (except sitting down without
//! getting up) ends in it, wherever it has moved the body, so actions chain without blending.
//! Standing actions keep both feet planted (the kicking foot aside); locomotion plants each
//! foot for its stance phase (see the gait module).

use std::f32::consts::{PI, TAU};

use serde::{Deserialize, Serialize};

use motionglot_core::motion::human::{Joint, Skeleton, FPS};

use super::body::{
    hanging_wrist, hip_width, pitch, reachable_height, roll, spine_share, ArmPose, BodyFrame, Root,
    LEFT, RIGHT,
};
use super::curves::{keyframes, keyframes1, raised_cosine, window};
use super::gait::{circle_path, locomotion, straight_path, turn_path, GaitStyle};
use super::rng::{chance, pick, uniform, SampleRng};
use super::{Pace, Side};

/// The action classes (labels without parameters).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionKind {
    Walk,
    WalkBackward,
    WalkCircle,
    Run,
    Jump,
    Wave,
    RaiseArms,
    Clap,
    Squat,
    Kick,
    TurnAround,
    Bow,
    SitDown,
    Stretch,
}

impl ActionKind {
    pub const ALL: [ActionKind; 14] = [
        ActionKind::Walk,
        ActionKind::WalkBackward,
        ActionKind::WalkCircle,
        ActionKind::Run,
        ActionKind::Jump,
        ActionKind::Wave,
        ActionKind::RaiseArms,
        ActionKind::Clap,
        ActionKind::Squat,
        ActionKind::Kick,
        ActionKind::TurnAround,
        ActionKind::Bow,
        ActionKind::SitDown,
        ActionKind::Stretch,
    ];

    pub fn label(self) -> &'static str {
        match self {
            ActionKind::Walk => "walk",
            ActionKind::WalkBackward => "walk_backward",
            ActionKind::WalkCircle => "walk_circle",
            ActionKind::Run => "run",
            ActionKind::Jump => "jump",
            ActionKind::Wave => "wave",
            ActionKind::RaiseArms => "raise_arms",
            ActionKind::Clap => "clap",
            ActionKind::Squat => "squat",
            ActionKind::Kick => "kick",
            ActionKind::TurnAround => "turn_around",
            ActionKind::Bow => "bow",
            ActionKind::SitDown => "sit_down",
            ActionKind::Stretch => "stretch",
        }
    }

    /// Whether the feet stay planted throughout (the kicking foot excepted).
    pub fn is_standing(self) -> bool {
        !matches!(
            self,
            ActionKind::Walk
                | ActionKind::WalkBackward
                | ActionKind::WalkCircle
                | ActionKind::Run
                | ActionKind::Jump
                | ActionKind::TurnAround
        )
    }

    /// A safe upper bound on the shortest clip the generator makes, used to share a
    /// composition's time budget.
    fn min_seconds(self) -> f32 {
        match self {
            ActionKind::Walk | ActionKind::WalkBackward => 3.0,
            ActionKind::WalkCircle => 4.8,
            ActionKind::Run => 3.4,
            ActionKind::Jump => 5.0,
            ActionKind::Wave | ActionKind::Kick => 1.8,
            ActionKind::RaiseArms | ActionKind::Clap | ActionKind::Bow => 2.2,
            ActionKind::Squat => 4.6,
            ActionKind::TurnAround => 2.4,
            ActionKind::SitDown => 3.6,
            ActionKind::Stretch => 3.2,
        }
    }
}

/// One action with its parameters. Left and right are the performer's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Action {
    Walk {
        pace: Pace,
    },
    WalkBackward {
        pace: Pace,
    },
    /// Once around a circle; to the left is counter-clockwise seen from above.
    WalkCircle {
        side: Side,
    },
    Run {
        pace: Pace,
    },
    Jump {
        count: u8,
        forward: bool,
    },
    Wave {
        side: Side,
    },
    RaiseArms,
    Clap,
    Squat {
        count: u8,
    },
    Kick {
        side: Side,
    },
    TurnAround {
        side: Side,
    },
    Bow,
    /// Sits on an (invisible) chair; ends seated unless `stand_up`.
    SitDown {
        stand_up: bool,
    },
    Stretch,
}

impl Action {
    pub fn kind(&self) -> ActionKind {
        match self {
            Action::Walk { .. } => ActionKind::Walk,
            Action::WalkBackward { .. } => ActionKind::WalkBackward,
            Action::WalkCircle { .. } => ActionKind::WalkCircle,
            Action::Run { .. } => ActionKind::Run,
            Action::Jump { .. } => ActionKind::Jump,
            Action::Wave { .. } => ActionKind::Wave,
            Action::RaiseArms => ActionKind::RaiseArms,
            Action::Clap => ActionKind::Clap,
            Action::Squat { .. } => ActionKind::Squat,
            Action::Kick { .. } => ActionKind::Kick,
            Action::TurnAround { .. } => ActionKind::TurnAround,
            Action::Bow => ActionKind::Bow,
            Action::SitDown { .. } => ActionKind::SitDown,
            Action::Stretch => ActionKind::Stretch,
        }
    }

    /// The conservative time budget the action needs.
    pub(crate) fn min_seconds(&self) -> f32 {
        match self {
            Action::Jump { count, .. } => 0.2 + 1.75 * f32::from(*count),
            Action::Squat { count } => 0.4 + 1.4 * f32::from(*count),
            Action::SitDown { stand_up: false } => 2.2,
            other => other.kind().min_seconds(),
        }
    }
}

fn random_side(rng: &mut SampleRng) -> Side {
    if chance(rng, 0.5) {
        Side::Left
    } else {
        Side::Right
    }
}

/// Parameters for an action of `kind`; `last` says whether nothing follows it (only then may
/// a sitting action end seated).
pub(crate) fn sample_action(kind: ActionKind, rng: &mut SampleRng, last: bool) -> Action {
    match kind {
        ActionKind::Walk => Action::Walk {
            pace: pick(rng, &[Pace::Slow, Pace::Normal, Pace::Normal, Pace::Fast]),
        },
        ActionKind::WalkBackward => Action::WalkBackward {
            pace: pick(rng, &[Pace::Slow, Pace::Normal]),
        },
        ActionKind::WalkCircle => Action::WalkCircle {
            side: random_side(rng),
        },
        ActionKind::Run => Action::Run {
            pace: pick(rng, &[Pace::Normal, Pace::Fast]),
        },
        ActionKind::Jump => Action::Jump {
            count: pick(rng, &[1, 1, 2, 3]),
            forward: chance(rng, 0.5),
        },
        ActionKind::Wave => Action::Wave {
            side: random_side(rng),
        },
        ActionKind::RaiseArms => Action::RaiseArms,
        ActionKind::Clap => Action::Clap,
        ActionKind::Squat => Action::Squat {
            count: pick(rng, &[1, 2, 3]),
        },
        ActionKind::Kick => Action::Kick {
            side: random_side(rng),
        },
        ActionKind::TurnAround => Action::TurnAround {
            side: random_side(rng),
        },
        ActionKind::Bow => Action::Bow,
        ActionKind::SitDown => Action::SitDown {
            stand_up: !last || chance(rng, 0.5),
        },
        ActionKind::Stretch => Action::Stretch,
    }
}

/// The frames of `action` starting from the neutral pose at `start`, lasting about
/// `max_seconds` at most (an action shortens its timing to fit, down to its minimum).
pub(crate) fn perform(
    action: &Action,
    skeleton: &Skeleton,
    start: Root,
    max_seconds: f32,
    rng: &mut SampleRng,
) -> Vec<BodyFrame> {
    let body = Performer {
        skeleton,
        start,
        max: max_seconds,
    };
    match *action {
        Action::Walk { pace } => body.walk(pace, rng),
        Action::WalkBackward { pace } => body.walk_backward(pace, rng),
        Action::WalkCircle { side } => body.walk_circle(side, rng),
        Action::Run { pace } => body.run(pace, rng),
        Action::Jump { count, forward } => body.jump(count, forward, rng),
        Action::Wave { side } => body.wave(side, rng),
        Action::RaiseArms => body.raise_arms(rng),
        Action::Clap => body.clap(rng),
        Action::Squat { count } => body.squat(count, rng),
        Action::Kick { side } => body.kick(side, rng),
        Action::TurnAround { side } => body.turn_around(side, rng),
        Action::Bow => body.bow(rng),
        Action::SitDown { stand_up } => body.sit_down(stand_up, rng),
        Action::Stretch => body.stretch(rng),
    }
}

/// +1 for the left side (the body's +x), -1 for the right.
fn sign(side: Side) -> f32 {
    match side {
        Side::Left => 1.0,
        Side::Right => -1.0,
    }
}

fn index(side: Side) -> usize {
    match side {
        Side::Left => LEFT,
        Side::Right => RIGHT,
    }
}

/// Seconds after which every locomotion clip has settled, on top of its moving time.
const LOCOMOTION_SETTLE_S: f32 = 1.3;
const GRAVITY: f32 = 9.81;

struct Performer<'a> {
    skeleton: &'a Skeleton,
    start: Root,
    max: f32,
}

impl Performer<'_> {
    /// A duration drawn from [low, high], shortened to the budget but not below `floor`.
    fn duration(&self, rng: &mut SampleRng, low: f32, high: f32, floor: f32) -> f32 {
        uniform(rng, low, high).min(self.max).max(floor)
    }

    /// Frames of `seconds` standing at the start, each adjusted by `shape(t, frame)`; the
    /// pelvis is then lowered where needed so that the feet in `planted` stay on the floor.
    fn standing(
        &self,
        seconds: f32,
        planted: impl Fn(f32) -> [bool; 2],
        shape: impl Fn(f32, &mut BodyFrame),
    ) -> Vec<BodyFrame> {
        let frames = (seconds * FPS).round() as usize + 1;
        (0..frames)
            .map(|i| {
                let t = i as f32 / FPS;
                let mut frame = BodyFrame::standing(self.skeleton, self.start);
                shape(t, &mut frame);
                frame.pelvis[1] =
                    reachable_height(self.skeleton, &frame, planted(t), frame.pelvis[1]);
                frame
            })
            .collect()
    }

    fn pelvis_height(&self) -> f32 {
        self.skeleton.pelvis_height()
    }

    fn walk_style(speed: f32) -> GaitStyle {
        GaitStyle {
            cadence: 0.75 + 0.3 * speed,
            duty: 0.58,
            lift: 0.07,
            height: 0.9 - 0.03 * (speed - 1.0).max(0.0),
            arm_swing: 0.25 + 0.1 * speed,
            elbow: 0.25,
            lean: 0.04,
            ramp: 0.6,
        }
    }

    fn walk(&self, pace: Pace, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let speed = match pace {
            Pace::Slow => uniform(rng, 0.7, 0.9),
            Pace::Normal => uniform(rng, 1.0, 1.3),
            Pace::Fast => uniform(rng, 1.4, 1.7),
        };
        let seconds = uniform(rng, 2.5, 6.0)
            .min(self.max - LOCOMOTION_SETTLE_S)
            .max(1.5);
        let path = straight_path(self.start, speed, seconds, 0.6);
        locomotion(self.skeleton, &path, &Self::walk_style(speed))
    }

    fn walk_backward(&self, pace: Pace, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let speed = match pace {
            Pace::Slow => uniform(rng, 0.4, 0.6),
            _ => uniform(rng, 0.7, 0.9),
        };
        let seconds = uniform(rng, 2.5, 5.0)
            .min(self.max - LOCOMOTION_SETTLE_S)
            .max(1.5);
        let path = straight_path(self.start, -speed, seconds, 0.6);
        let style = GaitStyle {
            cadence: 0.8 + 0.3 * speed,
            duty: 0.6,
            lift: 0.06,
            height: 0.9,
            arm_swing: -0.2,
            elbow: 0.2,
            lean: 0.06,
            ramp: 0.6,
        };
        locomotion(self.skeleton, &path, &style)
    }

    fn walk_circle(&self, side: Side, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let speed = uniform(rng, 0.9, 1.2);
        let fits = (self.max - LOCOMOTION_SETTLE_S - 0.6) * speed / TAU;
        let radius = uniform(rng, 0.8, 1.3).min(fits).max(0.6);
        let path = circle_path(self.start, speed, radius, sign(side), 0.6);
        locomotion(self.skeleton, &path, &Self::walk_style(speed))
    }

    fn run(&self, pace: Pace, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let (speed, cadence) = match pace {
            Pace::Fast => (uniform(rng, 3.0, 3.6), 1.45),
            _ => (uniform(rng, 2.2, 2.8), 1.3),
        };
        let seconds = uniform(rng, 2.0, 3.5)
            .min(self.max - LOCOMOTION_SETTLE_S)
            .max(1.8);
        let path = straight_path(self.start, speed, seconds, 0.8);
        let style = GaitStyle {
            cadence,
            duty: 0.36,
            lift: 0.16,
            height: 0.86,
            arm_swing: 0.6,
            elbow: 1.3,
            lean: 0.2,
            ramp: 0.8,
        };
        locomotion(self.skeleton, &path, &style)
    }

    fn turn_around(&self, side: Side, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let seconds = self.duration(rng, 1.4, 2.0, 1.2);
        let path = turn_path(self.start, sign(side) * PI, seconds);
        let style = GaitStyle {
            cadence: 1.1,
            duty: 0.6,
            lift: 0.05,
            height: 0.91,
            arm_swing: 0.08,
            elbow: 0.1,
            lean: 0.0,
            ramp: 0.4,
        };
        locomotion(self.skeleton, &path, &style)
    }

    fn jump(&self, count: u8, forward: bool, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let mut root = self.start;
        let mut frames = Vec::new();
        for _ in 0..count {
            let apex = uniform(rng, 0.15, 0.3);
            let distance = if forward { uniform(rng, 0.4, 0.7) } else { 0.0 };
            let jump = self.one_jump(root, apex, distance);
            root = root.moved(distance, 0.0);
            frames.extend(jump);
        }
        frames
    }

    /// Crouch, push off, fly, land and recover; feet planted except in flight.
    fn one_jump(&self, start: Root, apex: f32, distance: f32) -> Vec<BodyFrame> {
        let standing = self.pelvis_height();
        let crouched = standing - 0.2;
        let takeoff = 0.98 * super::body::leg_length(self.skeleton);
        let launch = (2.0 * GRAVITY * apex).sqrt();
        let flight = 2.0 * launch / GRAVITY;
        let [crouch, push, fly, land, recover] = {
            let c = 0.35;
            let p = c + 0.15;
            let f = p + flight;
            let l = f + 0.25;
            [c, p, f, l, l + 0.35]
        };
        let landing = start.moved(distance, 0.0);
        let frames = (recover * FPS).round() as usize + 1;
        let hip = hip_width(self.skeleton);
        (0..frames)
            .map(|i| {
                let t = i as f32 / FPS;
                let height = if t < crouch {
                    standing - 0.2 * raised_cosine(t / crouch)
                } else if t < push {
                    crouched + (takeoff - crouched) * raised_cosine((t - crouch) / (push - crouch))
                } else if t < fly {
                    let s = t - push;
                    takeoff + launch * s - 0.5 * GRAVITY * s * s
                } else if t < land {
                    takeoff - (takeoff - crouched) * raised_cosine((t - fly) / (land - fly))
                } else {
                    crouched + 0.2 * raised_cosine((t - land) / (recover - land))
                };
                let airborne = t >= push && t < fly;
                let progress = ((t - push) / flight).clamp(0.0, 1.0);
                let root = start.moved(distance * progress, 0.0);
                let mut frame =
                    BodyFrame::standing(self.skeleton, if t < fly { start } else { landing });
                frame.pelvis = root.to_world([0.0, height, 0.0]);
                if airborne {
                    let tuck = 0.12 * (PI * progress).sin();
                    let lifted = height - takeoff + tuck;
                    frame.feet[LEFT].ankle = root.to_world([hip, lifted, 0.0]);
                    frame.feet[RIGHT].ankle = root.to_world([-hip, lifted, 0.0]);
                }
                let arms = keyframes1(
                    t,
                    &[
                        (0.0, 0.0),
                        (crouch, 0.7),
                        (push + 0.1, -2.0),
                        (fly, -1.0),
                        (recover, 0.0),
                    ],
                );
                let lean = keyframes1(
                    t,
                    &[
                        (0.0, 0.0),
                        (crouch, 0.35),
                        (push, 0.05),
                        (fly, 0.05),
                        (land, 0.3),
                        (recover, 0.0),
                    ],
                );
                frame.spine = spine_share(lean, 0.0, 0.0);
                frame.arms = [ArmPose::Joints {
                    shoulder: pitch(arms),
                    elbow: pitch(-0.2 * arms.abs()),
                }; 2];
                if !airborne {
                    frame.pelvis[1] =
                        reachable_height(self.skeleton, &frame, [true; 2], frame.pelvis[1]);
                }
                frame
            })
            .collect()
    }

    fn wave(&self, side: Side, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let seconds = self.duration(rng, 2.0, 4.0, 1.6);
        let hz = uniform(rng, 1.6, 2.4);
        let amplitude = uniform(rng, 0.08, 0.13);
        let s = sign(side);
        let arm = index(side);
        let rest = hanging_wrist(self.skeleton, arm);
        let raised = [s * 0.36, uniform(rng, 0.58, 0.68), 0.12];
        self.standing(
            seconds,
            |_| [true; 2],
            |t, frame| {
                let up = window(t, 0.0, 0.6, seconds - 1.2, 0.6);
                let mut target = raised;
                target[0] += s * amplitude * (TAU * hz * (t - 0.6).max(0.0)).sin();
                frame.arms[arm] = ArmPose::reach_from_rest(up, rest, target, [s, -1.0, -0.3]);
                frame.neck = roll(-0.08 * s * up);
            },
        )
    }

    fn raise_arms(&self, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let seconds = self.duration(rng, 2.2, 3.5, 1.8);
        let peak = uniform(rng, 2.7, 3.0);
        self.standing(
            seconds,
            |_| [true; 2],
            |t, frame| {
                let up = window(t, 0.0, 0.8, seconds - 1.6, 0.8);
                frame.arms = [ArmPose::Joints {
                    shoulder: pitch(-peak * up),
                    elbow: pitch(-0.15 * up),
                }; 2];
                frame.neck = pitch(-0.15 * up);
            },
        )
    }

    fn clap(&self, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let period = uniform(rng, 0.4, 0.6);
        let wanted = pick(rng, &[3.0f32, 4.0, 5.0, 6.0]);
        let claps = wanted.min(((self.max - 1.0) / period).floor()).max(2.0);
        let clapping = claps * period;
        let seconds = clapping + 1.0;
        let rests = [
            hanging_wrist(self.skeleton, LEFT),
            hanging_wrist(self.skeleton, RIGHT),
        ];
        self.standing(
            seconds,
            |_| [true; 2],
            |t, frame| {
                let up = window(t, 0.0, 0.5, clapping, 0.5);
                let beat = ((t - 0.5) / period).clamp(0.0, claps);
                let apart = 0.03 + 0.1 * (1.0 + (TAU * beat).cos());
                for (arm, s) in [(LEFT, 1.0), (RIGHT, -1.0)] {
                    frame.arms[arm] = ArmPose::reach_from_rest(
                        up,
                        rests[arm],
                        [s * apart, 0.32, 0.34],
                        [s, -0.6, -0.6],
                    );
                }
            },
        )
    }

    fn squat(&self, count: u8, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let reps = f32::from(count);
        let period = uniform(rng, 1.6, 2.4).min((self.max - 0.4) / reps).max(1.3);
        let depth = uniform(rng, 0.32, 0.42);
        let seconds = reps * period + 0.4;
        let standing = self.pelvis_height();
        self.standing(
            seconds,
            |_| [true; 2],
            |t, frame| {
                let phase = ((t - 0.2) / period).clamp(0.0, reps);
                let down = 0.5 - 0.5 * (TAU * phase).cos();
                frame.pelvis = self
                    .start
                    .to_world([0.0, standing - depth * down, -0.12 * down]);
                frame.pelvis_tilt = pitch(0.25 * down);
                frame.spine = spine_share(0.3 * down, 0.0, 0.0);
                frame.arms = [ArmPose::Joints {
                    shoulder: pitch(-1.4 * down),
                    elbow: pitch(-0.2 * down),
                }; 2];
            },
        )
    }

    fn kick(&self, side: Side, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let seconds = self.duration(rng, 1.6, 2.2, 1.4);
        let height = uniform(rng, 0.45, 0.6);
        let reach = uniform(rng, 0.6, 0.75);
        let s = sign(side);
        let leg = index(side);
        let hip = hip_width(self.skeleton);
        let standing = self.pelvis_height();
        let keys: [(f32, Joint); 7] = [
            (0.0, [0.0; 3]),
            (0.15, [0.0; 3]),
            (0.35, [0.0, 0.18, -0.25]),
            (0.55, [0.0, height, reach]),
            (0.72, [0.0, 0.15, 0.2]),
            (0.85, [0.0; 3]),
            (1.0, [0.0; 3]),
        ];
        let lifted = move |t: f32| {
            let u = t / seconds;
            u > 0.15 && u < 0.85
        };
        self.standing(
            seconds,
            move |t| {
                let mut planted = [true; 2];
                planted[leg] = !lifted(t);
                planted
            },
            |t, frame| {
                let u = t / seconds;
                let shift = window(u, 0.02, 0.13, 0.7, 0.13);
                let offset = keyframes(u, &keys);
                frame.feet[leg].ankle =
                    self.start
                        .to_world([s * hip + offset[0], offset[1], offset[2]]);
                frame.pelvis =
                    self.start
                        .to_world([-s * 0.05 * shift, standing - 0.03 * shift, 0.0]);
                let effort = keyframes1(
                    u,
                    &[
                        (0.0, 0.0),
                        (0.35, -0.3),
                        (0.55, 1.0),
                        (0.75, 0.2),
                        (0.85, 0.0),
                    ],
                );
                frame.spine = spine_share(-0.2 * effort.max(0.0), 0.0, 0.0);
                let same = ArmPose::Joints {
                    shoulder: pitch(0.4 * effort),
                    elbow: pitch(-0.3 * shift),
                };
                let other = ArmPose::Joints {
                    shoulder: pitch(-0.5 * effort) * roll(-s * 0.3 * shift),
                    elbow: pitch(-0.3 * shift),
                };
                frame.arms[leg] = same;
                frame.arms[1 - leg] = other;
            },
        )
    }

    fn bow(&self, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let seconds = self.duration(rng, 2.2, 3.5, 2.0);
        let depth = uniform(rng, 0.6, 1.0);
        let standing = self.pelvis_height();
        self.standing(
            seconds,
            |_| [true; 2],
            |t, frame| {
                let down = window(t, 0.1, 0.8, seconds - 1.8, 0.8);
                frame.pelvis_tilt = pitch(0.35 * depth * down);
                frame.spine = spine_share(0.65 * depth * down, 0.0, 0.0);
                frame.pelvis =
                    self.start
                        .to_world([0.0, standing - 0.02 * down, -0.08 * depth * down]);
                frame.neck = pitch(0.1 * down);
            },
        )
    }

    fn sit_down(&self, stand_up: bool, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let descend = uniform(rng, 1.2, 1.6);
        let rise = if stand_up {
            uniform(rng, 1.2, 1.6)
        } else {
            0.0
        };
        let hold = uniform(rng, 0.8, 2.0)
            .min(self.max - descend - rise)
            .max(0.6);
        let seconds = descend + hold + rise;
        let standing = self.pelvis_height();
        let seat_drop = uniform(rng, 0.42, 0.47);
        let rests = [
            hanging_wrist(self.skeleton, LEFT),
            hanging_wrist(self.skeleton, RIGHT),
        ];
        self.standing(
            seconds,
            |_| [true; 2],
            |t, frame| {
                let seated = if stand_up {
                    window(t, 0.0, descend, hold, rise)
                } else {
                    raised_cosine(t / descend)
                };
                frame.pelvis =
                    self.start
                        .to_world([0.0, standing - seat_drop * seated, -0.3 * seated]);
                frame.spine = spine_share(0.45 * (PI * seated).sin() + 0.1 * seated, 0.0, 0.0);
                for (arm, s) in [(LEFT, 1.0), (RIGHT, -1.0)] {
                    frame.arms[arm] = ArmPose::reach_from_rest(
                        seated,
                        rests[arm],
                        [s * 0.14, 0.06, 0.26],
                        [s, -0.3, -1.0],
                    );
                }
            },
        )
    }

    fn stretch(&self, rng: &mut SampleRng) -> Vec<BodyFrame> {
        let seconds = self.duration(rng, 3.2, 5.0, 3.0);
        let bend = uniform(rng, 0.25, 0.4);
        let standing = self.pelvis_height();
        self.standing(
            seconds,
            |_| [true; 2],
            |t, frame| {
                let up = window(t, 0.0, 1.0, seconds - 2.0, 1.0);
                let side = bend * (TAU * ((t - 1.0) / (seconds - 2.0)).clamp(0.0, 1.0)).sin();
                frame.spine = spine_share(0.0, side, 0.0);
                frame.pelvis = self.start.to_world([0.12 * side, standing, 0.0]);
                frame.arms = [
                    ArmPose::Joints {
                        shoulder: roll(2.8 * up),
                        elbow: roll(0.2 * up),
                    },
                    ArmPose::Joints {
                        shoulder: roll(-2.8 * up),
                        elbow: roll(-0.2 * up),
                    },
                ];
            },
        )
    }
}
