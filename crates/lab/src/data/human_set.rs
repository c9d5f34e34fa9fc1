//! The human set: single actions and two-action compositions, converted to HumanML3D
//! features, each with several captions.

use serde::{Deserialize, Serialize};

use motionglot_core::motion::human::{joints_to_features, Pose, Skeleton, FEATURE_DIM, FPS};

use super::body::{pose, spine_share, BodyFrame, Root};
use super::human_actions::{perform, sample_action, Action, ActionKind};
use super::human_text::{held_out_templates, plan_caption, render_caption};
use super::rng::{below, chance, pick, sample_rng, uniform, SampleRng, Stream};
use super::splits::{is_held_out_pair, test_holds_combination, Split, HELD_OUT_HUMAN_PAIRS};
use super::text::Slot;
use super::{Caption, DataError, FrameSpan, CAPTIONS_PER_SAMPLE};

/// HumanML3D's clip lengths in feature frames (2 .. 9.8 s), whole motion tokens of 4 frames.
pub const MIN_HUMAN_FRAMES: usize = 40;
pub const MAX_HUMAN_FRAMES: usize = 196;
const FRAMES_PER_TOKEN: usize = 4;
/// Share of samples that compose two actions.
const COMPOSITION_SHARE: f32 = 0.6;
/// Time kept free for standing before the first action.
const LEAD_IN_S: f32 = 0.3;
const MAX_DRAWS: usize = 16;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HumanSample {
    pub id: String,
    pub split: Split,
    /// One action, or two performed one after the other.
    pub actions: Vec<Action>,
    /// Feature frames of each action (in `actions` order); standing frames before, between
    /// and after belong to none.
    pub segments: Vec<FrameSpan>,
    pub captions: Vec<Caption>,
    /// What makes this sample novel (test only): `composition:<first>><second>`,
    /// `template:<id>`.
    pub held_out: Vec<String>,
    /// Feature frames (one fewer than the joint frames they were computed from).
    pub frames: usize,
    /// `frames * 263` HumanML3D features, row-major; stored in the split's safetensors file.
    #[serde(skip)]
    pub features: Vec<f32>,
}

/// A sample's motion before feature extraction and captioning.
pub(crate) struct Performance {
    pub split: Split,
    pub index: usize,
    pub actions: Vec<Action>,
    pub segments: Vec<FrameSpan>,
    pub joints: Vec<Pose>,
    rng: SampleRng,
}

/// `count` human samples of `split`.
pub fn generate_human_samples(
    seed: u64,
    split: Split,
    count: usize,
) -> Result<Vec<HumanSample>, DataError> {
    (0..count)
        .map(|index| finish(performance(seed, split, index)?))
        .collect()
}

/// Which actions a sample performs, given its split and index.
fn choose_actions(split: Split, index: usize, rng: &mut SampleRng) -> Vec<ActionKind> {
    if split == Split::Test && test_holds_combination(index) {
        let (first, second) = pick(rng, &HELD_OUT_HUMAN_PAIRS);
        return vec![first, second];
    }
    let first = pick(rng, &ActionKind::ALL);
    if !chance(rng, COMPOSITION_SHARE) {
        return vec![first];
    }
    for _ in 0..MAX_DRAWS {
        let second = pick(rng, &ActionKind::ALL);
        if second != first && !is_held_out_pair(first, second) {
            return vec![first, second];
        }
    }
    vec![first]
}

pub(crate) fn performance(seed: u64, split: Split, index: usize) -> Result<Performance, DataError> {
    let mut rng = sample_rng(seed, Stream::Human, split, index);
    let kinds = choose_actions(split, index, &mut rng);
    let Performed {
        actions,
        joints,
        segments,
    } = perform_kinds(&kinds, &mut rng)?;
    Ok(Performance {
        split,
        index,
        actions,
        segments,
        joints,
        rng,
    })
}

/// Joint positions of the given actions performed one after another (see [`compose`]).
pub(crate) fn perform_kinds(
    kinds: &[ActionKind],
    rng: &mut SampleRng,
) -> Result<Performed, DataError> {
    let skeleton = Skeleton::default();
    let (actions, frames, segments) = compose_within_limits(&skeleton, kinds, rng)?;
    let joints = frames.iter().map(|f| pose(&skeleton, f)).collect();
    Ok(Performed {
        actions,
        joints,
        segments,
    })
}

/// Actions performed one after another, as joint positions.
pub(crate) struct Performed {
    pub actions: Vec<Action>,
    pub joints: Vec<Pose>,
    /// Joint frames of each action.
    pub segments: Vec<FrameSpan>,
}

