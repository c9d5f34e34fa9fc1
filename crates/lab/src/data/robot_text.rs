//! Captions of robot programs: direction-based instructions in the style of QUAD-LOCO
//! ("walk forward, then turn right"), imperative or descriptive ("the robot walks forward"),
//! with a sentiment adverb exactly when the program uses the bounding gait.
//!
//! A caption is planned (which variant fills each slot) and then rendered; rendering the plan
//! of a program for the program's mirror image gives the mirrored caption word for word.

use super::rng::{below, SampleRng};
use super::robot_commands::{Amount, Gait, RobotProgram, Step, StepMotion};
use super::text::{choose, entry, held, held_out_ids, number, seen, third_person, Slot, Variant};
use super::{Caption, Pace, Side};

const SUBJECTS: [Variant; 5] = [
    seen("voice.imperative", ""),
    seen("voice.the_robot", "the robot"),
    seen("voice.a_robot", "a robot"),
    seen("voice.the_quadruped", "the quadruped"),
    seen("voice.the_robot_dog", "the robot dog"),
];

/// Sentiment words; any of them selects the bounding (gallop) gait.
const MOODS: [Variant; 5] = [
    seen("mood.joyfully", "joyfully"),
    seen("mood.happily", "happily"),
    seen("mood.excitedly", "excitedly"),
    seen("mood.gleefully", "gleefully"),
    held("mood.cheerfully", "cheerfully"),
];

const JOINERS: [Variant; 5] = [
    seen("join.then", ", then "),
    seen("join.and_then", " and then "),
    seen("join.after_that", ", after that "),
    seen("join.and", " and "),
    held("join.and_afterwards", ", and afterwards "),
];

const FORWARD: [Variant; 5] = [
    seen("step.forward.walk", "walk forward"),
    seen("step.forward.move", "move forward"),
    seen("step.forward.go_straight", "go straight"),
    seen("step.forward.straight_ahead", "walk straight ahead"),
    held("step.forward.head", "head forward"),
];

const BACKWARD: [Variant; 5] = [
    seen("step.backward.walk", "walk backward"),
    seen("step.backward.move", "move backward"),
    seen("step.backward.back_up", "back up"),
    seen("step.backward.backwards", "walk backwards"),
    held("step.backward.reverse", "reverse"),
];

const SIDE_STEP: [Variant; 5] = [
    seen("step.side.side_step", "side-step to the {side}"),
    seen("step.side.step_sideways", "step sideways to the {side}"),
    seen("step.side.move_sideways", "move sideways to the {side}"),
    seen("step.side.strafe", "strafe {side}"),
    held("step.side.shuffle", "shuffle to the {side}"),
];

const TURN: [Variant; 5] = [
    seen("step.turn.turn", "turn {side}"),
    seen("step.turn.turn_to", "turn to the {side}"),
    seen("step.turn.rotate", "rotate to the {side}"),
    seen("step.turn.towards", "turn towards the {side}"),
    held("step.turn.pivot", "pivot {side}"),
];

const TURN_AROUND: [Variant; 4] = [
    seen("step.around.turn_around", "turn around to the {side}"),
    seen(
        "step.around.shoulder",
        "turn around over the {side} shoulder",
    ),
    seen("step.around.half_turn", "make a half turn to the {side}"),
    held(
        "step.around.face_back",
        "face the opposite direction by turning {side}",
    ),
];

const SPIN: [Variant; 5] = [
    seen("step.spin.in_place", "spin in place {clock}"),
    seen("step.spin.around", "spin around to the {side}"),
    seen("step.spin.full_circle", "turn a full circle to the {side}"),
    seen("step.spin.rotate", "rotate in place {clock}"),
    held("step.spin.pirouette", "do a pirouette to the {side}"),
];

const ARC: [Variant; 5] = [
    seen("step.arc.walk", "walk in an arc to the {side}"),
    seen("step.arc.curve", "curve to the {side}"),
    seen("step.arc.veer", "veer {side}"),
    seen("step.arc.follow", "follow a curve to the {side}"),
    held("step.arc.curved_path", "take a curved path to the {side}"),
];

