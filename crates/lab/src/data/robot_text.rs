//! Captions of robot programs: what an operator might type or say. A caption is a voice
//! (bare imperative, polite request, third-person description, progressive), one clause per
//! step joined by connectives, and, where the program uses the bounding gait, a word of
//! joy or excitement; trot programs now and then carry a calm or negative mood word, which
//! keeps the trot. A clause is a frame ("{verb} to the {side}") filled with a WordNet verb
//! of the step's motion, a direction word, the step's amount in numbers or words ("2
//! meters", "three metres", "half a meter", "a quarter turn", "a little") and its pace
//! adverb, in one of several word orders.
//!
//! The words come from [`super::lexicon`]; the frames, voices, connectives and amount
//! phrases are tables here. Test-only entries of either kind are listed by
//! [`held_out_templates`].
//!
//! A caption is planned (which variant fills each slot) and then rendered; rendering the plan
//! of a program for the program's mirror image gives the mirrored caption, left and right
//! (and clockwise and counter-clockwise) exchanged.

use super::lexicon::{self, Mood, PartOfSpeech};
use super::rng::{below, chance, SampleRng};
use super::robot_commands::{Amount, Gait, RobotProgram, Step, StepMotion};
use super::text::{
    choose, entry, gerund, held, held_out_ids, number, number_words, seen, third_person, Slot,
    Variant,
};
use super::{Caption, Pace, Side};

/// The grammatical form of a clause's verb.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Form {
    /// "walk forward" (imperatives and requests).
    Base,
    /// "walks forward".
    Third,
    /// "walking forward".
    Gerund,
}

struct Voice {
    variant: Variant,
    form: Form,
}

const fn voice(variant: Variant, form: Form) -> Voice {
    Voice { variant, form }
}

const VOICES: [Voice; 19] = [
    voice(seen("voice.imperative", ""), Form::Base),
    voice(seen("voice.please", "please "), Form::Base),
    voice(seen("voice.could_you", "could you "), Form::Base),
    voice(seen("voice.can_you", "can you "), Form::Base),
    voice(seen("voice.go_ahead_and", "go ahead and "), Form::Base),
    voice(seen("voice.now", "now "), Form::Base),
    voice(seen("voice.you_should", "you should "), Form::Base),
    voice(seen("voice.make_the_robot", "make the robot "), Form::Base),
    voice(seen("voice.have_the_robot", "have the robot "), Form::Base),
    voice(seen("voice.the_robot", "the robot "), Form::Third),
    voice(seen("voice.a_robot", "a robot "), Form::Third),
    voice(seen("voice.the_quadruped", "the quadruped "), Form::Third),
    voice(seen("voice.the_robot_dog", "the robot dog "), Form::Third),
    voice(seen("voice.the_robot_is", "the robot is "), Form::Gerund),
    voice(seen("voice.the_dog_is", "the robot dog is "), Form::Gerund),
    voice(seen("voice.gerund", ""), Form::Gerund),
    voice(
        held("voice.would_you_kindly", "would you kindly "),
        Form::Base,
    ),
    voice(held("voice.the_machine", "the machine "), Form::Third),
    voice(
        held("voice.we_see_the_robot", "we see the robot "),
        Form::Gerund,
    ),
];

/// Closing words of requests (base-form voices only).
const SUFFIXES: [Variant; 5] = [
    seen("suffix.none", ""),
    seen("suffix.please", " please"),
    seen("suffix.now", " now"),
    seen("suffix.at_once", " at once"),
    held("suffix.when_ready", " when you are ready"),
];

/// Openers of multi-step captions.
const OPENERS: [Variant; 2] = [seen("open.none", ""), seen("open.first", "first ")];

struct Joiner {
    variant: Variant,
    /// The form the next clause takes regardless of the voice ("before turning left").
    next: Option<Form>,
}

const fn joiner(variant: Variant, next: Option<Form>) -> Joiner {
    Joiner { variant, next }
}

const JOINERS: [Joiner; 10] = [
    joiner(seen("join.then", ", then "), None),
    joiner(seen("join.and_then", " and then "), None),
    joiner(seen("join.after_that", ", after that "), None),
    joiner(seen("join.and", " and "), None),
    joiner(seen("join.next", ", next "), None),
    joiner(seen("join.then_bare", " then "), None),
    joiner(
        seen("join.followed_by", ", followed by "),
        Some(Form::Gerund),
    ),
    joiner(seen("join.before", " before "), Some(Form::Gerund)),
    joiner(held("join.and_afterwards", ", and afterwards "), None),
    joiner(held("join.subsequently", ", subsequently "), None),
];

/// A clause frame: `{verb}` takes a word of `verbs`, `{dir}` one of `dir`, `{side}` the
/// step's side and `{clock}` its sense of rotation.
struct Frame {
    variant: Variant,
    verbs: &'static [&'static str],
    dir: Option<&'static str>,
}

const fn frame(
    variant: Variant,
    verbs: &'static [&'static str],
    dir: Option<&'static str>,
) -> Frame {
    Frame {
        variant,
        verbs,
        dir,
    }
}

