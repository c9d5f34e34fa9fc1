//! The action classifier the human-motion metrics use in place of HumanML3D's pretrained
//! evaluator: summary features of recovered joint positions, then a small MLP trained on the
//! train split only. Its accuracy on generated motions measures whether they perform the
//! prompted action; its penultimate activations are the motion features of FID, Diversity
//! and MMod.
//!
//! # Input features ([`joint_features`], [`FEATURE_DIM`] values)
//!
//! Per frame, the facing direction is HumanML3D's: `up × ((r_hip - l_hip) + (r_shoulder -
//! l_shoulder))` in the ground plane; joint positions are expressed relative to the pelvis
//! in that facing frame (sideways, height above the ground, forward), joint speeds are
//! frame-to-frame displacement norms × fps, the root velocity is measured in the previous
//! frame's facing frame and the yaw rate is the unwrapped facing change × fps. For the whole
//! clip, its first half and its second half (the halves give compositions an order): the
//! mean and standard deviation of the 66 local joint coordinates, the mean of the 22 joint
//! speeds, the mean root velocity (sideways, forward), the mean yaw rate and the mean
//! absolute yaw rate. Then for the whole clip: duration (s), net root displacement in the
//! first frame's facing frame (sideways, forward), net turn (rad) and the lowest and highest
//! pelvis height. Non-finite values become 0 and magnitudes are capped at 1e4.
//!
//! # Model
//!
//! Standardised input (train mean and spread, the spread floored at 0.01, at 0.25 for the net
//! root displacement) → [`ClassifierConfig::hidden`] ReLU →
//! [`ClassifierConfig::embedding`] ReLU (the features) → 14 action logits, trained full-batch
//! with AdamW on a softmax cross-entropy whose target spreads its mass evenly over the
//! sample's actions (a two-action composition is half one, half the other). Weights start
//! from a seeded generator, so training is reproducible.
//!
//! # Accuracy rule
//!
//! A motion labelled with `m` distinct actions (1, or 2 for a composition) is classified
//! correctly when the classifier's `m` highest-scoring actions are exactly those actions, in
//! any order ([`set_match`]).

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::data::ActionKind;
use motionglot_core::motion::human::Pose;

/// Number of action classes.
pub const CLASS_COUNT: usize = ActionKind::ALL.len();

/// Values per segment summary and in all of [`joint_features`].
const SEGMENT_DIM: usize = 66 + 66 + 22 + 2 + 1 + 1;
const GLOBAL_DIM: usize = 6;
pub const FEATURE_DIM: usize = 3 * SEGMENT_DIM + GLOBAL_DIM;

const PELVIS: usize = 0;
const LEFT_HIP: usize = 1;
const RIGHT_HIP: usize = 2;
const LEFT_SHOULDER: usize = 16;
const RIGHT_SHOULDER: usize = 17;
const CAP: f32 = 1e4;
/// Least spread a feature is standardised by. The synthetic skeleton is rigid, so some
/// features (spine offsets, standing pelvis height) barely vary in training (spread ~1e-6);
/// dividing by that turned a generated motion's millimetre deviations into z-scores of
/// thousands and swamped every other feature. The features are in metres, seconds and
/// radians, and a hundredth of those is finer than anything that tells actions apart.
const SPREAD_FLOOR: f32 = 0.01;
/// Least spread of the clip's net root displacement (m). The synthetic motions never move
/// sideways on purpose, so the train spread of the sideways displacement is ~0 and the
/// general floor made a decimetre of drift a ten-sigma outlier: real test motions passed
/// through the VQ-VAE, whose root paths and poses match the originals within centimetres,
/// were read as other actions 40 % of the time. Actions that move differ by half a metre or
/// more (one jump forward), so a quarter metre of drift tells none apart.
const DISPLACEMENT_SPREAD_FLOOR: f32 = 0.25;
/// Index in [`joint_features`] of the net root displacement (sideways, forward).
const DISPLACEMENT: std::ops::Range<usize> = 3 * SEGMENT_DIM + 1..3 * SEGMENT_DIM + 3;

fn spread_floor(feature: usize) -> f32 {
    if DISPLACEMENT.contains(&feature) {
        DISPLACEMENT_SPREAD_FLOOR
    } else {
        SPREAD_FLOOR
    }
}

