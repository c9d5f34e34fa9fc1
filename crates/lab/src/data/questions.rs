//! Situational questions in the style of QUES-CAP: a question describes a situation, not a
//! movement ("How would someone greet a friend across the street?"), and its answer is a
//! human motion of the fitting action.

use serde::{Deserialize, Serialize};

use motionglot_core::motion::human::{joints_to_features, FEATURE_DIM};

use super::human_actions::{Action, ActionKind};
use super::human_set::perform_kinds;
use super::human_text::{plan_caption, render_caption};
use super::rng::{sample_rng, SampleRng, Stream};
use super::splits::{test_holds_combination, Split};
use super::text::{choose, held, held_out_ids, seen, Slot, Variant};
use super::{Caption, DataError, CAPTIONS_PER_SAMPLE};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuestionSample {
    pub id: String,
    pub split: Split,
    pub question: String,
    /// Ids of the question frame and the situation it was written from.
    pub templates: Vec<String>,
    /// The action the answer motion performs.
    pub action: Action,
    /// HumanML3D-style descriptions of the answer motion.
    pub answer: Vec<Caption>,
    /// What makes this sample novel (test only): `template:<id>`.
    pub held_out: Vec<String>,
    pub frames: usize,
    /// `frames * 263` HumanML3D features of the answer motion.
    #[serde(skip)]
    pub features: Vec<f32>,
}

const FRAMES: [Variant; 14] = [
    seen("question.how_would", "How would someone {s}?"),
    seen("question.what_would", "What would a person do to {s}?"),
    seen("question.show_me", "Show me how a person might {s}."),
    seen(
        "question.movement",
        "What movement would someone make to {s}?",
    ),
    seen("question.how_might", "How might somebody {s}?"),
    seen("question.how_do_you", "How do you {s}?"),
    seen("question.best_way", "What is the best way to {s}?"),
    seen("question.demonstrate", "Demonstrate how to {s}."),
    seen(
        "question.if_wanted",
        "If someone wanted to {s}, how would they move?",
    ),
    seen(
        "question.could_you_show",
        "Could you show how someone would {s}?",
    ),
    seen(
        "question.imagine",
        "Imagine a person has to {s}. What do they do?",
    ),
    held("question.what_does", "What does a person do to {s}?"),
    held("question.act_out", "Act out how somebody would {s}."),
    held("question.what_motion", "Which motion helps a person {s}?"),
];

const WALK: [Variant; 6] = [
    seen(
        "situation.walk.door",
        "cross a quiet room to reach the door",
    ),
    seen(
        "situation.walk.friend",
        "approach a friend standing a few meters ahead",
    ),
    seen(
        "situation.walk.bus_stop",
        "head over to a bus stop just down the street",
    ),
    seen(
        "situation.walk.sign",
        "move closer to read a sign on the far wall",
    ),
    seen(
        "situation.walk.queue",
        "join the end of a queue in front of them",
    ),
    held(
        "situation.walk.hallway",
        "go and answer the door at the end of the hallway",
    ),
];

const WALK_BACKWARD: [Variant; 6] = [
    seen(
        "situation.walk_backward.dog",
        "back away from a barking dog without turning their back on it",
    ),
    seen(
        "situation.walk_backward.stage",
        "step away from the edge of a stage while still facing the audience",
    ),
    seen(
        "situation.walk_backward.puddle",
        "retreat from a puddle they almost stepped in",
    ),
    seen(
        "situation.walk_backward.stove",
        "move away from a hot stove while keeping an eye on it",
    ),
    seen(
        "situation.walk_backward.box",
        "make room for someone carrying a large box toward them",
    ),
    held(
        "situation.walk_backward.performer",
        "give a street performer more space without looking away",
    ),
];

const WALK_CIRCLE: [Variant; 6] = [
    seen(
        "situation.walk_circle.statue",
        "look at a statue from every side",
    ),
    seen(
        "situation.walk_circle.thinking",
        "pace around while thinking hard about a problem",
    ),
    seen(
        "situation.walk_circle.fountain",
        "make a lap around a small fountain",
    ),
    seen(
        "situation.walk_circle.car",
        "inspect a car from all sides before buying it",
    ),
    seen(
        "situation.walk_circle.campfire",
        "go around a campfire during a celebration",
    ),
    held(
        "situation.walk_circle.ring",
        "search the ground all around them for a dropped ring",
    ),
];

