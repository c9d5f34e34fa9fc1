//! HumanML3D-style captions of human actions and two-action compositions ("a person waves
//! with their right hand, then walks forward.").

use super::human_actions::{Action, ActionKind};
use super::lexicon;
use super::rng::{below, SampleRng};
use super::text::{choose, entry, held, held_out_ids, seen, third_person, Slot, Variant};
use super::{Caption, Pace, Side};

const SUBJECTS: [Variant; 6] = [
    seen("subject.a_person", "a person"),
    seen("subject.someone", "someone"),
    seen("subject.a_man", "a man"),
    seen("subject.a_woman", "a woman"),
    seen("subject.the_person", "the person"),
    seen("subject.a_human", "a human"),
];

const JOINERS: [Variant; 5] = [
    seen("join.then", "{a}, then {b}"),
    seen("join.and_then", "{a} and then {b}"),
    seen("join.comma_and_then", "{a}, and then {b}"),
    seen("join.first_then", "first {a}, then {b}"),
    held("join.and_afterwards", "{a} and afterwards {b}"),
];

const WALK: [Variant; 6] = [
    seen("walk.forward", "walks forward{pace}"),
    seen("walk.straight_ahead", "walks straight ahead{pace}"),
    seen("walk.few_steps", "takes a few steps forward{pace}"),
    seen("walk.ahead", "walks ahead{pace}"),
    seen("walk.verb", "{verb} forward{pace}"),
    held("walk.heads_forward", "heads forward on foot{pace}"),
];

const WALK_BACKWARD: [Variant; 6] = [
    seen("walk_backward.backward", "walks backward{pace}"),
    seen("walk_backward.backwards", "walks backwards{pace}"),
    seen("walk_backward.steps", "steps backward{pace}"),
    seen("walk_backward.moves", "moves backwards{pace}"),
    seen("walk_backward.verb", "{verb}{pace}"),
    held("walk_backward.backs_away", "backs away{pace}"),
];

const WALK_CIRCLE: [Variant; 6] = [
    seen(
        "walk_circle.verb",
        "{verb} around in a circle to the {side}",
    ),
    seen("walk_circle.to_side", "walks in a circle to the {side}"),
    seen("walk_circle.clock", "walks around in a {clock} circle"),
    seen(
        "walk_circle.turning",
        "walks in a full circle turning {side}",
    ),
    seen("walk_circle.circles", "circles around to the {side}"),
    held(
        "walk_circle.paces",
        "paces around in a circle to the {side}",
    ),
];

const RUN: [Variant; 6] = [
    seen("run.forward", "runs forward{pace}"),
    seen("run.straight_ahead", "runs straight ahead{pace}"),
    seen("run.breaks_into", "breaks into a run{pace}"),
    seen("run.short_distance", "runs a short distance forward{pace}"),
    seen("run.verb", "{verb} forward{pace}"),
    held("run.dashes", "dashes forward{pace}"),
];

const JUMP: [Variant; 5] = [
    seen("jump.jumps", "jumps{place}{count}"),
    seen("jump.hops", "hops{place}{count}"),
    seen("jump.leaps", "leaps{place}{count}"),
    seen("jump.verb", "{verb}{place}{count}"),
    held("jump.takes_a_leap", "takes a leap{place}{count}"),
];

const WAVE: [Variant; 6] = [
    seen("wave.with_hand", "waves with their {side} hand"),
    seen(
        "wave.raises_and_waves",
        "raises their {side} hand and waves",
    ),
    seen("wave.hello", "waves hello with the {side} hand"),
    seen("wave.lifts_arm", "lifts the {side} arm and waves it"),
    seen("wave.verb", "{verb} their {side} hand in greeting"),
    held("wave.gives_a_wave", "gives a wave with the {side} hand"),
];

const RAISE_ARMS: [Variant; 6] = [
    seen("raise_arms.above_head", "raises both arms above their head"),
    seen(
        "raise_arms.lifts_and_lowers",
        "lifts both arms up and lowers them again",
    ),
    seen("raise_arms.hands_up", "puts both hands up in the air"),
    seen("raise_arms.over_head", "raises their arms over their head"),
    seen("raise_arms.verb", "{verb} both arms over their head"),
    held("raise_arms.sky", "reaches both arms toward the sky"),
];