const CIRCLE: [Variant; 5] = [
    seen("step.circle.walk", "walk in a circle to the {side}"),
    seen("step.circle.full", "walk a full circle {clock}"),
    seen("step.circle.circle", "circle {clock}"),
    seen(
        "step.circle.go_around",
        "go around in a circle to the {side}",
    ),
    held("step.circle.loop", "loop around to the {side}"),
];

const STOP: [Variant; 5] = [
    seen("step.stop.stop", "stop"),
    seen("step.stop.stand_still", "stand still"),
    seen("step.stop.pause", "pause"),
    seen("step.stop.wait", "wait"),
    held("step.stop.hold_still", "hold still"),
];

const SLOW: [Variant; 4] = [
    seen("pace.slow.slowly", " slowly"),
    seen("pace.slow.slow_pace", " at a slow pace"),
    seen("pace.slow.gently", " gently"),
    held("pace.slow.leisurely", " at a leisurely pace"),
];

const FAST: [Variant; 4] = [
    seen("pace.fast.quickly", " quickly"),
    seen("pace.fast.fast", " fast"),
    seen("pace.fast.fast_pace", " at a fast pace"),
    held("pace.fast.briskly", " briskly"),
];

const NORMAL: [Variant; 1] = [seen("pace.normal", "")];

const METERS: [Variant; 2] = [
    seen("amount.meters", " {d}"),
    seen("amount.for_meters", " for {d}"),
];
const SECONDS: [Variant; 1] = [seen("amount.seconds", " for {t}")];
const TURN_DEGREES: [Variant; 2] = [
    seen("amount.degrees", " {n} degrees"),
    seen("amount.by_degrees", " by {n} degrees"),
];
const ARC_DEGREES: [Variant; 2] = [
    seen("amount.through_degrees", " through {n} degrees"),
    seen("amount.for_degrees", " for {n} degrees"),
];
const ONE_TURN: [Variant; 2] = [seen("amount.one_turn", ""), seen("amount.once", " once")];
const TWO_TURNS: [Variant; 2] = [
    seen("amount.twice", " twice"),
    seen("amount.two_times", " two times"),
];
const RADIUS: [Variant; 1] = [seen("amount.radius", " with a radius of {d}")];
const NO_AMOUNT: [Variant; 1] = [seen("amount.none", "")];

/// Every test-only phrasing of the robot captions.
pub fn held_out_templates() -> Vec<&'static str> {
    held_out_ids(&[
        &MOODS,
        &JOINERS,
        &FORWARD,
        &BACKWARD,
        &SIDE_STEP,
        &TURN,
        &TURN_AROUND,
        &SPIN,
        &ARC,
        &CIRCLE,
        &STOP,
        &SLOW,
        &FAST,
    ])
}

fn phrases(motion: StepMotion) -> &'static [Variant] {
    match motion {
        StepMotion::Forward => &FORWARD,
        StepMotion::Backward => &BACKWARD,
        StepMotion::SideStep { .. } => &SIDE_STEP,
        StepMotion::Turn { .. } => &TURN,
        StepMotion::TurnAround { .. } => &TURN_AROUND,
        StepMotion::Spin { .. } => &SPIN,
        StepMotion::Arc { .. } => &ARC,
        StepMotion::Circle { .. } => &CIRCLE,
        StepMotion::Stop => &STOP,
    }
}

fn paces(pace: Pace) -> &'static [Variant] {
    match pace {
        Pace::Slow => &SLOW,
        Pace::Normal => &NORMAL,
        Pace::Fast => &FAST,
    }
}

fn amounts(step: &Step) -> &'static [Variant] {
    match (step.motion, step.amount) {
        (_, Amount::Meters(_)) => &METERS,
        (_, Amount::Seconds(_)) => &SECONDS,
        (StepMotion::Arc { .. }, Amount::Degrees(_)) => &ARC_DEGREES,
        (_, Amount::Degrees(_)) => &TURN_DEGREES,
        (_, Amount::Turns(n)) if n >= 2 => &TWO_TURNS,
        (_, Amount::Turns(_)) => &ONE_TURN,
        (_, Amount::Radius(_)) => &RADIUS,
        (_, Amount::Unspecified) => &NO_AMOUNT,
    }
}