const RUN: [Variant; 6] = [
    seen("situation.run.bus", "catch a bus that is about to leave"),
    seen("situation.run.rain", "get out of a sudden downpour quickly"),
    seen(
        "situation.run.race",
        "race a friend to the end of the street",
    ),
    seen(
        "situation.run.meeting",
        "make it to a meeting that started five minutes ago",
    ),
    seen("situation.run.dog", "chase after a runaway dog"),
    held("situation.run.bees", "escape from an angry swarm of bees"),
];

const JUMP: [Variant; 6] = [
    seen("situation.jump.goal", "celebrate a winning goal"),
    seen(
        "situation.jump.ball",
        "reach a ball hanging just out of reach",
    ),
    seen(
        "situation.jump.puddle",
        "clear a small puddle on the pavement",
    ),
    seen("situation.jump.crowd", "see over a crowd at a concert"),
    seen(
        "situation.jump.news",
        "show excitement after hearing great news",
    ),
    held("situation.jump.branch", "touch a high branch on a tree"),
];

const WAVE: [Variant; 6] = [
    seen("situation.wave.street", "greet a friend across the street"),
    seen(
        "situation.wave.train",
        "say goodbye to someone leaving on a train",
    ),
    seen(
        "situation.wave.waiter",
        "get the attention of a waiter across a busy room",
    ),
    seen(
        "situation.wave.seats",
        "signal to a friend that they found seats",
    ),
    seen(
        "situation.wave.neighbor",
        "say hello to a neighbor from far away",
    ),
    held("situation.wave.taxi", "flag down a taxi on a busy road"),
];

const RAISE_ARMS: [Variant; 6] = [
    seen(
        "situation.raise_arms.empty_handed",
        "show that they are not holding anything",
    ),
    seen(
        "situation.raise_arms.surrender",
        "surrender in a game of cops and robbers",
    ),
    seen(
        "situation.raise_arms.marathon",
        "celebrate finishing a marathon",
    ),
    seen(
        "situation.raise_arms.touchdown",
        "signal a touchdown as a referee",
    ),
    seen(
        "situation.raise_arms.roller_coaster",
        "cheer on a roller coaster as it drops",
    ),
    held(
        "situation.raise_arms.winner",
        "show a crowd that they are the winner",
    ),
];

const CLAP: [Variant; 6] = [
    seen("situation.clap.concert", "applaud at the end of a concert"),
    seen(
        "situation.clap.speech",
        "show appreciation for a great speech",
    ),
    seen("situation.clap.beat", "keep the beat at a lively party"),
    seen(
        "situation.clap.promotion",
        "congratulate a friend on a promotion",
    ),
    seen(
        "situation.clap.school",
        "cheer for a child's school performance",
    ),
    held(
        "situation.clap.candles",
        "celebrate after someone blows out birthday candles",
    ),
];

const SQUAT: [Variant; 6] = [
    seen(
        "situation.squat.box",
        "pick up a heavy box from the floor safely",
    ),
    seen(
        "situation.squat.child",
        "get to eye level with a small child",
    ),
    seen(
        "situation.squat.thighs",
        "strengthen their thighs without any equipment",
    ),
    seen(
        "situation.squat.skiing",
        "warm up their knees before skiing",
    ),
    seen(
        "situation.squat.keys",
        "look under a low table for lost keys",
    ),
    held(
        "situation.squat.break",
        "exercise their legs during a short break at work",
    ),
];

const KICK: [Variant; 6] = [
    seen("situation.kick.goal", "send a football toward a goal"),
    seen(
        "situation.kick.can",
        "send an empty can skidding down the road",
    ),
    seen(
        "situation.kick.box",
        "knock an empty box across the floor with a foot",
    ),
    seen("situation.kick.karate", "practice a karate move"),
    seen(
        "situation.kick.door",
        "push a door closed when their hands are full",
    ),
    held("situation.kick.penalty", "show how to take a penalty shot"),
];

