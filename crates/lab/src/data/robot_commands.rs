//! The command grammar of the robot set: programs of one to three locomotion steps, each a
//! motion with an optional amount and a pace, executed with one gait.

use serde::{Deserialize, Serialize};

use super::rng::{chance, pick, weighted, SampleRng};
use super::robot_text::{A_LITTLE_M, A_LOT_M, SLIGHT_TURN_DEG};
use super::splits::{is_held_out_transition, HELD_OUT_ROBOT_TRANSITIONS};
use super::{Pace, Side};

/// What one step does. Turns, spins and arcs to the left are counter-clockwise seen from above.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StepMotion {
    Forward,
    Backward,
    SideStep {
        side: Side,
    },
    /// Turn in place by an angle (90 degrees unless the amount says otherwise).
    Turn {
        side: Side,
    },
    /// Turn in place by half a turn.
    TurnAround {
        side: Side,
    },
    /// Turn in place by whole turns.
    Spin {
        side: Side,
    },
    /// Walk forward along a curve by an angle (90 degrees unless the amount says otherwise).
    Arc {
        side: Side,
    },
    /// Walk forward around a full circle.
    Circle {
        side: Side,
    },
    /// Stand still.
    Stop,
}

/// A step's motion with its side folded in: the unit of step combinations and transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepType {
    Forward,
    Backward,
    SideStepLeft,
    SideStepRight,
    TurnLeft,
    TurnRight,
    TurnAroundLeft,
    TurnAroundRight,
    SpinLeft,
    SpinRight,
    ArcLeft,
    ArcRight,
    CircleLeft,
    CircleRight,
    Stop,
}

impl StepType {
    pub const ALL: [StepType; 15] = [
        StepType::Forward,
        StepType::Backward,
        StepType::SideStepLeft,
        StepType::SideStepRight,
        StepType::TurnLeft,
        StepType::TurnRight,
        StepType::TurnAroundLeft,
        StepType::TurnAroundRight,
        StepType::SpinLeft,
        StepType::SpinRight,
        StepType::ArcLeft,
        StepType::ArcRight,
        StepType::CircleLeft,
        StepType::CircleRight,
        StepType::Stop,
    ];

    /// Relative frequency in sampled programs: plain walking and turning dominate, as in
    /// tele-operated recordings.
    const WEIGHTS: [f32; 15] = [
        16.0, 8.0, 5.0, 5.0, 7.0, 7.0, 3.5, 3.5, 3.0, 3.0, 5.0, 5.0, 3.5, 3.5, 6.0,
    ];

    pub fn label(self) -> &'static str {
        match self {
            StepType::Forward => "forward",
            StepType::Backward => "backward",
            StepType::SideStepLeft => "side_step_left",
            StepType::SideStepRight => "side_step_right",
            StepType::TurnLeft => "turn_left",
            StepType::TurnRight => "turn_right",
            StepType::TurnAroundLeft => "turn_around_left",
            StepType::TurnAroundRight => "turn_around_right",
            StepType::SpinLeft => "spin_left",
            StepType::SpinRight => "spin_right",
            StepType::ArcLeft => "arc_left",
            StepType::ArcRight => "arc_right",
            StepType::CircleLeft => "circle_left",
            StepType::CircleRight => "circle_right",
            StepType::Stop => "stop",
        }
    }

    pub fn motion(self) -> StepMotion {
        use Side::{Left, Right};
        match self {
            StepType::Forward => StepMotion::Forward,
            StepType::Backward => StepMotion::Backward,
            StepType::SideStepLeft => StepMotion::SideStep { side: Left },
            StepType::SideStepRight => StepMotion::SideStep { side: Right },
            StepType::TurnLeft => StepMotion::Turn { side: Left },
            StepType::TurnRight => StepMotion::Turn { side: Right },
            StepType::TurnAroundLeft => StepMotion::TurnAround { side: Left },
            StepType::TurnAroundRight => StepMotion::TurnAround { side: Right },
            StepType::SpinLeft => StepMotion::Spin { side: Left },
            StepType::SpinRight => StepMotion::Spin { side: Right },
            StepType::ArcLeft => StepMotion::Arc { side: Left },
            StepType::ArcRight => StepMotion::Arc { side: Right },
            StepType::CircleLeft => StepMotion::Circle { side: Left },
            StepType::CircleRight => StepMotion::Circle { side: Right },
            StepType::Stop => StepMotion::Stop,
        }
    }

    pub fn mirrored(self) -> StepType {
        self.motion().mirrored().step_type()
    }
}

impl StepMotion {
    pub fn side(self) -> Option<Side> {
        match self {
            StepMotion::Forward | StepMotion::Backward | StepMotion::Stop => None,
            StepMotion::SideStep { side }
            | StepMotion::Turn { side }
            | StepMotion::TurnAround { side }
            | StepMotion::Spin { side }
            | StepMotion::Arc { side }
            | StepMotion::Circle { side } => Some(side),
        }
    }