/// The class index of an action kind (its position in [`ActionKind::ALL`]).
pub fn class_index(kind: ActionKind) -> usize {
    ActionKind::ALL
        .iter()
        .position(|k| *k == kind)
        .unwrap_or_default()
}

pub fn class_label(index: usize) -> &'static str {
    ActionKind::ALL.get(index).map_or("unknown", |k| k.label())
}

/// Per-frame quantities of a clip.
struct Frames {
    /// Local joint coordinates, 66 per frame.
    local: Vec<[f32; 66]>,
    /// Joint speeds, 22 per frame.
    speed: Vec<[f32; 22]>,
    /// Root velocity (sideways, forward) and yaw rate.
    root: Vec<[f32; 3]>,
    yaw: Vec<f32>,
}

fn facing(pose: &Pose, previous: (f32, f32)) -> (f32, f32) {
    let across_x =
        pose[RIGHT_HIP][0] - pose[LEFT_HIP][0] + pose[RIGHT_SHOULDER][0] - pose[LEFT_SHOULDER][0];
    let across_z =
        pose[RIGHT_HIP][2] - pose[LEFT_HIP][2] + pose[RIGHT_SHOULDER][2] - pose[LEFT_SHOULDER][2];
    // up x across, in the ground plane (x, z).
    let (fx, fz) = (across_z, -across_x);
    let norm = fx.hypot(fz);
    if norm.is_finite() && norm > 1e-6 {
        (fx / norm, fz / norm)
    } else {
        previous
    }
}

/// (sideways, forward) components of a ground-plane vector in a facing frame.
fn to_local((dx, dz): (f32, f32), (fx, fz): (f32, f32)) -> (f32, f32) {
    (dx * fz - dz * fx, dx * fx + dz * fz)
}

fn facings(joints: &[Pose]) -> Vec<(f32, f32)> {
    let mut facings = Vec::with_capacity(joints.len());
    let mut previous = (0.0, 1.0);
    for pose in joints {
        previous = facing(pose, previous);
        facings.push(previous);
    }
    facings
}

/// The facing angle of each frame (rad), unwrapped so that a whole turn reads as 2π.
fn unwrapped_yaw(facings: &[(f32, f32)]) -> Vec<f32> {
    let mut yaw: Vec<f32> = Vec::with_capacity(facings.len());
    for &(fx, fz) in facings {
        let raw = fx.atan2(fz);
        let value = match yaw.last() {
            None => raw,
            Some(&last) => {
                let delta = (raw - last + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU)
                    - std::f32::consts::PI;
                last + delta
            }
        };
        yaw.push(value);
    }
    yaw
}

/// How far the body turns from the first frame to the last (rad, signed; 0 for fewer than two
/// frames).
pub fn net_turn(joints: &[Pose]) -> f32 {
    let yaw = unwrapped_yaw(&facings(joints));
    match (yaw.first(), yaw.last()) {
        (Some(first), Some(last)) => last - first,
        _ => 0.0,
    }
}

fn per_frame(joints: &[Pose], fps: f32) -> Frames {
    let facings = facings(joints);
    let yaw = unwrapped_yaw(&facings);
    let mut local = Vec::with_capacity(joints.len());
    let mut speed = Vec::with_capacity(joints.len());
    let mut root = Vec::with_capacity(joints.len());
    for (t, pose) in joints.iter().enumerate() {
        let f = facings[t];
        let origin = pose[PELVIS];
        let mut coords = [0.0f32; 66];
        for (j, joint) in pose.iter().enumerate() {
            let (side, forward) = to_local((joint[0] - origin[0], joint[2] - origin[2]), f);
            coords[3 * j] = side;
            coords[3 * j + 1] = joint[1];
            coords[3 * j + 2] = forward;
        }
        local.push(coords);
        // Frame 0 takes the velocities of frame 1.
        let (a, b) = if t == 0 {
            (0, 1.min(joints.len() - 1))
        } else {
            (t - 1, t)
        };
        let mut speeds = [0.0f32; 22];
        for (j, s) in speeds.iter_mut().enumerate() {
            let d: f32 = (0..3)
                .map(|k| (joints[b][j][k] - joints[a][j][k]).powi(2))
                .sum::<f32>()
                .sqrt();
            *s = d * fps;
        }
        speed.push(speeds);
        let (pa, pb) = (joints[a][PELVIS], joints[b][PELVIS]);
        let (side, forward) = to_local((pb[0] - pa[0], pb[2] - pa[2]), facings[a]);
        root.push([side * fps, forward * fps, (yaw[b] - yaw[a]) * fps]);
    }
    Frames {
        local,
        speed,
        root,
        yaw,
    }
}