const MOVE: &[&str] = &["verb.move"];
const FORWARD_VERBS: &[&str] = &["verb.move", "verb.advance"];
const SIDE_VERBS: &[&str] = &["verb.move", "verb.sidestep"];
const NONE: &[&str] = &[];

const FORWARD: [Frame; 4] = [
    frame(
        seen("frame.forward.dir", "{verb} {dir}"),
        FORWARD_VERBS,
        Some("dir.forward"),
    ),
    frame(
        seen("frame.forward.straight_ahead", "{verb} straight ahead"),
        FORWARD_VERBS,
        None,
    ),
    frame(
        seen("frame.forward.straight", "{verb} straight"),
        FORWARD_VERBS,
        None,
    ),
    frame(
        held("frame.forward.in_front", "{verb} to the front"),
        FORWARD_VERBS,
        None,
    ),
];

const BACKWARD: [Frame; 3] = [
    frame(
        seen("frame.backward.dir", "{verb} {dir}"),
        MOVE,
        Some("dir.backward"),
    ),
    frame(
        seen("frame.backward.verb", "{verb}"),
        &["verb.retreat"],
        None,
    ),
    frame(
        held("frame.backward.behind", "{verb} to the rear"),
        MOVE,
        None,
    ),
];

const SIDE_STEP: [Frame; 4] = [
    frame(
        seen("frame.side.dir", "{verb} {dir} to the {side}"),
        SIDE_VERBS,
        Some("dir.sideways"),
    ),
    frame(
        seen("frame.side.to_the", "{verb} to the {side}"),
        &["verb.sidestep"],
        None,
    ),
    frame(
        seen("frame.side.bare", "{verb} {side}"),
        &["verb.sidestep"],
        None,
    ),
    frame(
        held("frame.side.dir_bare", "{verb} {dir} {side}"),
        SIDE_VERBS,
        Some("dir.sideways"),
    ),
];

const TURN: [Frame; 5] = [
    frame(
        seen("frame.turn.bare", "{verb} {side}"),
        &["verb.turn"],
        None,
    ),
    frame(
        seen("frame.turn.to_the", "{verb} to the {side}"),
        &["verb.turn"],
        None,
    ),
    frame(
        seen("frame.turn.towards", "{verb} towards the {side}"),
        &["verb.turn"],
        None,
    ),
    frame(
        seen("frame.turn.to_your", "{verb} to your {side}"),
        &["verb.turn"],
        None,
    ),
    frame(
        held("frame.turn.in_place", "{verb} {side} on the spot"),
        &["verb.turn"],
        None,
    ),
];

const TURN_AROUND: [Frame; 6] = [
    frame(
        seen("frame.around.around", "{verb} around to the {side}"),
        &["verb.turn"],
        None,
    ),
    frame(
        seen(
            "frame.around.shoulder",
            "{verb} around over the {side} shoulder",
        ),
        &["verb.turn"],
        None,
    ),
    frame(
        seen("frame.around.half_turn", "make a half turn to the {side}"),
        NONE,
        None,
    ),
    frame(
        seen("frame.around.u_turn", "do a u-turn to the {side}"),
        NONE,
        None,
    ),
    frame(
        seen("frame.around.180", "{verb} 180 degrees to the {side}"),
        &["verb.turn"],
        None,
    ),
    frame(
        held(
            "frame.around.face_back",
            "face the opposite direction by turning {side}",
        ),
        NONE,
        None,
    ),
];

const SPIN: [Frame; 5] = [
    frame(
        seen("frame.spin.in_place", "{verb} in place {clock}"),
        &["verb.spin"],
        None,
    ),
    frame(
        seen("frame.spin.to_the", "{verb} to the {side}"),
        &["verb.spin"],
        None,
    ),
    frame(
        seen(
            "frame.spin.full_circle",
            "{verb} a full circle to the {side}",
        ),
        &["verb.turn"],
        None,
    ),
    frame(
        seen("frame.spin.clock", "{verb} {clock}"),
        &["verb.spin"],
        None,
    ),
    frame(
        held("frame.spin.on_the_spot", "{verb} on the spot to the {side}"),
        &["verb.spin"],
        None,
    ),
];

const ARC: [Frame; 5] = [
    frame(
        seen("frame.arc.to_the", "{verb} to the {side}"),
        &["verb.arc"],
        None,
    ),
    frame(
        seen("frame.arc.in_an_arc", "{verb} in an arc to the {side}"),
        MOVE,
        None,
    ),
    frame(
        seen("frame.arc.along", "{verb} along a curve to the {side}"),
        MOVE,
        None,
    ),
    frame(
        seen("frame.arc.follow", "follow a curve to the {side}"),
        NONE,
        None,
    ),
    frame(
        held("frame.arc.curved_path", "take a curved path to the {side}"),
        NONE,
        None,
    ),
];