    pub fn step_type(self) -> StepType {
        let left = self.side() == Some(Side::Left);
        let by_side = |l, r| if left { l } else { r };
        match self {
            StepMotion::Forward => StepType::Forward,
            StepMotion::Backward => StepType::Backward,
            StepMotion::Stop => StepType::Stop,
            StepMotion::SideStep { .. } => by_side(StepType::SideStepLeft, StepType::SideStepRight),
            StepMotion::Turn { .. } => by_side(StepType::TurnLeft, StepType::TurnRight),
            StepMotion::TurnAround { .. } => {
                by_side(StepType::TurnAroundLeft, StepType::TurnAroundRight)
            }
            StepMotion::Spin { .. } => by_side(StepType::SpinLeft, StepType::SpinRight),
            StepMotion::Arc { .. } => by_side(StepType::ArcLeft, StepType::ArcRight),
            StepMotion::Circle { .. } => by_side(StepType::CircleLeft, StepType::CircleRight),
        }
    }

    /// The same motion with left and right exchanged.
    pub fn mirrored(self) -> StepMotion {
        match self {
            StepMotion::SideStep { side } => StepMotion::SideStep {
                side: side.mirrored(),
            },
            StepMotion::Turn { side } => StepMotion::Turn {
                side: side.mirrored(),
            },
            StepMotion::TurnAround { side } => StepMotion::TurnAround {
                side: side.mirrored(),
            },
            StepMotion::Spin { side } => StepMotion::Spin {
                side: side.mirrored(),
            },
            StepMotion::Arc { side } => StepMotion::Arc {
                side: side.mirrored(),
            },
            StepMotion::Circle { side } => StepMotion::Circle {
                side: side.mirrored(),
            },
            other => other,
        }
    }
}

/// How much of a motion a step asks for. Which units fit which motion is fixed by the
/// sampler: metres or seconds for straight and sideways walking, degrees for turns and arcs,
/// whole turns for spins, a radius for circles, seconds for stops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "unit", content = "value", rename_all = "snake_case")]
pub enum Amount {
    /// The operator's habit: 2 to 4 s of walking, 90 degrees of turn or arc, a circle of
    /// about a metre, 1 to 2 s of standing.
    Unspecified,
    Meters(f32),
    Seconds(f32),
    Degrees(f32),
    Turns(u8),
    Radius(f32),
}

/// The locomotion controller: sentiment words in the text select the bounding gait.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gait {
    Trot,
    Gallop,
}

impl Gait {
    pub fn label(self) -> &'static str {
        match self {
            Gait::Trot => "trot",
            Gait::Gallop => "gallop",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Step {
    pub motion: StepMotion,
    pub amount: Amount,
    pub pace: Pace,
}

/// A structured command: what an evaluator checks a generated trajectory against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotProgram {
    pub steps: Vec<Step>,
    pub gait: Gait,
}

impl RobotProgram {
    pub fn mirrored(&self) -> RobotProgram {
        let steps = self
            .steps
            .iter()
            .map(|step| Step {
                motion: step.motion.mirrored(),
                ..*step
            })
            .collect();
        RobotProgram {
            steps,
            gait: self.gait,
        }
    }

    /// The program a motion played `factor` times faster follows: the same path, so only
    /// durations change.
    pub fn time_scaled(&self, factor: f32) -> RobotProgram {
        let steps = self
            .steps
            .iter()
            .map(|step| match step.amount {
                Amount::Seconds(seconds) => Step {
                    amount: Amount::Seconds(seconds / factor),
                    ..*step
                },
                _ => *step,
            })
            .collect();
        RobotProgram {
            steps,
            gait: self.gait,
        }
    }

    pub fn step_types(&self) -> Vec<StepType> {
        self.steps.iter().map(|s| s.motion.step_type()).collect()
    }

    /// The held-out transitions this program contains, as `from>to` labels.
    pub fn held_out_transitions(&self) -> Vec<String> {
        self.step_types()
            .windows(2)
            .filter(|pair| is_held_out_transition(pair[0], pair[1]))
            .map(|pair| format!("{}>{}", pair[0].label(), pair[1].label()))
            .collect()
    }
}

/// Whether a sampled program may contain held-out transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Transitions {
    /// None of the held-out transitions (training and validation).
    Seen,
    /// At least one held-out transition (the combination half of the test split).
    HeldOut,
}

/// Bounds the redraws of a step that would repeat its predecessor or form a held-out
/// transition; the odds of running out are negligible and a shorter program is still valid.
const MAX_REDRAWS: usize = 64;

pub(crate) fn sample_program(rng: &mut SampleRng, transitions: Transitions) -> RobotProgram {
    let gait = if chance(rng, 0.3) {
        Gait::Gallop
    } else {
        Gait::Trot
    };
    let types = match transitions {
        Transitions::Seen => seen_step_types(rng),
        Transitions::HeldOut => held_out_step_types(rng),
    };
    let steps = types.into_iter().map(|t| sample_step(rng, t)).collect();
    RobotProgram { steps, gait }
}