const CLAP: [Variant; 6] = [
    seen("clap.hands", "claps their hands"),
    seen("clap.several_times", "claps several times"),
    seen("clap.in_front", "claps their hands in front of their chest"),
    seen("clap.applauds", "applauds"),
    seen("clap.verb", "{verb} with both hands"),
    held("clap.together", "brings their hands together repeatedly"),
];

const SQUAT: [Variant; 6] = [
    seen("squat.squats_down", "squats down{count}"),
    seen("squat.does_a_squat", "does a squat{count}"),
    seen("squat.bends_knees", "bends their knees and squats{count}"),
    seen("squat.crouches", "crouches down and stands back up{count}"),
    seen("squat.verb", "{verb} and rises again{count}"),
    held("squat.lowers", "lowers into a squat{count}"),
];

const KICK: [Variant; 6] = [
    seen("kick.with_leg", "kicks with their {side} leg"),
    seen("kick.forward_foot", "kicks forward with the {side} foot"),
    seen("kick.does_a_kick", "does a kick with the {side} leg"),
    seen("kick.swings_leg", "swings the {side} leg forward in a kick"),
    seen("kick.verb", "{verb} out with the {side} leg"),
    held("kick.delivers", "delivers a kick with the {side} foot"),
];

const TURN_AROUND: [Variant; 6] = [
    seen("turn_around.to_side", "turns around to the {side}"),
    seen(
        "turn_around.shoulder",
        "turns around over their {side} shoulder",
    ),
    seen("turn_around.clock", "turns around {clock}"),
    seen(
        "turn_around.face_back",
        "turns to the {side} to face the other way",
    ),
    seen("turn_around.verb", "{verb} around to the {side}"),
    held("turn_around.about_face", "does an about-face to the {side}"),
];

const BOW: [Variant; 6] = [
    seen("bow.bows", "bows"),
    seen("bow.takes_a_bow", "takes a bow"),
    seen("bow.at_the_waist", "bows forward at the waist"),
    seen(
        "bow.bends_and_straightens",
        "bends forward in a bow and straightens up",
    ),
    seen("bow.verb", "{verb} forward from the waist"),
    held("bow.politely", "bows politely"),
];

const SIT_DOWN: [Variant; 6] = [
    seen("sit_down.sits", "sits down{rise}"),
    seen("sit_down.on_a_chair", "sits down on a chair{rise}"),
    seen("sit_down.takes_a_seat", "takes a seat{rise}"),
    seen("sit_down.lowers", "lowers themselves into a seat{rise}"),
    seen("sit_down.verb", "{verb}{rise}"),
    held("sit_down.settles", "settles into a chair{rise}"),
];

const STRETCH: [Variant; 6] = [
    seen(
        "stretch.above_head",
        "stretches their arms above their head",
    ),
    seen(
        "stretch.side_to_side",
        "stretches, leaning from side to side",
    ),
    seen(
        "stretch.each_side",
        "raises their arms and stretches to each side",
    ),
    seen(
        "stretch.side_stretch",
        "does a side stretch with arms overhead",
    ),
    seen("stretch.verb", "{verb} both arms upward"),
    held("stretch.upper_body", "stretches out their upper body"),
];

const SLOW: [Variant; 2] = [
    seen("pace.slowly", " slowly"),
    seen("pace.slow_pace", " at a slow pace"),
];
const FAST: [Variant; 2] = [
    seen("pace.quickly", " quickly"),
    seen("pace.brisk_pace", " at a brisk pace"),
];
const ONCE: [Variant; 2] = [seen("count.one", ""), seen("count.once", " once")];
const TWICE: [Variant; 2] = [
    seen("count.twice", " twice"),
    seen("count.two_times", " two times"),
];
const THRICE: [Variant; 1] = [seen("count.three_times", " three times")];
const FORWARD: [Variant; 2] = [
    seen("place.forward", " forward"),
    seen("place.forwards", " forwards"),
];
const IN_PLACE: [Variant; 2] = [
    seen("place.in_place", " in place"),
    seen("place.on_the_spot", " on the spot"),
];
const RISE: [Variant; 2] = [
    seen("rise.stands_back_up", " and stands back up"),
    seen("rise.gets_up_again", " and then gets up again"),
];
const NOTHING: [Variant; 1] = [seen("none", "")];