const CIRCLE: [Frame; 5] = [
    frame(
        seen("frame.circle.in_a", "{verb} in a circle to the {side}"),
        MOVE,
        None,
    ),
    frame(
        seen("frame.circle.full", "{verb} a full circle {clock}"),
        MOVE,
        None,
    ),
    frame(
        seen("frame.circle.verb", "{verb} {clock}"),
        &["verb.circle"],
        None,
    ),
    frame(
        seen("frame.circle.around", "{verb} around in a {clock} circle"),
        MOVE,
        None,
    ),
    frame(
        held(
            "frame.circle.loop",
            "{verb} all the way around to the {side}",
        ),
        MOVE,
        None,
    ),
];

const STOP: [Frame; 3] = [
    frame(seen("frame.stop.verb", "{verb}"), &["verb.stop"], None),
    frame(seen("frame.stop.come_to", "come to a stop"), NONE, None),
    frame(
        held("frame.stop.where", "{verb} where you are"),
        &["verb.stop"],
        None,
    ),
];

/// Pace phrases besides the lexicon's adverbs.
const SLOW_PHRASES: [Variant; 2] = [
    seen("pace.slow.slow_pace", "at a slow pace"),
    held("pace.slow.unhurried", "without hurrying"),
];
const FAST_PHRASES: [Variant; 3] = [
    seen("pace.fast.fast_pace", "at a fast pace"),
    seen("pace.fast.brisk_pace", "at a brisk pace"),
    held("pace.fast.full_speed", "at full speed"),
];

/// An amount phrase and the values it can say: metres for distances and radii, seconds,
/// degrees, whole turns.
struct AmountPhrase {
    variant: Variant,
    fits: fn(f32) -> bool,
}

const fn amount(variant: Variant, fits: fn(f32) -> bool) -> AmountPhrase {
    AmountPhrase { variant, fits }
}

fn any(_: f32) -> bool {
    true
}
fn in_words(value: f32) -> bool {
    number_words(value).is_some()
}
fn is(target: f32) -> impl Fn(f32) -> bool {
    move |value| (value - target).abs() < 1e-3
}
fn half(value: f32) -> bool {
    is(0.5)(value)
}
fn one_and_a_half(value: f32) -> bool {
    is(1.5)(value)
}
fn two(value: f32) -> bool {
    is(2.0)(value)
}
fn below_one(value: f32) -> bool {
    value < 1.0
}
fn a_little_of_meters(value: f32) -> bool {
    is(A_LITTLE_M)(value)
}
fn a_lot_of_meters(value: f32) -> bool {
    is(A_LOT_M)(value)
}
fn one(value: f32) -> bool {
    is(1.0)(value)
}
fn right_angle(value: f32) -> bool {
    is(90.0)(value)
}
fn half_turn(value: f32) -> bool {
    is(180.0)(value)
}
fn three_quarters(value: f32) -> bool {
    is(270.0)(value)
}
fn slight_turn(value: f32) -> bool {
    is(SLIGHT_TURN_DEG)(value)
}

/// The distance "a little" and "a bit" stand for.
pub(crate) const A_LITTLE_M: f32 = 0.5;
/// The distance "a lot" and "a long way" stand for.
pub(crate) const A_LOT_M: f32 = 5.0;
/// The angle "slightly" and "a little" stand for.
pub(crate) const SLIGHT_TURN_DEG: f32 = 30.0;

const METERS: [AmountPhrase; 15] = [
    amount(seen("amount.meters", " {n} {meters}"), any),
    amount(seen("amount.metres", " {n} {metres}"), any),
    amount(seen("amount.m", " {n} m"), any),
    amount(seen("amount.meters_words", " {w} {meters}"), in_words),
    amount(seen("amount.metres_words", " {w} {metres}"), in_words),
    amount(seen("amount.for_meters", " for {n} {meters}"), any),
    amount(seen("amount.half_a_meter", " half a meter"), half),
    amount(seen("amount.centimeters", " {cm} centimeters"), below_one),
    amount(
        seen("amount.meter_and_a_half", " a meter and a half"),
        one_and_a_half,
    ),
    amount(seen("amount.couple_of_meters", " a couple of meters"), two),
    amount(seen("amount.a_little", " a little"), a_little_of_meters),
    amount(seen("amount.a_bit", " a bit"), a_little_of_meters),
    amount(seen("amount.a_lot", " a lot"), a_lot_of_meters),
    amount(seen("amount.a_long_way", " a long way"), a_lot_of_meters),
    amount(
        held("amount.distance_of", " a distance of {n} {meters}"),
        any,
    ),
];

const SECONDS: [AmountPhrase; 6] = [
    amount(seen("amount.seconds", " for {n} {seconds}"), any),
    amount(seen("amount.seconds_words", " for {w} {seconds}"), in_words),
    amount(seen("amount.s", " for {n} s"), any),
    amount(seen("amount.a_second", " for a second"), one),
    amount(
        seen("amount.couple_of_seconds", " for a couple of seconds"),
        two,
    ),
    amount(
        held("amount.total_seconds", " for a total of {n} {seconds}"),
        any,
    ),
];