fn mean_std(values: impl Iterator<Item = f32> + Clone) -> (f32, f32) {
    let n = values.clone().count().max(1) as f32;
    let mean = values.clone().sum::<f32>() / n;
    let var = values.map(|x| (x - mean).powi(2)).sum::<f32>() / n;
    (mean, var.sqrt())
}

fn segment_summary(frames: &Frames, range: std::ops::Range<usize>, out: &mut Vec<f32>) {
    let local = &frames.local[range.clone()];
    let (mut means, mut stds) = (Vec::with_capacity(66), Vec::with_capacity(66));
    for k in 0..66 {
        let (m, s) = mean_std(local.iter().map(|f| f[k]));
        means.push(m);
        stds.push(s);
    }
    out.extend(means);
    out.extend(stds);
    let speed = &frames.speed[range.clone()];
    for j in 0..22 {
        out.push(mean_std(speed.iter().map(|f| f[j])).0);
    }
    let root = &frames.root[range];
    out.push(mean_std(root.iter().map(|r| r[0])).0);
    out.push(mean_std(root.iter().map(|r| r[1])).0);
    out.push(mean_std(root.iter().map(|r| r[2])).0);
    out.push(mean_std(root.iter().map(|r| r[2].abs())).0);
}

/// The [`FEATURE_DIM`] summary features of a clip of joint positions (see the module
/// documentation); zeros for an empty clip.
pub fn joint_features(joints: &[Pose], fps: f32) -> Vec<f32> {
    let t = joints.len();
    if t == 0 {
        return vec![0.0; FEATURE_DIM];
    }
    let fps = if fps.is_finite() && fps > 0.0 {
        fps
    } else {
        motionglot_core::motion::human::FPS
    };
    let frames = per_frame(joints, fps);
    let mut out = Vec::with_capacity(FEATURE_DIM);
    let half = t / 2;
    let halves = if half == 0 {
        [0..t, 0..t]
    } else {
        [0..half, half..t]
    };
    segment_summary(&frames, 0..t, &mut out);
    for range in halves {
        segment_summary(&frames, range, &mut out);
    }
    let (first, last) = (joints[0][PELVIS], joints[t - 1][PELVIS]);
    let start_facing = facing(&joints[0], (0.0, 1.0));
    let (side, forward) = to_local((last[0] - first[0], last[2] - first[2]), start_facing);
    let heights = joints.iter().map(|p| p[PELVIS][1]);
    out.extend([
        t as f32 / fps,
        side,
        forward,
        frames.yaw[t - 1] - frames.yaw[0],
        heights.clone().fold(f32::INFINITY, f32::min),
        heights.fold(f32::NEG_INFINITY, f32::max),
    ]);
    out.iter()
        .map(|x| {
            if x.is_finite() {
                x.clamp(-CAP, CAP)
            } else {
                0.0
            }
        })
        .collect()
}