/// Every test-only phrasing of the human captions.
pub fn held_out_templates() -> Vec<&'static str> {
    let mut tables: Vec<&[Variant]> = vec![&JOINERS];
    tables.extend(ActionKind::ALL.map(phrases));
    let mut ids = held_out_ids(&tables);
    ids.extend(lexicon::held_out_ids());
    ids
}

pub(crate) fn phrases(kind: ActionKind) -> &'static [Variant] {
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

/// The lexicon verbs of an action's verb-led phrase (`{verb}`), in the third person.
fn verb_group(kind: ActionKind) -> &'static str {
    match kind {
        ActionKind::Walk | ActionKind::WalkCircle => "verb.move",
        ActionKind::WalkBackward => "verb.retreat",
        ActionKind::Run => "verb.run",
        ActionKind::Jump => "verb.jump",
        ActionKind::Wave | ActionKind::RaiseArms => "verb.raise",
        ActionKind::Clap => "verb.clap",
        ActionKind::Squat => "verb.squat",
        ActionKind::Kick => "verb.kick",
        ActionKind::TurnAround => "verb.turn",
        ActionKind::Bow => "verb.bow",
        ActionKind::SitDown => "verb.sit",
        ActionKind::Stretch => "verb.stretch",
    }
}

/// The verbs that fit an action's verb-led phrase: those that do not repeat its words
/// ("turn around around").
fn verbs(kind: ActionKind) -> Vec<Variant> {
    let phrase = phrases(kind)
        .iter()
        .find(|v| v.text.starts_with("{verb}"))
        .map_or("", |v| v.text);
    lexicon::words(verb_group(kind))
        .iter()
        .filter(|v| !v.text.split(' ').skip(1).any(|word| phrase.contains(word)))
        .copied()
        .collect()
}

/// The modifier tables of an action, in slot order.
fn modifiers(action: &Action) -> [&'static [Variant]; 4] {
    let pace: &'static [Variant] = match action {
        Action::Walk { pace } | Action::WalkBackward { pace } | Action::Run { pace } => {
            match pace {
                Pace::Slow => &SLOW,
                Pace::Normal => &NOTHING,
                Pace::Fast => &FAST,
            }
        }
        _ => &NOTHING,
    };
    let count: &'static [Variant] = match action {
        Action::Jump { count, .. } | Action::Squat { count } => match count {
            0 | 1 => &ONCE,
            2 => &TWICE,
            _ => &THRICE,
        },
        _ => &NOTHING,
    };
    let place: &'static [Variant] = match action {
        Action::Jump { forward: true, .. } => &FORWARD,
        Action::Jump { forward: false, .. } => &IN_PLACE,
        _ => &NOTHING,
    };
    let rise: &'static [Variant] = match action {
        Action::SitDown { stand_up: true } => &RISE,
        _ => &NOTHING,
    };
    [pace, count, place, rise]
}

const PLACEHOLDERS: [&str; 4] = ["{pace}", "{count}", "{place}", "{rise}"];

/// The variant chosen for each slot of one caption.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct CaptionPlan {
    subject: usize,
    joiner: usize,
    /// Per action: phrase, pace, count, place, rise, verb.
    actions: Vec<[usize; 6]>,
}

/// Plans a caption of one or two actions. `novel` forces a test-only phrasing into one
/// randomly chosen slot that has them (an action's verb phrase or the joiner).
pub(crate) fn plan_caption(
    actions: &[Action],
    rng: &mut SampleRng,
    slot: Slot,
    novel: bool,
) -> CaptionPlan {
    let slots = actions.len() + usize::from(actions.len() > 1);
    let forced = novel.then(|| below(rng, slots));
    let slot_for = |i: usize| {
        if forced == Some(i) {
            Slot::HeldOut
        } else {
            slot
        }
    };
    let subject = choose(rng, &SUBJECTS, slot);
    let joiner = choose(rng, &JOINERS, slot_for(actions.len()));
    let actions = actions
        .iter()
        .enumerate()
        .map(|(i, action)| {
            let [pace, count, place, rise] = modifiers(action);
            [
                choose(rng, phrases(action.kind()), slot_for(i)),
                choose(rng, pace, slot),
                choose(rng, count, slot),
                choose(rng, place, slot),
                choose(rng, rise, slot),
                choose(rng, &verbs(action.kind()), slot),
            ]
        })
        .collect();
    CaptionPlan {
        subject,
        joiner,
        actions,
    }
}