const TURN_DEGREES: [AmountPhrase; 11] = [
    amount(seen("amount.degrees", " {n} degrees"), any),
    amount(seen("amount.by_degrees", " by {n} degrees"), any),
    amount(seen("amount.degrees_words", " {w} degrees"), in_words),
    amount(seen("amount.by_degrees_words", " by {w} degrees"), in_words),
    amount(seen("amount.quarter_turn", " a quarter turn"), right_angle),
    amount(
        seen("amount.quarter_of_a_turn", " a quarter of a turn"),
        right_angle,
    ),
    amount(seen("amount.half_turn", " half a turn"), half_turn),
    amount(
        seen("amount.three_quarters", " three quarters of a turn"),
        three_quarters,
    ),
    amount(seen("amount.a_little_turn", " a little"), slight_turn),
    amount(seen("amount.slightly", " slightly"), slight_turn),
    amount(held("amount.degrees_total", " {n} degrees in total"), any),
];

const ARC_DEGREES: [AmountPhrase; 6] = [
    amount(seen("amount.through_degrees", " through {n} degrees"), any),
    amount(seen("amount.for_degrees", " for {n} degrees"), any),
    amount(
        seen("amount.through_words", " through {w} degrees"),
        in_words,
    ),
    amount(
        seen("amount.quarter_circle", " for a quarter circle"),
        right_angle,
    ),
    amount(seen("amount.half_circle", " for half a circle"), half_turn),
    amount(held("amount.arc_of", " along an arc of {n} degrees"), any),
];

const TURNS: [AmountPhrase; 8] = [
    amount(seen("amount.one_turn", ""), one),
    amount(seen("amount.once", " once"), one),
    amount(seen("amount.one_full_turn", " one full turn"), one),
    amount(seen("amount.360", " 360 degrees"), one),
    amount(seen("amount.twice", " twice"), two),
    amount(seen("amount.two_times", " two times"), two),
    amount(seen("amount.two_full_turns", " two full turns"), two),
    amount(held("amount.720", " 720 degrees"), two),
];

const RADIUS: [AmountPhrase; 3] = [
    amount(seen("amount.radius", " with a radius of {n} {meters}"), any),
    amount(seen("amount.of_radius", " of radius {n} {meters}"), any),
    amount(
        held("amount.radius_words", " with a radius of {w} {meters}"),
        in_words,
    ),
];

const NO_AMOUNT: [AmountPhrase; 1] = [amount(seen("amount.none", ""), any)];

/// Where a mood word goes: adverbs before the first verb or at the end, adjectives in a
/// leading "feeling ..." or a closing "in a ... mood".
const ADVERB_PLACES: [Variant; 2] = [seen("mood.before", "{w} "), seen("mood.after", " {w}")];
const ADJECTIVE_PLACES: [Variant; 2] = [
    seen("mood.feeling", "feeling {w}, "),
    seen("mood.in_a_mood", " in {a} {w} mood"),
];

/// Share of trot captions that carry a calm or negative mood word.
const TROT_MOOD_SHARE: f32 = 0.3;

/// Every test-only phrasing of the robot captions: table entries and lexicon words.
pub fn held_out_templates() -> Vec<&'static str> {
    let mut ids: Vec<&'static str> = VOICES
        .iter()
        .map(|v| v.variant)
        .chain(JOINERS.iter().map(|j| j.variant))
        .filter(|v| v.held_out)
        .map(|v| v.id)
        .collect();
    let frames = [
        &FORWARD[..],
        &BACKWARD,
        &SIDE_STEP,
        &TURN,
        &TURN_AROUND,
        &SPIN,
        &ARC,
        &CIRCLE,
        &STOP,
    ];
    ids.extend(
        frames
            .iter()
            .flat_map(|t| t.iter())
            .map(|f| f.variant)
            .filter(|v| v.held_out)
            .map(|v| v.id),
    );
    let amounts = [
        &METERS[..],
        &SECONDS,
        &TURN_DEGREES,
        &ARC_DEGREES,
        &TURNS,
        &RADIUS,
    ];
    ids.extend(
        amounts
            .iter()
            .flat_map(|t| t.iter())
            .map(|a| a.variant)
            .filter(|v| v.held_out)
            .map(|v| v.id),
    );
    ids.extend(held_out_ids(&[&SUFFIXES, &SLOW_PHRASES, &FAST_PHRASES]));
    ids.extend(lexicon::held_out_ids());
    ids.sort_unstable();
    ids.dedup();
    ids
}

fn frames(motion: StepMotion) -> &'static [Frame] {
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

/// The verbs a frame can take for a step: its groups, and for forward walking the verbs that
/// say the step's pace themselves ("run", "stroll"). Verbs that already say "around" are
/// left out of frames that add it.
fn verbs(frame: &Frame, step: &Step) -> Vec<Variant> {
    let mut groups: Vec<&str> = frame.verbs.to_vec();
    if step.motion == StepMotion::Forward && !groups.is_empty() {
        match step.pace {
            Pace::Fast => groups.push("verb.run"),
            Pace::Slow => groups.push("verb.slow"),
            Pace::Normal => {}
        }
    }
    let says_around = frame.variant.text.contains("{verb} around");
    groups
        .into_iter()
        .flat_map(lexicon::words)
        .filter(|v| !(says_around && v.text.contains("around")))
        .copied()
        .collect()
}