/// Whether the `labels.len()` highest scores are exactly the (distinct) labels.
pub fn set_match(scores: &[f32], labels: &[usize]) -> bool {
    let mut wanted: Vec<usize> = labels.to_vec();
    wanted.sort_unstable();
    wanted.dedup();
    if wanted.is_empty() || wanted.len() > scores.len() {
        return false;
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    let mut top: Vec<usize> = order[..wanted.len()].to_vec();
    top.sort_unstable();
    top == wanted
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassifierConfig {
    pub hidden: usize,
    pub embedding: usize,
    pub epochs: usize,
    pub learning_rate: f64,
    pub weight_decay: f64,
    pub seed: u64,
}

impl Default for ClassifierConfig {
    fn default() -> Self {
        Self {
            hidden: 128,
            embedding: 32,
            epochs: 300,
            learning_rate: 3e-3,
            weight_decay: 1e-4,
            seed: 0,
        }
    }
}

/// One training motion: its [`joint_features`] and action classes.
#[derive(Debug, Clone, PartialEq)]
pub struct Example {
    pub features: Vec<f32>,
    pub labels: Vec<usize>,
}

#[derive(Debug, thiserror::Error)]
pub enum ClassifierError {
    #[error("the action classifier needs training examples")]
    NoExamples,
    #[error("feature vector {index} has {len} values, expected {expected}")]
    Dimension {
        index: usize,
        len: usize,
        expected: usize,
    },
    #[error("training example {0} has no valid action label")]
    Label(usize),
    #[error("action classifier: {0}")]
    Candle(#[from] candle_core::Error),
}

/// What the classifier says about one motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Classified {
    /// One logit per class ([`ActionKind::ALL`] order).
    pub scores: Vec<f32>,
    /// The penultimate activations: the motion's feature vector.
    pub embedding: Vec<f64>,
}

pub struct ActionClassifier {
    mean: Vec<f32>,
    std: Vec<f32>,
    layers: Vec<(Tensor, Tensor)>,
    device: Device,
    /// Share of the training examples the trained classifier gets right ([`set_match`]).
    pub train_accuracy: f64,
    pub train_examples: usize,
}

fn uniform_tensor(
    rng: &mut ChaCha8Rng,
    rows: usize,
    cols: usize,
    bound: f32,
    device: &Device,
) -> candle_core::Result<Tensor> {
    let values: Vec<f32> = (0..rows * cols)
        .map(|_| rng.random_range(-bound..bound))
        .collect();
    Tensor::from_vec(values, (rows, cols), device)
}

impl ActionClassifier {
    /// Trains on `examples` (see the module documentation).
    pub fn train(examples: &[Example], config: &ClassifierConfig) -> Result<Self, ClassifierError> {
        let device = Device::Cpu;
        if examples.is_empty() {
            return Err(ClassifierError::NoExamples);
        }
        check_dims(examples.iter().map(|e| e.features.as_slice()))?;
        let n = examples.len();
        let mut targets = vec![0.0f32; n * CLASS_COUNT];
        for (i, e) in examples.iter().enumerate() {
            let mut labels: Vec<usize> = e
                .labels
                .iter()
                .copied()
                .filter(|&l| l < CLASS_COUNT)
                .collect();
            labels.sort_unstable();
            labels.dedup();
            if labels.is_empty() {
                return Err(ClassifierError::Label(i));
            }
            for &l in &labels {
                targets[i * CLASS_COUNT + l] = 1.0 / labels.len() as f32;
            }
        }
        let (mean, std) = fit_scaler(examples);
        let mut classifier = Self {
            mean,
            std,
            layers: Vec::new(),
            device: device.clone(),
            train_accuracy: 0.0,
            train_examples: n,
        };
        let x = classifier.input(examples.iter().map(|e| e.features.as_slice()))?;
        let t = Tensor::from_vec(targets, (n, CLASS_COUNT), &device)?;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let hidden = config.hidden.max(1);
        let embedding = config.embedding.max(1);
        let sizes = [
            (FEATURE_DIM, hidden),
            (hidden, embedding),
            (embedding, CLASS_COUNT),
        ];
        let mut vars = Vec::with_capacity(6);
        for (fan_in, fan_out) in sizes {
            let bound = 1.0 / (fan_in as f32).sqrt();
            let w = Var::from_tensor(&uniform_tensor(&mut rng, fan_in, fan_out, bound, &device)?)?;
            let b = Var::from_tensor(&uniform_tensor(&mut rng, 1, fan_out, bound, &device)?)?;
            vars.push((w, b));
        }
        let params = ParamsAdamW {
            lr: config.learning_rate,
            weight_decay: config.weight_decay,
            ..ParamsAdamW::default()
        };
        let all: Vec<Var> = vars
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect();
        let mut optimizer = AdamW::new(all, params)?;
        for _ in 0..config.epochs {
            let layers: Vec<(Tensor, Tensor)> = vars
                .iter()
                .map(|(w, b)| (w.as_tensor().clone(), b.as_tensor().clone()))
                .collect();
            let (logits, _) = forward(&layers, &x)?;
            let log_p = candle_nn::ops::log_softmax(&logits, 1)?;
            let loss = (log_p * &t)?.sum(1)?.mean(0)?.neg()?;
            optimizer.backward_step(&loss)?;
        }
        classifier.layers = vars
            .iter()
            .map(|(w, b)| (w.as_tensor().detach(), b.as_tensor().detach()))
            .collect();
        let outputs = classifier.classify(examples.iter().map(|e| e.features.as_slice()))?;
        let correct = outputs
            .iter()
            .zip(examples)
            .filter(|(o, e)| set_match(&o.scores, &e.labels))
            .count();
        classifier.train_accuracy = correct as f64 / n as f64;
        Ok(classifier)
    }

    fn input<'a>(
        &self,
        features: impl Iterator<Item = &'a [f32]>,
    ) -> Result<Tensor, ClassifierError> {
        let mut flat = Vec::new();
        let mut rows = 0;
        for f in features {
            rows += 1;
            flat.extend(
                f.iter()
                    .zip(self.mean.iter().zip(&self.std))
                    .map(|(x, (m, s))| (x - m) / s),
            );
        }
        Ok(Tensor::from_vec(flat, (rows, FEATURE_DIM), &self.device)?)
    }

    /// Scores and feature vectors of motions given by their [`joint_features`].
    pub fn classify<'a>(
        &self,
        features: impl Iterator<Item = &'a [f32]> + Clone,
    ) -> Result<Vec<Classified>, ClassifierError> {
        check_dims(features.clone())?;
        if features.clone().next().is_none() {
            return Ok(Vec::new());
        }
        let x = self.input(features)?;
        let (logits, embedding) = forward(&self.layers, &x)?;
        let scores = logits.to_dtype(DType::F32)?.to_vec2::<f32>()?;
        let embedding = embedding.to_dtype(DType::F64)?.to_vec2::<f64>()?;
        Ok(scores
            .into_iter()
            .zip(embedding)
            .map(|(scores, embedding)| Classified { scores, embedding })
            .collect())
    }
}

