//! The robot set: sampled programs rendered to trajectories, augmented as QUAD-LOCO was
//! (mirroring and time-scaling), each with several paraphrased captions.

use serde::{Deserialize, Serialize};

use motionglot_core::motion::robot::BodyVelocity;

use super::rng::{sample_rng, uniform, SampleRng, Stream};
use super::robot_commands::{
    sample_program, Amount, Gait, RobotProgram, Step, StepMotion, Transitions,
};
use super::robot_render::{
    max_speedup, mirrored, render_program, time_scaled, Rendered, MAX_ROBOT_FRAMES,
    MIN_ROBOT_FRAMES,
};
use super::robot_text::{held_out_templates, plan_caption, render_caption};
use super::splits::{test_holds_combination, Split};
use super::text::Slot;
use super::{Caption, FrameSpan, Pace, Side, CAPTIONS_PER_SAMPLE};

/// Samples per sampled program: {as driven, mirrored} x {real time, slower, faster}.
pub const ROBOT_AUGMENTATIONS: usize = 6;

/// Playback factors of the time-scaled copies (QUAD-LOCO's augmentation; the range keeps the
/// pace words of the captions truthful).
const SLOWEST: f32 = 0.8;
const FASTEST: f32 = 1.25;
const NEAR_REAL_TIME: f32 = 0.05;
const PROGRAM_DRAWS: usize = 32;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSample {
    pub id: String,
    pub split: Split,
    /// Index of the sampled program within its split; its augmentations share it, so any
    /// per-program analysis (or a further split) can keep them together.
    pub source: usize,
    pub mirrored: bool,
    /// Playback factor against the rendered program: 1 as driven, above 1 faster.
    pub time_scale: f32,
    pub program: RobotProgram,
    pub captions: Vec<Caption>,
    /// Frames each program step occupies (in `program.steps` order); standing frames between
    /// steps belong to none.
    pub spans: Vec<FrameSpan>,
    /// What makes this sample novel (test only): `transition:<from>><to>`, `template:<id>`.
    pub held_out: Vec<String>,
    pub frames: usize,
    /// One body velocity per frame at 20 fps; stored in the split's safetensors file.
    #[serde(skip)]
    pub velocities: Vec<BodyVelocity>,
}

/// `count` robot samples of `split`: whole augmentation groups of [`ROBOT_AUGMENTATIONS`]
/// samples, the last group cut short when `count` is not a multiple.
pub fn generate_robot_samples(seed: u64, split: Split, count: usize) -> Vec<RobotSample> {
    let mut samples: Vec<RobotSample> = (0..count.div_ceil(ROBOT_AUGMENTATIONS))
        .flat_map(|source| robot_group(seed, split, source))
        .collect();
    samples.truncate(count);
    samples
}

/// The augmentation group of one sampled program.
pub(crate) fn robot_group(seed: u64, split: Split, source: usize) -> Vec<RobotSample> {
    let mut rng = sample_rng(seed, Stream::Robot, split, source);
    let test = split == Split::Test;
    let combination = test && test_holds_combination(source);
    let transitions = if combination {
        Transitions::HeldOut
    } else {
        Transitions::Seen
    };
    let slot = if test { Slot::Any } else { Slot::Seen };
    let (program, rendered) = sample_rendered(&mut rng, transitions);
    let factors = scale_factors(&rendered, &mut rng);
    let mut group = Vec::with_capacity(ROBOT_AUGMENTATIONS);
    for (variant, factor) in [1.0].into_iter().chain(factors).enumerate() {
        let (program, motion) = if variant == 0 {
            (program.clone(), rendered.clone())
        } else {
            (program.time_scaled(factor), time_scaled(&rendered, factor))
        };
        let novel_phrasing = test && !combination;
        let plans: Vec<_> = (0..CAPTIONS_PER_SAMPLE)
            .map(|c| plan_caption(&program, &mut rng, slot, novel_phrasing && c == 0))
            .collect();
        for mirror in [false, true] {
            let (program, motion) = if mirror {
                (program.mirrored(), mirrored(&motion))
            } else {
                (program.clone(), motion.clone())
            };
            let captions: Vec<Caption> =
                plans.iter().map(|p| render_caption(&program, p)).collect();
            let suffix = if mirror { "m" } else { "" };
            group.push(RobotSample {
                id: format!("robot-{split}-{source:06}-t{variant}{suffix}"),
                split,
                source,
                mirrored: mirror,
                time_scale: factor,
                held_out: held_out_elements(&program, &captions),
                frames: motion.velocities.len(),
                program,
                captions,
                spans: motion.spans,
                velocities: motion.velocities,
            });
        }
    }
    group
}

fn sample_rendered(rng: &mut SampleRng, transitions: Transitions) -> (RobotProgram, Rendered) {
    for _ in 0..PROGRAM_DRAWS {
        let program = sample_program(rng, transitions);
        if let Some(rendered) = render_program(&program, rng) {
            return (program, rendered);
        }
    }
    let program = fallback_program(transitions);
    match render_program(&program, rng) {
        Some(rendered) => (program, rendered),
        None => standing_program(),
    }
}