fn directions(frame: &Frame) -> &'static [Variant] {
    frame.dir.map_or(&[], lexicon::words)
}

fn clock_words(side: Side) -> &'static [Variant] {
    lexicon::words(match side {
        Side::Left => "dir.counterclockwise",
        Side::Right => "dir.clockwise",
    })
}

/// The pace words of a step: the lexicon's adverbs, then the phrases.
fn paces(pace: Pace) -> Vec<Variant> {
    let (group, phrases): (&str, &[Variant]) = match pace {
        Pace::Slow => ("adv.slow", &SLOW_PHRASES),
        Pace::Fast => ("adv.fast", &FAST_PHRASES),
        Pace::Normal => return Vec::new(),
    };
    lexicon::words(group)
        .iter()
        .chain(phrases)
        .copied()
        .collect()
}

/// The amount phrases of a step and the value they say.
fn amounts(step: &Step) -> (&'static [AmountPhrase], f32) {
    match (step.motion, step.amount) {
        (_, Amount::Meters(m)) => (&METERS, m),
        (_, Amount::Seconds(s)) => (&SECONDS, s),
        (StepMotion::Arc { .. }, Amount::Degrees(d)) => (&ARC_DEGREES, d),
        (_, Amount::Degrees(d)) => (&TURN_DEGREES, d),
        (_, Amount::Turns(n)) => (&TURNS, f32::from(n)),
        (_, Amount::Radius(r)) => (&RADIUS, r),
        (_, Amount::Unspecified) => (&NO_AMOUNT, 0.0),
    }
}

/// Indices of the amount phrases that can say the step's value.
fn fitting_amounts(step: &Step) -> Vec<Variant> {
    let (table, value) = amounts(step);
    table
        .iter()
        .filter(|a| (a.fits)(value))
        .map(|a| a.variant)
        .collect()
}

fn mood_places(part: PartOfSpeech) -> &'static [Variant] {
    match part {
        PartOfSpeech::Adverb => &ADVERB_PLACES,
        PartOfSpeech::Adjective => &ADJECTIVE_PLACES,
    }
}

/// The variant chosen for each slot of one caption.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct CaptionPlan {
    voice: usize,
    suffix: usize,
    opener: usize,
    joiners: Vec<usize>,
    steps: Vec<StepPlan>,
    mood: Option<MoodPlan>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct StepPlan {
    frame: usize,
    verb: usize,
    dir: usize,
    clock: usize,
    amount: usize,
    pace: usize,
    /// "slowly walk forward" rather than "walk forward slowly".
    pace_first: bool,
    /// "turn 90 degrees to the left" rather than "turn to the left 90 degrees".
    amount_first: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct MoodPlan {
    mood: Mood,
    part: PartOfSpeech,
    word: usize,
    place: usize,
}

/// A slot of a caption that can take a test-only variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NovelSlot {
    Voice,
    Joiner(usize),
    Frame(usize),
    Verb(usize),
    Dir(usize),
    Amount(usize),
    Pace(usize),
    Mood,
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
    let voices: Vec<Variant> = VOICES.iter().map(|v| v.variant).collect();
    let voice = choose(rng, &voices, slot_for(NovelSlot::Voice));
    let base_form = VOICES.get(voice).is_some_and(|v| v.form == Form::Base);
    let suffix = if base_form {
        choose(rng, &SUFFIXES, slot)
    } else {
        0
    };
    let multi = program.steps.len() > 1;
    let opener = if multi {
        choose(rng, &OPENERS, slot)
    } else {
        0
    };
    let joiner_variants: Vec<Variant> = JOINERS.iter().map(|j| j.variant).collect();
    let joiners = (1..program.steps.len())
        .map(|i| choose(rng, &joiner_variants, slot_for(NovelSlot::Joiner(i - 1))))
        .collect();
    let steps = program
        .steps
        .iter()
        .enumerate()
        .map(|(i, step)| plan_step(step, rng, slot, slot_for, i))
        .collect();
    let mood = plan_mood(
        program.gait,
        rng,
        slot_for(NovelSlot::Mood),
        forced == Some(NovelSlot::Mood),
    );
    CaptionPlan {
        voice,
        suffix,
        opener,
        joiners,
        steps,
        mood,
    }
}