/// The variant chosen for each slot of one caption.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct CaptionPlan {
    subject: usize,
    mood: usize,
    joiners: Vec<usize>,
    steps: Vec<StepPlan>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct StepPlan {
    phrase: usize,
    amount: usize,
    pace: usize,
}

/// A slot of a caption that has test-only variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NovelSlot {
    Mood,
    Joiner(usize),
    Phrase(usize),
    Pace(usize),
}

/// Plans a caption. `novel` forces one randomly chosen slot that has test-only variants to
/// use one; otherwise `slot` governs every slot.
pub(crate) fn plan_caption(
    program: &RobotProgram,
    rng: &mut SampleRng,
    slot: Slot,
    novel: bool,
) -> CaptionPlan {
    let forced = novel.then(|| pick_novel_slot(program, rng)).flatten();
    let slot_for = |candidate: NovelSlot| {
        if forced == Some(candidate) {
            Slot::HeldOut
        } else {
            slot
        }
    };
    let subject = choose(rng, &SUBJECTS, slot);
    let mood = choose(rng, &MOODS, slot_for(NovelSlot::Mood));
    let joiners = (1..program.steps.len())
        .map(|i| choose(rng, &JOINERS, slot_for(NovelSlot::Joiner(i - 1))))
        .collect();
    let steps = program
        .steps
        .iter()
        .enumerate()
        .map(|(i, step)| StepPlan {
            phrase: choose(rng, phrases(step.motion), slot_for(NovelSlot::Phrase(i))),
            amount: choose(rng, amounts(step), slot),
            pace: choose(rng, paces(step.pace), slot_for(NovelSlot::Pace(i))),
        })
        .collect();
    CaptionPlan {
        subject,
        mood,
        joiners,
        steps,
    }
}

fn pick_novel_slot(program: &RobotProgram, rng: &mut SampleRng) -> Option<NovelSlot> {
    let mut candidates: Vec<NovelSlot> = (0..program.steps.len()).map(NovelSlot::Phrase).collect();
    candidates.extend((1..program.steps.len()).map(|i| NovelSlot::Joiner(i - 1)));
    for (i, step) in program.steps.iter().enumerate() {
        if step.pace != Pace::Normal {
            candidates.push(NovelSlot::Pace(i));
        }
    }
    if program.gait == Gait::Gallop {
        candidates.push(NovelSlot::Mood);
    }
    candidates.get(below(rng, candidates.len())).copied()
}

/// Writes the caption a plan describes. Plans and programs are matched by construction; a
/// plan of another program still renders (each slot falls back to its table's first variant).
pub(crate) fn render_caption(program: &RobotProgram, plan: &CaptionPlan) -> Caption {
    let mut used: Vec<&'static str> = Vec::new();
    let mut take = |table: &'static [Variant], index: usize| -> &'static str {
        entry(table, index).map_or("", |v| {
            used.push(v.id);
            v.text
        })
    };
    let subject = take(&SUBJECTS, plan.subject);
    let descriptive = !subject.is_empty();
    let mut text = String::new();
    if descriptive {
        text.push_str(subject);
        text.push(' ');
    }
    if program.gait == Gait::Gallop {
        text.push_str(take(&MOODS, plan.mood));
        text.push(' ');
    }
    for (i, step) in program.steps.iter().enumerate() {
        if i > 0 {
            text.push_str(take(
                &JOINERS,
                plan.joiners.get(i - 1).copied().unwrap_or(0),
            ));
        }
        let choice = plan.steps.get(i).copied().unwrap_or(StepPlan {
            phrase: 0,
            amount: 0,
            pace: 0,
        });
        let phrase = fill(take(phrases(step.motion), choice.phrase), step);
        let amount = fill(take(amounts(step), choice.amount), step);
        let pace = take(paces(step.pace), choice.pace);
        let clause = format!("{phrase}{amount}{pace}");
        text.push_str(&if descriptive {
            third_person(&clause)
        } else {
            clause
        });
    }
    Caption {
        text,
        templates: used.into_iter().map(String::from).collect(),
    }
}