/// A short program of the requested kind, for the (practically impossible) case that every
/// draw ran too long.
fn fallback_program(transitions: Transitions) -> RobotProgram {
    let step = |motion| Step {
        motion,
        amount: Amount::Unspecified,
        pace: Pace::Normal,
    };
    let steps = match transitions {
        Transitions::Seen => vec![step(StepMotion::Forward)],
        Transitions::HeldOut => vec![
            step(StepMotion::Backward),
            step(StepMotion::Turn { side: Side::Left }),
        ],
    };
    RobotProgram {
        steps,
        gait: Gait::Trot,
    }
}

fn standing_program() -> (RobotProgram, Rendered) {
    let frames = MIN_ROBOT_FRAMES;
    let program = RobotProgram {
        steps: vec![Step {
            motion: StepMotion::Stop,
            amount: Amount::Seconds(frames as f32 / motionglot_core::motion::robot::FPS),
            pace: Pace::Normal,
        }],
        gait: Gait::Trot,
    };
    let rendered = Rendered {
        velocities: vec![BodyVelocity::ZERO; frames],
        spans: vec![FrameSpan {
            start: 0,
            end: frames,
        }],
    };
    (program, rendered)
}

/// One slower and one faster playback factor where the limits allow them: faster copies must
/// stay within the velocity limits, slower ones within 20 s. When one direction is closed the
/// other is used twice.
fn scale_factors(rendered: &Rendered, rng: &mut SampleRng) -> [f32; 2] {
    let frames = rendered.velocities.len() as f32;
    let slowest = SLOWEST.max(frames / (MAX_ROBOT_FRAMES as f32 - 1.0));
    let fastest = FASTEST.min(max_speedup(&rendered.velocities));
    let slow_ok = slowest < 1.0 - NEAR_REAL_TIME;
    let fast_ok = fastest > 1.0 + NEAR_REAL_TIME;
    let mut slow = || uniform(rng, slowest, 1.0 - NEAR_REAL_TIME);
    match (slow_ok, fast_ok) {
        (true, true) => {
            let s = slow();
            [s, uniform(rng, 1.0 + NEAR_REAL_TIME, fastest)]
        }
        (true, false) => [slow(), slow()],
        (false, true) => [
            uniform(rng, 1.0 + NEAR_REAL_TIME, fastest),
            uniform(rng, 1.0 + NEAR_REAL_TIME, fastest),
        ],
        (false, false) => [1.0, 1.0],
    }
}

fn held_out_elements(program: &RobotProgram, captions: &[Caption]) -> Vec<String> {
    let templates = held_out_templates();
    let mut elements: Vec<String> = program
        .held_out_transitions()
        .into_iter()
        .map(|t| format!("transition:{t}"))
        .collect();
    for caption in captions {
        for id in &caption.templates {
            if templates.contains(&id.as_str()) {
                elements.push(format!("template:{id}"));
            }
        }
    }
    elements.sort();
    elements.dedup();
    elements
}

#[cfg(test)]
mod tests {
    use std::f32::consts::{PI, TAU};

    use super::*;
    use crate::data::robot_render::FRAMES_PER_TOKEN;
    use motionglot_core::motion::robot::{integrate, Pose2, VelocityLimits, FPS};

    /// Displacement in the frame of the step's start pose, and heading change, of a span.
    fn step_delta(poses: &[Pose2], span: FrameSpan) -> (f32, f32, f32) {
        let start = if span.start == 0 {
            Pose2::default()
        } else {
            poses[span.start - 1]
        };
        let end = poses[span.end - 1];
        let (sin, cos) = start.heading.sin_cos();
        let (dx, dy) = (end.x - start.x, end.y - start.y);
        (
            cos * dx + sin * dy,
            -sin * dx + cos * dy,
            end.heading - start.heading,
        )
    }