fn plan_step(
    step: &Step,
    rng: &mut SampleRng,
    slot: Slot,
    slot_for: impl Fn(NovelSlot) -> Slot,
    index: usize,
) -> StepPlan {
    let table = frames(step.motion);
    let frame_slot = slot_for(NovelSlot::Frame(index));
    let verb_slot = slot_for(NovelSlot::Verb(index));
    let dir_slot = slot_for(NovelSlot::Dir(index));
    // A forced verb or direction needs a frame that has a test-only one.
    let frame = if verb_slot == Slot::HeldOut {
        choose_frame_where(rng, table, |f| verbs(f, step).iter().any(|v| v.held_out))
    } else if dir_slot == Slot::HeldOut {
        choose_frame_where(rng, table, |f| directions(f).iter().any(|v| v.held_out))
    } else {
        let variants: Vec<Variant> = table.iter().map(|f| f.variant).collect();
        choose(rng, &variants, frame_slot)
    };
    let chosen = &table[frame.min(table.len() - 1)];
    let side = step.motion.side().unwrap_or(Side::Left);
    StepPlan {
        frame,
        verb: choose(rng, &verbs(chosen, step), verb_slot),
        dir: choose(rng, directions(chosen), dir_slot),
        clock: choose(rng, clock_words(side), slot),
        amount: choose(
            rng,
            &fitting_amounts(step),
            slot_for(NovelSlot::Amount(index)),
        ),
        pace: choose(rng, &paces(step.pace), slot_for(NovelSlot::Pace(index))),
        pace_first: chance(rng, 0.3),
        amount_first: chance(rng, 0.3),
    }
}

fn choose_frame_where(
    rng: &mut SampleRng,
    table: &[Frame],
    wanted: impl Fn(&Frame) -> bool,
) -> usize {
    let fitting: Vec<usize> = (0..table.len()).filter(|&i| wanted(&table[i])).collect();
    fitting.get(below(rng, fitting.len())).copied().unwrap_or(0)
}

/// Gallop programs always carry an excited word; trot programs sometimes a calm or negative
/// one (always when `forced`, so that a trot caption can be made novel by its mood word).
fn plan_mood(gait: Gait, rng: &mut SampleRng, slot: Slot, forced: bool) -> Option<MoodPlan> {
    let mood = match gait {
        Gait::Gallop => Mood::Excited,
        Gait::Trot if forced || chance(rng, TROT_MOOD_SHARE) => {
            if chance(rng, 0.5) {
                Mood::Calm
            } else {
                Mood::Negative
            }
        }
        Gait::Trot => return None,
    };
    // A forced test-only word needs a part of speech that has one.
    let parts: Vec<PartOfSpeech> = [PartOfSpeech::Adverb, PartOfSpeech::Adjective]
        .into_iter()
        .filter(|&part| {
            slot != Slot::HeldOut || lexicon::mood_words(mood, part).iter().any(|v| v.held_out)
        })
        .collect();
    let part = parts
        .get(below(rng, parts.len()))
        .copied()
        .unwrap_or(PartOfSpeech::Adverb);
    Some(MoodPlan {
        mood,
        part,
        word: choose(rng, lexicon::mood_words(mood, part), slot),
        place: choose(rng, mood_places(part), Slot::Any),
    })
}

fn pick_novel_slot(program: &RobotProgram, rng: &mut SampleRng) -> Option<NovelSlot> {
    let has_held = |table: &[Variant]| table.iter().any(|v| v.held_out);
    // Suffixes are left out: a descriptive voice drops them.
    let mut candidates = vec![NovelSlot::Voice, NovelSlot::Mood];
    candidates.extend((1..program.steps.len()).map(|i| NovelSlot::Joiner(i - 1)));
    for (i, step) in program.steps.iter().enumerate() {
        let table = frames(step.motion);
        if table.iter().any(|f| f.variant.held_out) {
            candidates.push(NovelSlot::Frame(i));
        }
        if table.iter().any(|f| has_held(&verbs(f, step))) {
            candidates.push(NovelSlot::Verb(i));
        }
        if table.iter().any(|f| has_held(directions(f))) {
            candidates.push(NovelSlot::Dir(i));
        }
        if has_held(&fitting_amounts(step)) {
            candidates.push(NovelSlot::Amount(i));
        }
        if has_held(&paces(step.pace)) {
            candidates.push(NovelSlot::Pace(i));
        }
    }
    candidates.get(below(rng, candidates.len())).copied()
}