pub(crate) fn render_caption(actions: &[Action], plan: &CaptionPlan) -> Caption {
    let mut used = Vec::new();
    let mut take = |table: &[Variant], index: usize| -> &'static str {
        entry(table, index).map_or("", |v| {
            used.push(v.id);
            v.text
        })
    };
    let subject = take(&SUBJECTS, plan.subject);
    let clauses: Vec<String> = actions
        .iter()
        .enumerate()
        .map(|(i, action)| {
            let choice = plan.actions.get(i).copied().unwrap_or_default();
            let mut clause = take(phrases(action.kind()), choice[0]).to_owned();
            if clause.contains("{verb}") {
                let verb = take(&verbs(action.kind()), choice[5]);
                clause = clause.replace("{verb}", &third_person(verb));
            }
            for ((placeholder, table), pick) in PLACEHOLDERS
                .iter()
                .zip(modifiers(action))
                .zip(&choice[1..5])
            {
                clause = clause.replace(placeholder, take(table, *pick));
            }
            fill_side(&clause, action)
        })
        .collect();
    let body = match clauses.as_slice() {
        [only] => only.clone(),
        [first, second, ..] => take(&JOINERS, plan.joiner)
            .replace("{a}", first)
            .replace("{b}", second),
        [] => String::new(),
    };
    Caption {
        text: format!("{subject} {body}."),
        templates: used
            .into_iter()
            .filter(|id| *id != "none")
            .map(String::from)
            .collect(),
    }
}

fn fill_side(clause: &str, action: &Action) -> String {
    let side = match action {
        Action::WalkCircle { side }
        | Action::Wave { side }
        | Action::Kick { side }
        | Action::TurnAround { side } => *side,
        _ => Side::Left,
    };
    let clock = match side {
        Side::Left => "counter-clockwise",
        Side::Right => "clockwise",
    };
    clause
        .replace("{side}", side.word())
        .replace("{clock}", clock)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::rng::{sample_rng, Stream};
    use crate::data::splits::Split;

    #[test]
    fn compositions_read_like_humanml3d() {
        let actions = [
            Action::Wave { side: Side::Right },
            Action::Walk { pace: Pace::Normal },
        ];
        let plan = CaptionPlan {
            subject: 0,
            joiner: 0,
            actions: vec![[0; 6]; 2],
        };
        assert_eq!(
            render_caption(&actions, &plan).text,
            "a person waves with their right hand, then walks forward."
        );
        let jump = [Action::Jump {
            count: 2,
            forward: false,
        }];
        let plan = CaptionPlan {
            subject: 1,
            joiner: 0,
            actions: vec![[1, 0, 1, 1, 0, 0]],
        };
        assert_eq!(
            render_caption(&jump, &plan).text,
            "someone hops on the spot two times."
        );
    }

    #[test]
    fn every_action_has_seen_and_held_out_phrasings() {
        for kind in ActionKind::ALL {
            let table = phrases(kind);
            assert!(
                table.iter().filter(|v| !v.held_out).count() >= 3,
                "{kind:?}"
            );
            assert!(table.iter().any(|v| v.held_out), "{kind:?}");
            assert!(!table[0].held_out);
        }
    }

    #[test]
    fn novel_captions_use_a_held_out_phrasing() {
        let held = held_out_templates();
        let actions = [Action::Bow, Action::Clap];
        for index in 0..100 {
            let mut rng = sample_rng(3, Stream::Human, Split::Test, index);
            let caption = render_caption(
                &actions,
                &plan_caption(&actions, &mut rng, Slot::Seen, true),
            );
            assert!(caption
                .templates
                .iter()
                .any(|id| held.contains(&id.as_str())));
            let caption = render_caption(
                &actions,
                &plan_caption(&actions, &mut rng, Slot::Seen, false),
            );
            assert!(caption
                .templates
                .iter()
                .all(|id| !held.contains(&id.as_str())));
            assert!(!caption.text.contains('{'), "{}", caption.text);
        }
    }
}