    fn sign(side: Side) -> f32 {
        match side {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }

    /// The direction-adherence check an evaluator would run, with loose magnitudes.
    fn assert_follows_program(sample: &RobotSample) {
        let poses = integrate(&sample.velocities, FPS, Pose2::default()).unwrap();
        assert_eq!(sample.spans.len(), sample.program.steps.len());
        for (step, span) in sample.program.steps.iter().zip(&sample.spans) {
            let (forward, left, turn) = step_delta(&poses, *span);
            let context = format!("{} {step:?}: {forward} {left} {turn}", sample.id);
            let straight = turn.abs() < 0.3;
            let in_place = forward.hypot(left) < 0.35;
            let ok = match step.motion {
                StepMotion::Forward => forward > 0.1 && straight,
                StepMotion::Backward => forward < -0.1 && straight,
                StepMotion::SideStep { side } => sign(side) * left > 0.1 && straight,
                StepMotion::Turn { side } => sign(side) * turn > 0.2 && in_place,
                StepMotion::TurnAround { side } => (sign(side) * turn - PI).abs() < 0.4 && in_place,
                StepMotion::Spin { side } => sign(side) * turn > TAU - 0.6 && in_place,
                // A half-circle arc ends beside its start, so only sideways progress is certain.
                StepMotion::Arc { side } => {
                    forward > -0.2 && sign(side) * turn > 0.5 && sign(side) * left > 0.1
                }
                StepMotion::Circle { side } => {
                    (sign(side) * turn - TAU).abs() < 0.6 && forward.hypot(left) < 0.8
                }
                StepMotion::Stop => forward == 0.0 && left == 0.0 && turn == 0.0,
            };
            assert!(ok, "{context}");
        }
    }

    #[test]
    fn trajectories_obey_their_programs_in_every_augmentation() {
        let limits = VelocityLimits::default();
        for split in Split::ALL {
            for sample in generate_robot_samples(11, split, 240) {
                assert_follows_program(&sample);
                assert!((MIN_ROBOT_FRAMES..=MAX_ROBOT_FRAMES).contains(&sample.frames));
                assert_eq!(sample.frames % FRAMES_PER_TOKEN, 0);
                assert_eq!(sample.frames, sample.velocities.len());
                assert_eq!(sample.velocities.last(), Some(&BodyVelocity::ZERO));
                for v in &sample.velocities {
                    assert!(!limits.clamp(*v).1, "{} exceeds limits: {v:?}", sample.id);
                    assert!(v.forward <= 1.6);
                }
                assert_eq!(sample.captions.len(), CAPTIONS_PER_SAMPLE);
            }
        }
    }

    fn swap_sides(text: &str) -> String {
        text.split(' ')
            .map(|word| {
                let core = word.trim_end_matches([',', '.']);
                let tail = &word[core.len()..];
                // The mirror of any counter-clockwise word is "clockwise", whose own mirror is
                // the first counter-clockwise word of the lexicon.
                let swapped = match core {
                    "left" => "right",
                    "right" => "left",
                    "clockwise" => "counter-clockwise",
                    "counter-clockwise" | "counterclockwise" | "anticlockwise" => "clockwise",
                    other => other,
                };
                format!("{swapped}{tail}")
            })
            .collect::<Vec<_>>()
            .join(" ")
    }

    #[test]
    fn mirroring_flips_left_and_right_in_text_and_motion() {
        let samples = generate_robot_samples(3, Split::Train, 120);
        let mut sided = 0;
        for pair in samples.chunks(2) {
            let (plain, mirror) = (&pair[0], &pair[1]);
            assert!(!plain.mirrored && mirror.mirrored);
            assert_eq!(plain.program.mirrored(), mirror.program);
            let sense_free = |templates: &[String]| -> Vec<String> {
                templates
                    .iter()
                    .filter(|t| !t.starts_with("dir.clockwise") && !t.starts_with("dir.counter"))
                    .cloned()
                    .collect()
            };
            for (a, b) in plain.captions.iter().zip(&mirror.captions) {
                assert_eq!(swap_sides(&a.text), b.text);
                assert_eq!(sense_free(&a.templates), sense_free(&b.templates));
                sided += usize::from(a.text != b.text);
            }
            for (a, b) in plain.velocities.iter().zip(&mirror.velocities) {
                assert_eq!(
                    (a.forward, -a.left, -a.yaw_rate),
                    (b.forward, b.left, b.yaw_rate)
                );
            }
            let end = |s: &RobotSample| {
                *integrate(&s.velocities, FPS, Pose2::default())
                    .unwrap()
                    .last()
                    .unwrap()
            };
            let (p, m) = (end(plain), end(mirror));
            assert!((p.x - m.x).abs() < 1e-4 && (p.y + m.y).abs() < 1e-4);
        }
        assert!(sided > 20, "too few captions mention a side: {sided}");
    }

    #[test]
    fn groups_hold_real_time_slower_and_faster_copies() {
        for sample in generate_robot_samples(4, Split::Val, 60) {
            let expected = sample.id.ends_with("t0") || sample.id.ends_with("t0m");
            assert_eq!(sample.time_scale == 1.0, expected, "{}", sample.id);
            assert!((SLOWEST..=FASTEST).contains(&sample.time_scale));
        }
    }

    #[test]
    fn gallop_goes_with_excited_words_and_only_with_them() {
        for split in Split::ALL {
            for sample in generate_robot_samples(8, split, 120) {
                for caption in &sample.captions {
                    let excited = caption
                        .templates
                        .iter()
                        .any(|t| t.starts_with("mood.excited."));
                    assert_eq!(
                        excited,
                        sample.program.gait == Gait::Gallop,
                        "{}",
                        caption.text
                    );
                }
            }
        }
    }

    #[test]
    fn generation_is_deterministic_for_a_seed() {
        let a = generate_robot_samples(21, Split::Test, 30);
        let b = generate_robot_samples(21, Split::Test, 30);
        assert_eq!(a, b);
        assert_eq!(
            a.iter().map(|s| &s.velocities).collect::<Vec<_>>(),
            b.iter().map(|s| &s.velocities).collect::<Vec<_>>()
        );
        assert_ne!(a, generate_robot_samples(22, Split::Test, 30));
    }
}