fn fill(template: &str, step: &Step) -> String {
    let side = step.motion.side().unwrap_or(Side::Left);
    let clock = match side {
        Side::Left => "counter-clockwise",
        Side::Right => "clockwise",
    };
    let mut text = template
        .replace("{side}", side.word())
        .replace("{clock}", clock);
    match step.amount {
        Amount::Meters(m) | Amount::Radius(m) => text = text.replace("{d}", &meters(m)),
        Amount::Seconds(s) => text = text.replace("{t}", &seconds(s)),
        Amount::Degrees(d) => text = text.replace("{n}", &number(d)),
        Amount::Turns(_) | Amount::Unspecified => {}
    }
    text
}

fn meters(m: f32) -> String {
    match number(m).as_str() {
        "0.5" => "half a meter".to_owned(),
        "1" => "1 meter".to_owned(),
        n => format!("{n} meters"),
    }
}

fn seconds(s: f32) -> String {
    match number(s).as_str() {
        "1" => "1 second".to_owned(),
        n => format!("{n} seconds"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::rng::{sample_rng, Stream};
    use crate::data::splits::Split;

    fn program() -> RobotProgram {
        RobotProgram {
            steps: vec![
                Step {
                    motion: StepMotion::Forward,
                    amount: Amount::Meters(2.0),
                    pace: Pace::Slow,
                },
                Step {
                    motion: StepMotion::Turn { side: Side::Right },
                    amount: Amount::Unspecified,
                    pace: Pace::Normal,
                },
                Step {
                    motion: StepMotion::Spin { side: Side::Left },
                    amount: Amount::Turns(2),
                    pace: Pace::Normal,
                },
            ],
            gait: Gait::Gallop,
        }
    }

    #[test]
    fn a_fixed_plan_renders_the_expected_sentence() {
        let plan = CaptionPlan {
            subject: 1,
            mood: 0,
            joiners: vec![0, 1],
            steps: vec![
                StepPlan {
                    phrase: 0,
                    amount: 0,
                    pace: 0,
                },
                StepPlan {
                    phrase: 0,
                    amount: 0,
                    pace: 0,
                },
                StepPlan {
                    phrase: 0,
                    amount: 0,
                    pace: 0,
                },
            ],
        };
        let caption = render_caption(&program(), &plan);
        assert_eq!(
            caption.text,
            "the robot joyfully walks forward 2 meters slowly, then turns right and then spins \
             in place counter-clockwise twice"
        );
        assert!(caption.templates.contains(&"step.spin.in_place".to_owned()));
    }

    #[test]
    fn seen_plans_avoid_and_novel_plans_use_held_out_phrasings() {
        let held = held_out_templates();
        for index in 0..200 {
            let mut rng = sample_rng(5, Stream::Robot, Split::Test, index);
            let seen_caption = render_caption(
                &program(),
                &plan_caption(&program(), &mut rng, Slot::Seen, false),
            );
            assert!(seen_caption
                .templates
                .iter()
                .all(|id| !held.contains(&id.as_str())));
            let novel = render_caption(
                &program(),
                &plan_caption(&program(), &mut rng, Slot::Seen, true),
            );
            assert!(novel.templates.iter().any(|id| held.contains(&id.as_str())));
        }
    }

    #[test]
    fn imperative_captions_need_no_subject() {
        let plan = CaptionPlan {
            subject: 0,
            mood: 4,
            joiners: vec![4, 4],
            steps: vec![
                StepPlan {
                    phrase: 4,
                    amount: 1,
                    pace: 3,
                };
                3
            ],
        };
        assert_eq!(
            render_caption(&program(), &plan).text,
            "cheerfully head forward for 2 meters at a leisurely pace, and afterwards pivot \
             right, and afterwards do a pirouette to the left two times"
        );
    }
}