/// Writes the caption a plan describes. Plans and programs are matched by construction; a
/// plan of another program still renders (each slot falls back to its table's first variant).
pub(crate) fn render_caption(program: &RobotProgram, plan: &CaptionPlan) -> Caption {
    let mut used: Vec<&'static str> = Vec::new();
    let voice = VOICES.get(plan.voice).unwrap_or(&VOICES[0]);
    used.push(voice.variant.id);
    let mood = plan
        .mood
        .filter(|m| (m.mood == Mood::Excited) == (program.gait == Gait::Gallop));
    let mood_text = mood.and_then(|m| {
        let word = entry(lexicon::mood_words(m.mood, m.part), m.word)?;
        let place = entry(mood_places(m.part), m.place)?;
        used.extend([word.id, place.id]);
        let article = if word.text.starts_with(['a', 'e', 'i', 'o', 'u']) {
            "an"
        } else {
            "a"
        };
        let words = place.text.replace("{a}", article).replace("{w}", word.text);
        Some((words, place.id))
    });
    let mut text = String::new();
    if let Some((words, "mood.feeling")) = &mood_text {
        text.push_str(words);
    }
    text.push_str(voice.variant.text);
    let mut form = voice.form;
    for (i, step) in program.steps.iter().enumerate() {
        if i > 0 {
            let joiner = JOINERS
                .get(plan.joiners.get(i - 1).copied().unwrap_or(0))
                .unwrap_or(&JOINERS[0]);
            used.push(joiner.variant.id);
            text.push_str(joiner.variant.text);
            form = joiner.next.unwrap_or(voice.form);
        }
        let choice = plan.steps.get(i).copied().unwrap_or_default();
        let mut clause = render_step(step, &choice, form, &mut used);
        if i == 0 {
            if let Some((words, "mood.before")) = &mood_text {
                clause = format!("{words}{clause}");
            }
            if program.steps.len() > 1 {
                let opener = entry(&OPENERS, plan.opener).unwrap_or(&OPENERS[0]);
                used.push(opener.id);
                clause = format!("{}{clause}", opener.text);
            }
        }
        text.push_str(&clause);
    }
    if let Some((words, "mood.after" | "mood.in_a_mood")) = &mood_text {
        text.push_str(words);
    }
    if voice.form == Form::Base {
        let suffix = entry(&SUFFIXES, plan.suffix).unwrap_or(&SUFFIXES[0]);
        used.push(suffix.id);
        text.push_str(suffix.text);
    }
    Caption {
        text,
        templates: used.into_iter().map(String::from).collect(),
    }
}

/// One step's clause in the given form, with its amount and pace in the planned order.
fn render_step(step: &Step, plan: &StepPlan, form: Form, used: &mut Vec<&'static str>) -> String {
    let table = frames(step.motion);
    let frame = table.get(plan.frame).unwrap_or(&table[0]);
    used.push(frame.variant.id);
    let side = step.motion.side().unwrap_or(Side::Left);
    let template = frame.variant.text;
    // The clause's head is its verb (the lexicon's or the frame's first word); the rest
    // follows it.
    let (head, rest) = match template.strip_prefix("{verb}") {
        Some(rest) => {
            let verbs = verbs(frame, step);
            let verb = entry(&verbs, plan.verb).map_or("", |v| {
                used.push(v.id);
                v.text
            });
            (verb.to_owned(), rest)
        }
        None => {
            let at = template.find(' ').unwrap_or(template.len());
            (template[..at].to_owned(), &template[at..])
        }
    };
    let rest = fill_rest(rest, frame, side, plan, used);
    let head = match form {
        Form::Base => head,
        Form::Third => third_person(&head),
        Form::Gerund => gerund(&head),
    };
    let fitting = fitting_amounts(step);
    let amount = entry(&fitting, plan.amount).map_or(String::new(), |a| {
        used.push(a.id);
        fill_amount(a.text, step)
    });
    let verb_led = template.starts_with("{verb}");
    let clause = if plan.amount_first && verb_led && !amount.starts_with(" for") {
        format!("{head}{amount}{rest}")
    } else {
        format!("{head}{rest}{amount}")
    };
    let paces = paces(step.pace);
    let Some(pace) = entry(&paces, plan.pace) else {
        return clause;
    };
    used.push(pace.id);
    let single_adverb = !pace.text.contains(' ') && pace.text.ends_with("ly");
    if plan.pace_first && single_adverb {
        format!("{} {clause}", pace.text)
    } else {
        format!("{clause} {}", pace.text)
    }
}

/// The frame's text after its head with side, direction and sense of rotation filled in.
fn fill_rest(
    rest: &str,
    frame: &Frame,
    side: Side,
    plan: &StepPlan,
    used: &mut Vec<&'static str>,
) -> String {
    let mut text = rest.replace("{side}", side.word());
    if text.contains("{dir}") {
        if let Some(dir) = entry(directions(frame), plan.dir) {
            used.push(dir.id);
            text = text.replace("{dir}", dir.text);
        }
    }
    if text.contains("{clock}") {
        if let Some(clock) = entry(clock_words(side), plan.clock) {
            used.push(clock.id);
            text = text.replace("{clock}", clock.text);
        }
    }
    text
}