const TURN_AROUND: [Variant; 6] = [
    seen(
        "situation.turn_around.name",
        "see who just called their name from behind",
    ),
    seen(
        "situation.turn_around.noise",
        "check what made a noise behind them",
    ),
    seen(
        "situation.turn_around.keys",
        "go back after forgetting their keys",
    ),
    seen(
        "situation.turn_around.person",
        "face the person standing behind them",
    ),
    seen(
        "situation.turn_around.dead_end",
        "change direction after reaching a dead end",
    ),
    held(
        "situation.turn_around.room",
        "look back at the room before leaving",
    ),
];

const BOW: [Variant; 6] = [
    seen(
        "situation.bow.audience",
        "thank an audience after a performance",
    ),
    seen("situation.bow.japan", "greet someone respectfully in Japan"),
    seen(
        "situation.bow.teacher",
        "show respect to a martial arts teacher",
    ),
    seen("situation.bow.play", "accept applause at the end of a play"),
    seen("situation.bow.apology", "apologize formally to a guest"),
    held("situation.bow.judges", "thank the judges at a competition"),
];

const SIT_DOWN: [Variant; 6] = [
    seen(
        "situation.sit_down.walk",
        "rest after a long day on their feet",
    ),
    seen(
        "situation.sit_down.waiting_room",
        "take a seat in a waiting room",
    ),
    seen(
        "situation.sit_down.movie",
        "get comfortable before a movie starts",
    ),
    seen(
        "situation.sit_down.dinner",
        "join their family at the dinner table",
    ),
    seen("situation.sit_down.park", "take a break on a park bench"),
    held(
        "situation.sit_down.platform",
        "wait for a train on a platform bench",
    ),
];

const STRETCH: [Variant; 6] = [
    seen(
        "situation.stretch.desk",
        "loosen up after sitting at a desk for hours",
    ),
    seen(
        "situation.stretch.morning",
        "wake up their body in the morning",
    ),
    seen("situation.stretch.back", "relieve a stiff back"),
    seen("situation.stretch.yoga", "warm up before a yoga class"),
    seen("situation.stretch.cool_down", "cool down after a long hike"),
    held(
        "situation.stretch.drive",
        "loosen tight shoulders after a long drive",
    ),
];

fn situations(kind: ActionKind) -> &'static [Variant; 6] {
    match kind {
        ActionKind::Walk => &WALK,
        ActionKind::WalkBackward => &WALK_BACKWARD,
        ActionKind::WalkCircle => &WALK_CIRCLE,
        ActionKind::Run => &RUN,
        ActionKind::Jump => &JUMP,
        ActionKind::Wave => &WAVE,
        ActionKind::RaiseArms => &RAISE_ARMS,
        ActionKind::Clap => &CLAP,
        ActionKind::Squat => &SQUAT,
        ActionKind::Kick => &KICK,
        ActionKind::TurnAround => &TURN_AROUND,
        ActionKind::Bow => &BOW,
        ActionKind::SitDown => &SIT_DOWN,
        ActionKind::Stretch => &STRETCH,
    }
}

/// Every test-only question frame and situation.
pub fn held_out_templates() -> Vec<&'static str> {
    let mut tables: Vec<&[Variant]> = vec![&FRAMES];
    tables.extend(ActionKind::ALL.map(|kind| situations(kind).as_slice()));
    held_out_ids(&tables)
}

/// Every question the tables can form, with whether training may see it.
pub fn all_questions() -> Vec<(String, bool)> {
    let mut questions = Vec::new();
    for kind in ActionKind::ALL {
        for situation in situations(kind) {
            for frame in &FRAMES {
                let text = frame.text.replace("{s}", situation.text);
                questions.push((text, !(situation.held_out || frame.held_out)));
            }
        }
    }
    questions
}

/// `count` question samples of `split`, cycling through the actions so each is equally
/// represented.
pub fn generate_question_samples(
    seed: u64,
    split: Split,
    count: usize,
) -> Result<Vec<QuestionSample>, DataError> {
    (0..count)
        .map(|index| question_sample(seed, split, index))
        .collect()
}