/// Features and captions of a performed sample.
pub(crate) fn finish(performance: Performance) -> Result<HumanSample, DataError> {
    let Performance {
        split,
        index,
        actions,
        segments,
        joints,
        mut rng,
    } = performance;
    let features = joints_to_features(&joints)?;
    let test = split == Split::Test;
    let novel = test && !(test_holds_combination(index) && actions.len() == 2);
    let slot = if test { Slot::Any } else { Slot::Seen };
    let captions: Vec<Caption> = (0..CAPTIONS_PER_SAMPLE)
        .map(|c| {
            let plan = plan_caption(&actions, &mut rng, slot, novel && c == 0);
            render_caption(&actions, &plan)
        })
        .collect();
    Ok(HumanSample {
        id: format!("human-{split}-{index:06}"),
        split,
        held_out: held_out_elements(&actions, &captions),
        segments,
        captions,
        frames: features.len() / FEATURE_DIM,
        features,
        actions,
    })
}

type Composed = (Vec<Action>, Vec<BodyFrame>, Vec<FrameSpan>);

/// Draws parameters and timings until the clip fits HumanML3D's length limit; if a
/// composition never fits, its first action alone does.
fn compose_within_limits(
    skeleton: &Skeleton,
    kinds: &[ActionKind],
    rng: &mut SampleRng,
) -> Result<Composed, DataError> {
    for _ in 0..MAX_DRAWS {
        let actions: Vec<Action> = kinds
            .iter()
            .enumerate()
            .map(|(i, kind)| sample_action(*kind, rng, i + 1 == kinds.len()))
            .collect();
        if let Some(composed) = compose(skeleton, &actions, rng) {
            return Ok(composed);
        }
    }
    let unfit = || {
        DataError::Unfit(
            kinds
                .iter()
                .map(|k| k.label())
                .collect::<Vec<_>>()
                .join(", "),
        )
    };
    let first = kinds.first().copied().ok_or_else(unfit)?;
    let only = sample_action(first, rng, true);
    compose(skeleton, &[only], rng).ok_or_else(unfit)
}

/// The frames of the actions one after another, with standing before and after up to a
/// whole number of tokens; `None` when they run over the length limit.
fn compose(skeleton: &Skeleton, actions: &[Action], rng: &mut SampleRng) -> Option<Composed> {
    let budget = MAX_HUMAN_FRAMES as f32 / FPS - LEAD_IN_S;
    let lead = below(rng, (LEAD_IN_S * FPS) as usize + 1);
    let breath = uniform(rng, 0.0, std::f32::consts::TAU);
    let mut frames = hold(
        &BodyFrame::standing(skeleton, Root::default()),
        lead,
        breath,
    );
    let mut segments = Vec::with_capacity(actions.len());
    let mut root = Root::default();
    let mut remaining = budget;
    for (i, action) in actions.iter().enumerate() {
        let later: f32 = actions[i + 1..].iter().map(Action::min_seconds).sum();
        let clip = perform(action, skeleton, root, remaining - later, rng);
        let last = clip.last().copied()?;
        let start = frames.len();
        frames.extend(clip);
        segments.push(FrameSpan {
            start,
            end: frames.len() - 1,
        });
        remaining = budget - (frames.len() - lead) as f32 / FPS;
        root = last.root();
    }
    let wanted = (frames.len() - 1)
        .max(MIN_HUMAN_FRAMES)
        .next_multiple_of(FRAMES_PER_TOKEN);
    if wanted > MAX_HUMAN_FRAMES {
        return None;
    }
    let last = frames.last().copied()?;
    let phase = breath + frames.len() as f32 / FPS;
    frames.extend(hold(&last, wanted + 1 - frames.len(), phase));
    Some((actions.to_vec(), frames, segments))
}

/// `count` frames of standing still in `frame`'s pose, breathing gently.
fn hold(frame: &BodyFrame, count: usize, phase: f32) -> Vec<BodyFrame> {
    (0..count)
        .map(|i| {
            let t = phase + i as f32 / FPS;
            let mut still = *frame;
            still.spine = frame.spine
                * spine_share(0.015 * (0.25 * std::f32::consts::TAU * t).sin(), 0.0, 0.0);
            still
        })
        .collect()
}