fn fill_amount(template: &str, step: &Step) -> String {
    let value = match step.amount {
        Amount::Meters(v) | Amount::Radius(v) | Amount::Seconds(v) | Amount::Degrees(v) => v,
        Amount::Turns(n) => f32::from(n),
        Amount::Unspecified => return template.to_owned(),
    };
    let singular = (value - 1.0).abs() < 1e-3;
    let unit = |one: &str, many: &str| {
        if singular {
            one.to_owned()
        } else {
            many.to_owned()
        }
    };
    template
        .replace("{n}", &number(value))
        .replace("{w}", &number_words(value).unwrap_or_else(|| number(value)))
        .replace("{cm}", &number(value * 100.0))
        .replace("{meters}", &unit("meter", "meters"))
        .replace("{metres}", &unit("metre", "metres"))
        .replace("{seconds}", &unit("second", "seconds"))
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
                    amount: Amount::Degrees(90.0),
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

    fn plan(voice: usize, joiners: Vec<usize>, steps: Vec<StepPlan>) -> CaptionPlan {
        CaptionPlan {
            voice,
            suffix: 0,
            opener: 0,
            joiners,
            steps,
            mood: Some(MoodPlan {
                mood: Mood::Excited,
                part: PartOfSpeech::Adverb,
                word: lexicon::mood_words(Mood::Excited, PartOfSpeech::Adverb)
                    .iter()
                    .position(|v| v.text == "happily")
                    .unwrap(),
                place: 0,
            }),
        }
    }

    #[test]
    fn a_fixed_plan_renders_the_expected_sentence() {
        let caption = render_caption(
            &program(),
            &plan(9, vec![0, 1], vec![StepPlan::default(); 3]),
        );
        assert_eq!(
            caption.text,
            "the robot happily walks forward 2 meters slowly, then turns right 90 degrees and \
             then spins in place counter-clockwise twice"
        );
        assert!(caption
            .templates
            .contains(&"frame.spin.in_place".to_owned()));
        assert!(caption.templates.contains(&"verb.move.walk".to_owned()));
    }

    #[test]
    fn word_orders_forms_and_connectives_vary_the_sentence() {
        let words_amount = StepPlan {
            amount: 3,
            pace_first: true,
            amount_first: true,
            ..StepPlan::default()
        };
        let steps = vec![
            words_amount,
            StepPlan {
                amount: 4,
                ..words_amount
            },
            StepPlan {
                amount: 1,
                ..StepPlan::default()
            },
        ];
        let caption = render_caption(&program(), &plan(1, vec![6, 7], steps));
        assert_eq!(
            caption.text,
            "please happily slowly walk two meters forward, followed by turning a quarter turn \
             right before spinning in place counter-clockwise two times"
        );
    }

    #[test]
    fn seen_plans_avoid_and_novel_plans_use_held_out_phrasings() {
        let held = held_out_templates();
        for index in 0..300 {
            let mut rng = sample_rng(5, Stream::Robot, Split::Test, index);
            let seen_caption = render_caption(
                &program(),
                &plan_caption(&program(), &mut rng, Slot::Seen, false),
            );
            assert!(
                seen_caption
                    .templates
                    .iter()
                    .all(|id| !held.contains(&id.as_str())),
                "{seen_caption:?}"
            );
            assert!(!seen_caption.text.contains('{'), "{}", seen_caption.text);
            let novel = render_caption(
                &program(),
                &plan_caption(&program(), &mut rng, Slot::Seen, true),
            );
            assert!(
                novel.templates.iter().any(|id| held.contains(&id.as_str())),
                "{novel:?}"
            );
        }
    }

    #[test]
    fn amounts_say_their_value() {
        let step = |motion, amount| Step {
            motion,
            amount,
            pace: Pace::Normal,
        };
        let say = |s: &Step| -> Vec<String> {
            fitting_amounts(s)
                .iter()
                .map(|v| fill_amount(v.text, s))
                .collect()
        };
        let half = say(&step(StepMotion::Forward, Amount::Meters(0.5)));
        for phrase in [
            " half a meter",
            " 50 centimeters",
            " a little",
            " 0.5 meters",
        ] {
            assert!(half.contains(&phrase.to_owned()), "{half:?}");
        }
        let one = say(&step(StepMotion::Backward, Amount::Meters(1.0)));
        assert!(one.contains(&" one metre".to_owned()) && one.contains(&" 1 meter".to_owned()));
        assert!(!one.iter().any(|p| p.contains("a little")));
        let quarter = say(&step(
            StepMotion::Turn { side: Side::Left },
            Amount::Degrees(90.0),
        ));
        assert!(
            quarter.contains(&" a quarter turn".to_owned())
                && quarter.contains(&" ninety degrees".to_owned())
        );
        let spin = say(&step(
            StepMotion::Spin { side: Side::Left },
            Amount::Turns(2),
        ));
        assert!(spin.contains(&" twice".to_owned()) && !spin.contains(&" once".to_owned()));
    }

    #[test]
    fn trot_captions_never_carry_excited_words() {
        let trot = RobotProgram {
            gait: Gait::Trot,
            ..program()
        };
        let (mut calm_or_negative, mut excited) = (0, 0);
        for index in 0..300 {
            let mut rng = sample_rng(9, Stream::Robot, Split::Train, index);
            for caption in [
                render_caption(&trot, &plan_caption(&trot, &mut rng, Slot::Seen, false)),
                render_caption(
                    &program(),
                    &plan_caption(&program(), &mut rng, Slot::Seen, false),
                ),
            ] {
                calm_or_negative += usize::from(
                    caption
                        .templates
                        .iter()
                        .any(|t| t.starts_with("mood.calm.") || t.starts_with("mood.negative.")),
                );
                excited += usize::from(
                    caption
                        .templates
                        .iter()
                        .any(|t| t.starts_with("mood.excited.")),
                );
            }
        }
        assert_eq!(excited, 300);
        assert!((60..150).contains(&calm_or_negative), "{calm_or_negative}");
    }
}