pub(crate) fn question_sample(
    seed: u64,
    split: Split,
    index: usize,
) -> Result<QuestionSample, DataError> {
    let mut rng = sample_rng(seed, Stream::Question, split, index);
    let kind = ActionKind::ALL[index % ActionKind::ALL.len()];
    let (frame, situation) = question_slots(split, index, &mut rng);
    // `choose` only returns indices of the table it was given.
    let (frame, situation) = (&FRAMES[frame], &situations(kind)[situation]);
    let performed = perform_kinds(&[kind], &mut rng)?;
    let (actions, joints) = (performed.actions, performed.joints);
    let [action] = actions[..] else {
        return Err(DataError::Unfit(kind.label().to_owned()));
    };
    let features = joints_to_features(&joints)?;
    let slot = if split == Split::Test {
        Slot::Any
    } else {
        Slot::Seen
    };
    let answer = (0..CAPTIONS_PER_SAMPLE)
        .map(|_| render_caption(&actions, &plan_caption(&actions, &mut rng, slot, false)))
        .collect();
    let templates = vec![frame.id.to_owned(), situation.id.to_owned()];
    let held_out = [frame, situation]
        .iter()
        .filter(|v| v.held_out)
        .map(|v| format!("template:{}", v.id))
        .collect();
    Ok(QuestionSample {
        id: format!("question-{split}-{index:06}"),
        split,
        question: frame.text.replace("{s}", situation.text),
        templates,
        action,
        answer,
        held_out,
        frames: features.len() / FEATURE_DIM,
        features,
    })
}

/// Indices of the question frame and the situation: seen ones for training and validation; in
/// test, a held-out situation (any frame) or a held-out frame with a seen situation.
fn question_slots(split: Split, index: usize, rng: &mut SampleRng) -> (usize, usize) {
    let situation_table = situations(ActionKind::ALL[index % ActionKind::ALL.len()]);
    if split != Split::Test {
        return (
            choose(rng, &FRAMES, Slot::Seen),
            choose(rng, situation_table, Slot::Seen),
        );
    }
    if test_holds_combination(index / ActionKind::ALL.len()) {
        (
            choose(rng, &FRAMES, Slot::Any),
            choose(rng, situation_table, Slot::HeldOut),
        )
    } else {
        (
            choose(rng, &FRAMES, Slot::HeldOut),
            choose(rng, situation_table, Slot::Seen),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn there_are_hundreds_of_distinct_questions() {
        let questions = all_questions();
        let distinct: std::collections::HashSet<_> = questions.iter().map(|(q, _)| q).collect();
        assert!(distinct.len() >= 300, "{}", distinct.len());
        let seen = questions.iter().filter(|(_, seen)| *seen).count();
        assert!(seen >= 300, "{seen} questions visible to training");
        for (question, _) in &questions {
            assert!(
                !question.contains('{') && !question.contains("  "),
                "{question}"
            );
        }
    }

    #[test]
    fn every_action_has_several_situations_and_questions_avoid_movement_words() {
        for kind in ActionKind::ALL {
            let table = situations(kind);
            assert!(table.iter().filter(|v| !v.held_out).count() >= 5);
            assert!(table.iter().any(|v| v.held_out));
        }
        let movement = [
            "wave", "squat", "bow", "clap", "jump", "stretch", "kick", "walk", "run ", "sit ",
        ];
        for (question, _) in all_questions() {
            let lower = question.to_lowercase();
            assert!(!movement.iter().any(|w| lower.contains(w)), "{question}");
        }
    }

    #[test]
    fn questions_follow_the_split_policy_and_answer_with_their_action() {
        let held = held_out_templates();
        for split in Split::ALL {
            for sample in generate_question_samples(2, split, 28).unwrap() {
                let novel = sample.templates.iter().any(|t| held.contains(&t.as_str()));
                assert_eq!(novel, split == Split::Test, "{}", sample.id);
                assert_eq!(novel, !sample.held_out.is_empty());
                assert_eq!(sample.features.len(), sample.frames * FEATURE_DIM);
                assert!(sample.question.ends_with('?') || sample.question.ends_with('.'));
            }
        }
    }
}