fn held_out_elements(actions: &[Action], captions: &[Caption]) -> Vec<String> {
    let templates = held_out_templates();
    let mut elements = Vec::new();
    if let [first, second] = actions {
        if is_held_out_pair(first.kind(), second.kind()) {
            elements.push(format!(
                "composition:{}>{}",
                first.kind().label(),
                second.kind().label()
            ));
        }
    }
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
    use super::*;
    use motionglot_core::motion::human::{
        canonicalize, recover_from_ric, FOOT_CONTACTS, LEFT_FOOT_JOINTS, RIGHT_FOOT_JOINTS,
        ROOT_HEIGHT,
    };

    /// Enough samples that every action kind shows up several times.
    fn performances(split: Split, count: usize) -> Vec<(Vec<Pose>, HumanSample)> {
        (0..count)
            .map(|index| {
                let p = performance(5, split, index).unwrap();
                let joints = p.joints.clone();
                (joints, finish(p).unwrap())
            })
            .collect()
    }

    fn max_abs_diff(a: &[Pose], b: &[Pose]) -> f32 {
        a.iter()
            .flatten()
            .flatten()
            .zip(b.iter().flatten().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn every_motion_survives_the_feature_round_trip() {
        for split in Split::ALL {
            for (joints, sample) in performances(split, 40) {
                let recovered = recover_from_ric(&sample.features).unwrap();
                let expected = canonicalize(&joints).unwrap();
                let error = max_abs_diff(&recovered, &expected[..joints.len() - 1]);
                assert!(error < 1e-4, "{}: round-trip error {error}", sample.id);
                assert!((MIN_HUMAN_FRAMES..=MAX_HUMAN_FRAMES).contains(&sample.frames));
                assert_eq!(sample.frames % FRAMES_PER_TOKEN, 0);
                assert_eq!(sample.features.len(), sample.frames * FEATURE_DIM);
                let lowest = |joints: &[usize]| {
                    expected
                        .iter()
                        .flat_map(|pose| joints.iter().map(|&j| pose[j][1]))
                        .fold(f32::INFINITY, f32::min)
                };
                let all: Vec<usize> = (0..motionglot_core::motion::human::JOINT_COUNT).collect();
                let feet = [LEFT_FOOT_JOINTS, RIGHT_FOOT_JOINTS].concat();
                assert!(
                    lowest(&all) > lowest(&feet) - 1e-5,
                    "{}: a joint dips below the feet",
                    sample.id
                );
            }
        }
    }

    #[test]
    fn feet_stay_on_the_floor_and_still_in_standing_actions() {
        let mut checked = 0;
        for (joints, sample) in performances(Split::Train, 80) {
            let canonical = canonicalize(&joints).unwrap();
            let rows: Vec<&[f32]> = sample.features.chunks_exact(FEATURE_DIM).collect();
            assert!(
                rows.iter().all(|r| (0.4..1.35).contains(&r[ROOT_HEIGHT])),
                "{}",
                sample.id
            );
            for (action, span) in sample.actions.iter().zip(&sample.segments) {
                if !action.kind().is_standing() {
                    continue;
                }
                let kicking = match action {
                    crate::data::human_actions::Action::Kick { side } => Some(*side),
                    _ => None,
                };
                let feet = [
                    (crate::data::Side::Left, LEFT_FOOT_JOINTS, 0),
                    (crate::data::Side::Right, RIGHT_FOOT_JOINTS, 2),
                ];
                for (side, foot, contact) in feet {
                    if kicking == Some(side) {
                        continue;
                    }
                    for &joint in &foot {
                        let first = canonical[span.start][joint];
                        for pose in &canonical[span.start..span.end] {
                            let p = pose[joint];
                            let drift = (p[0] - first[0]).hypot(p[2] - first[2]);
                            assert!(drift < 1e-3, "{} {action:?}: foot slid {drift}", sample.id);
                            assert!(
                                p[1].abs() < 1e-3,
                                "{} {action:?}: foot at {}",
                                sample.id,
                                p[1]
                            );
                        }
                    }
                    for row in &rows[span.start..span.end.min(rows.len())] {
                        let channels = &row[FOOT_CONTACTS][contact..contact + 2];
                        assert_eq!(channels, [1.0, 1.0], "{}", sample.id);
                    }
                }
                checked += 1;
            }
        }
        assert!(checked > 20, "only {checked} standing actions checked");
    }

    #[test]
    fn locomotion_alternates_foot_contacts() {
        for (_, sample) in performances(Split::Val, 60) {
            for (action, span) in sample.actions.iter().zip(&sample.segments) {
                // Stepping turns move the feet too slowly for HumanML3D's contact threshold.
                if action.kind().is_standing()
                    || matches!(action.kind(), ActionKind::Jump | ActionKind::TurnAround)
                {
                    continue;
                }
                let rows: Vec<&[f32]> = sample.features.chunks_exact(FEATURE_DIM).collect();
                let rows = &rows[span.start..span.end.min(rows.len())];
                for channel in [0, 2] {
                    let down = rows
                        .iter()
                        .filter(|r| r[FOOT_CONTACTS][channel] == 1.0)
                        .count();
                    assert!(down > 0 && down < rows.len(), "{} {action:?}", sample.id);
                }
            }
        }
    }

    #[test]
    fn generation_is_deterministic_for_a_seed() {
        let a = generate_human_samples(3, Split::Test, 6).unwrap();
        assert_eq!(a, generate_human_samples(3, Split::Test, 6).unwrap());
        assert_ne!(a, generate_human_samples(4, Split::Test, 6).unwrap());
    }

    /// A crude joint-space description of a clip, the kind of cue a classifier picks up.
    fn descriptor(features: &[f32]) -> Vec<f32> {
        let rows: Vec<&[f32]> = features.chunks_exact(FEATURE_DIM).collect();
        let n = rows.len() as f32;
        let joint = |r: &[f32], j: usize| -> [f32; 3] {
            let k = 4 + 3 * (j - 1);
            [r[k], r[k + 1], r[k + 2]]
        };
        let max = |f: &dyn Fn(&[f32]) -> f32| rows.iter().map(|r| f(r)).fold(f32::MIN, f32::max);
        let mean = |f: &dyn Fn(&[f32]) -> f32| rows.iter().map(|r| f(r)).sum::<f32>() / n;
        let height = |r: &[f32]| r[ROOT_HEIGHT];
        vec![
            mean(&|r| r[2]) * FPS,
            mean(&|r| r[1].abs()) * FPS,
            2.0 * rows.iter().map(|r| r[0]).sum::<f32>().abs(),
            -max(&|r| -height(r)),
            mean(&height),
            max(&|r| joint(r, 20)[1].max(joint(r, 21)[1])),
            max(&|r| (joint(r, 20)[1] - joint(r, 21)[1]).abs()),
            max(&|r| joint(r, 20)[1].min(joint(r, 21)[1])),
            max(&|r| joint(r, 20)[2].max(joint(r, 21)[2])),
            -max(&|r| -(joint(r, 20)[0] - joint(r, 21)[0]).abs()),
            max(&|r| joint(r, 7)[1].max(joint(r, 8)[1])),
            max(&|r| (joint(r, 7)[1] - joint(r, 8)[1]).abs()),
            max(&|r| joint(r, 12)[2]),
            max(&|r| joint(r, 12)[0].abs()),
            mean(&|r| f32::from(u8::from(r[FOOT_CONTACTS].iter().all(|&c| c == 0.0)))),
            max(&|r| joint(r, 7)[2].max(joint(r, 8)[2])),
        ]
    }

    fn single_action_descriptors(seed: u64, per_kind: usize) -> Vec<(ActionKind, Vec<f32>)> {
        let mut out = Vec::new();
        for (k, kind) in ActionKind::ALL.into_iter().enumerate() {
            for i in 0..per_kind {
                let mut rng = sample_rng(seed, Stream::Human, Split::Train, 1000 * k + i);
                let joints = perform_kinds(&[kind], &mut rng).unwrap().joints;
                out.push((kind, descriptor(&joints_to_features(&joints).unwrap())));
            }
        }
        out
    }

    #[test]
    fn actions_are_distinct_in_joint_space() {
        let train = single_action_descriptors(1, 8);
        let dims = train[0].1.len();
        let stats: Vec<(f32, f32)> = (0..dims)
            .map(|d| {
                let values: Vec<f32> = train.iter().map(|(_, v)| v[d]).collect();
                let mean = values.iter().sum::<f32>() / values.len() as f32;
                let var =
                    values.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / values.len() as f32;
                (mean, var.sqrt().max(1e-3))
            })
            .collect();
        let normalise = |v: &[f32]| -> Vec<f32> {
            v.iter()
                .zip(&stats)
                .map(|(x, (m, s))| (x - m) / s)
                .collect()
        };
        let centroids: Vec<(ActionKind, Vec<f32>)> = ActionKind::ALL
            .iter()
            .map(|kind| {
                let members: Vec<Vec<f32>> = train
                    .iter()
                    .filter(|(k, _)| k == kind)
                    .map(|(_, v)| normalise(v))
                    .collect();
                let centre = (0..dims)
                    .map(|d| members.iter().map(|m| m[d]).sum::<f32>() / members.len() as f32)
                    .collect();
                (*kind, centre)
            })
            .collect();
        let test = single_action_descriptors(2, 5);
        let mut wrong = Vec::new();
        for (kind, v) in &test {
            let v = normalise(v);
            let nearest = centroids
                .iter()
                .map(|(k, c)| {
                    (
                        k,
                        c.iter().zip(&v).map(|(a, b)| (a - b).powi(2)).sum::<f32>(),
                    )
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(k, _)| *k);
            if nearest != Some(*kind) {
                wrong.push((*kind, nearest));
            }
        }
        let accuracy = 1.0 - wrong.len() as f32 / test.len() as f32;
        assert!(
            accuracy >= 0.95,
            "nearest-centroid accuracy {accuracy}: {wrong:?}"
        );
    }
}