fn random_step_type(rng: &mut SampleRng) -> StepType {
    StepType::ALL[weighted(rng, &StepType::WEIGHTS)]
}

fn seen_step_types(rng: &mut SampleRng) -> Vec<StepType> {
    let len = 1 + weighted(rng, &[0.3, 0.4, 0.3]);
    let mut types: Vec<StepType> = vec![random_step_type(rng)];
    for _ in 0..MAX_REDRAWS {
        if types.len() == len {
            break;
        }
        let next = random_step_type(rng);
        let prev = types[types.len() - 1];
        if prev != next && !is_held_out_transition(prev, next) {
            types.push(next);
        }
    }
    types
}

fn held_out_step_types(rng: &mut SampleRng) -> Vec<StepType> {
    let (from, to) = pick(rng, &HELD_OUT_ROBOT_TRANSITIONS);
    if chance(rng, 0.5) {
        return vec![from, to];
    }
    let extra = (0..MAX_REDRAWS)
        .map(|_| random_step_type(rng))
        .find(|t| *t != from && *t != to)
        .unwrap_or(StepType::Forward);
    if chance(rng, 0.5) {
        vec![extra, from, to]
    } else {
        vec![from, to, extra]
    }
}

fn sample_pace(rng: &mut SampleRng) -> Pace {
    [Pace::Slow, Pace::Normal, Pace::Fast][weighted(rng, &[0.2, 0.6, 0.2])]
}

fn sample_step(rng: &mut SampleRng, step_type: StepType) -> Step {
    let motion = step_type.motion();
    let amount = match motion {
        StepMotion::Forward => {
            linear_amount(rng, &[A_LITTLE_M, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, A_LOT_M])
        }
        StepMotion::Backward | StepMotion::SideStep { .. } => {
            linear_amount(rng, &[A_LITTLE_M, 1.0, 1.5, 2.0, 3.0])
        }
        StepMotion::Turn { .. } => {
            if chance(rng, 0.7) {
                Amount::Degrees(pick(
                    rng,
                    &[
                        15.0,
                        SLIGHT_TURN_DEG,
                        45.0,
                        60.0,
                        90.0,
                        120.0,
                        135.0,
                        180.0,
                        270.0,
                    ],
                ))
            } else {
                Amount::Unspecified
            }
        }
        StepMotion::TurnAround { .. } => Amount::Unspecified,
        StepMotion::Spin { .. } => Amount::Turns(if chance(rng, 0.7) { 1 } else { 2 }),
        StepMotion::Arc { .. } => {
            if chance(rng, 0.5) {
                Amount::Degrees(pick(rng, &[45.0, 90.0, 180.0]))
            } else {
                Amount::Unspecified
            }
        }
        StepMotion::Circle { .. } => {
            if chance(rng, 0.4) {
                Amount::Radius(pick(rng, &[0.5, 1.0, 1.5]))
            } else {
                Amount::Unspecified
            }
        }
        StepMotion::Stop => {
            if chance(rng, 0.6) {
                Amount::Seconds(pick(rng, &[1.0, 2.0, 3.0, 4.0, 5.0]))
            } else {
                Amount::Unspecified
            }
        }
    };
    let pace = if motion == StepMotion::Stop {
        Pace::Normal
    } else {
        sample_pace(rng)
    };
    Step {
        motion,
        amount,
        pace,
    }
}

fn linear_amount<const N: usize>(rng: &mut SampleRng, meters: &[f32; N]) -> Amount {
    match weighted(rng, &[0.4, 0.25, 0.35]) {
        0 => Amount::Meters(pick(rng, meters)),
        1 => Amount::Seconds(pick(rng, &[1.0, 2.0, 3.0, 4.0, 5.0])),
        _ => Amount::Unspecified,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::rng::sample_rng;
    use crate::data::rng::Stream;
    use crate::data::splits::Split;

    #[test]
    fn step_types_round_trip_through_motions_and_mirror_twice() {
        for t in StepType::ALL {
            assert_eq!(t.motion().step_type(), t);
            assert_eq!(t.mirrored().mirrored(), t);
            assert_eq!(t.mirrored() == t, t.motion().side().is_none());
        }
    }

    #[test]
    fn sampled_programs_respect_the_transition_policy() {
        for index in 0..300 {
            let mut rng = sample_rng(7, Stream::Robot, Split::Train, index);
            let seen = sample_program(&mut rng, Transitions::Seen);
            assert!((1..=3).contains(&seen.steps.len()));
            assert!(seen.held_out_transitions().is_empty());
            let held = sample_program(&mut rng, Transitions::HeldOut);
            assert!(!held.held_out_transitions().is_empty());
            assert_eq!(
                held.mirrored().held_out_transitions().len(),
                held.held_out_transitions().len()
            );
        }
    }
}