fn check_dims<'a>(features: impl Iterator<Item = &'a [f32]>) -> Result<(), ClassifierError> {
    for (index, f) in features.enumerate() {
        if f.len() != FEATURE_DIM {
            return Err(ClassifierError::Dimension {
                index,
                len: f.len(),
                expected: FEATURE_DIM,
            });
        }
    }
    Ok(())
}

fn fit_scaler(examples: &[Example]) -> (Vec<f32>, Vec<f32>) {
    let n = examples.len() as f64;
    let mut mean = vec![0.0f64; FEATURE_DIM];
    for e in examples {
        for (m, x) in mean.iter_mut().zip(&e.features) {
            *m += f64::from(*x) / n;
        }
    }
    let mut var = vec![0.0f64; FEATURE_DIM];
    for e in examples {
        for ((v, x), m) in var.iter_mut().zip(&e.features).zip(&mean) {
            *v += (f64::from(*x) - m).powi(2) / n;
        }
    }
    let std = var
        .iter()
        .enumerate()
        .map(|(k, v)| (v.sqrt() as f32).max(spread_floor(k)))
        .collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

/// Logits and penultimate activations.
fn forward(layers: &[(Tensor, Tensor)], x: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
    let mut h = x.clone();
    let mut penultimate = x.clone();
    for (i, (w, b)) in layers.iter().enumerate() {
        h = h.matmul(w)?.broadcast_add(b)?;
        if i + 1 < layers.len() {
            h = h.relu()?;
            penultimate = h.clone();
        }
    }
    Ok((h, penultimate))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{generate_human_samples, Split};
    use motionglot_core::motion::human::recover_from_ric;

    #[test]
    fn set_match_takes_the_top_m_classes() {
        let scores = [0.1, 3.0, 2.0, -1.0];
        assert!(set_match(&scores, &[1]));
        assert!(!set_match(&scores, &[2]));
        assert!(set_match(&scores, &[2, 1]));
        assert!(set_match(&scores, &[1, 2, 1]));
        assert!(!set_match(&scores, &[1, 0]));
        assert!(!set_match(&scores, &[]));
    }

    #[test]
    fn features_have_a_fixed_size_and_survive_bad_input() {
        assert_eq!(joint_features(&[], 20.0), vec![0.0; FEATURE_DIM]);
        let pose: Pose = [[0.0; 3]; 22];
        assert_eq!(joint_features(&[pose], 20.0).len(), FEATURE_DIM);
        let mut bad = pose;
        bad[3] = [f32::NAN, f32::INFINITY, 1e30];
        let f = joint_features(&[bad, pose], 20.0);
        assert!(f.iter().all(|x| x.is_finite() && x.abs() <= CAP));
    }

    #[test]
    fn a_feature_constant_in_training_does_not_swamp_the_input() {
        let example = |shift: f32, label: usize| Example {
            features: (0..FEATURE_DIM)
                .map(|k| {
                    if k == 0 {
                        0.93
                    } else {
                        shift + k as f32 * 1e-3
                    }
                })
                .collect(),
            labels: vec![label],
        };
        let (mean, std) = fit_scaler(&[example(0.0, 0), example(1.0, 1)]);
        assert_eq!(std[0], SPREAD_FLOOR);
        // A 1 mm deviation from the constant is a tenth of the floor, not a z-score of 1000.
        let z = (0.931 - mean[0]) / std[0];
        assert!((z - 0.1).abs() < 1e-3, "{z}");
        assert!((std[1] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn a_clip_drifting_sideways_keeps_its_net_displacement_floor() {
        // Train motions that never move sideways: the sideways displacement's spread is 0.
        let example = |shift: f32| Example {
            features: (0..FEATURE_DIM).map(|k| shift * k as f32).collect(),
            labels: vec![0],
        };
        let mut still = example(0.0);
        still.features[DISPLACEMENT.start] = 0.0;
        let (_, std) = fit_scaler(&[still, example(1e-5)]);
        assert_eq!(std[DISPLACEMENT.start], DISPLACEMENT_SPREAD_FLOOR);
        assert_eq!(std[DISPLACEMENT.end - 1], DISPLACEMENT_SPREAD_FLOOR);
        assert_eq!(std[DISPLACEMENT.start - 1], SPREAD_FLOOR);
        // The sideways displacement is the second value after the three segment summaries.
        let pose: Pose = [[0.0; 3]; 22];
        let mut moved = pose;
        for joint in &mut moved {
            joint[0] = 0.3;
        }
        let f = joint_features(&[pose, moved], 20.0);
        assert!(
            (f[DISPLACEMENT.start].abs() - 0.3).abs() < 1e-6,
            "{:?}",
            &f[DISPLACEMENT]
        );
    }

    #[test]
    fn the_classifier_learns_synthetic_actions() {
        let examples = |split, count| -> Vec<Example> {
            generate_human_samples(3, split, count)
                .unwrap()
                .iter()
                .map(|s| Example {
                    features: joint_features(&recover_from_ric(&s.features).unwrap(), 20.0),
                    labels: s.actions.iter().map(|a| class_index(a.kind())).collect(),
                })
                .collect()
        };
        let train = examples(Split::Train, 120);
        let config = ClassifierConfig {
            epochs: 150,
            ..ClassifierConfig::default()
        };
        let classifier = ActionClassifier::train(&train, &config).unwrap();
        assert!(
            classifier.train_accuracy > 0.9,
            "{}",
            classifier.train_accuracy
        );
        let again = ActionClassifier::train(&train, &config).unwrap();
        assert_eq!(again.train_accuracy, classifier.train_accuracy);
        let val = examples(Split::Val, 30);
        let out = classifier
            .classify(val.iter().map(|e| e.features.as_slice()))
            .unwrap();
        assert_eq!(out[0].embedding.len(), config.embedding);
        let correct = out
            .iter()
            .zip(&val)
            .filter(|(o, e)| set_match(&o.scores, &e.labels))
            .count();
        // Far above chance (1/14 for single actions, less for pairs).
        assert!(correct * 3 >= val.len(), "{correct}/{}", val.len());
        let short = [0.0f32; 3];
        assert!(classifier.classify(std::iter::once(&short[..])).is_err());
        assert!(ActionClassifier::train(&[], &config).is_err());
    }
}
