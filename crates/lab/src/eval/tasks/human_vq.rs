//! The human VQ-VAE on its own: every motion of the split encoded and decoded, joint positions
//! recovered from the real and the reconstructed features; the mean position error of each
//! joint (as recovered, so the root trajectory's drift counts, and relative to the pelvis),
//! for each wave how far above its shoulder the waving wrist gets in both (what a gesture
//! needs of the tokenizer before the GPT can produce it), and for each turn around how far the
//! body turns in both (the heading is the integral of a decoded yaw rate, whose errors add up).

use motionglot_core::motion::human::{
    recover_from_ric, Pose, FEATURE_DIM, JOINT_COUNT, JOINT_NAMES,
};
use motionglot_core::motion::vec3::{norm, sub};

use crate::data::{Action, HumanSample, Side};
use crate::eval::classifier::net_turn;
use crate::eval::data::spread_indices;
use crate::eval::report::{HumanVqReport, JointError, TurnAmounts, WaveHeights};
use crate::eval::{Context, EvalData};

/// Joint indices of the shoulders and wrists (SMPL order), left then right.
const SHOULDERS: [usize; 2] = [16, 17];
const WRISTS: [usize; 2] = [20, 21];

pub(in crate::eval) fn human_vq(cx: &Context, data: &EvalData) -> HumanVqReport {
    let indices = spread_indices(data.human.len(), cx.options.limit);
    cx.note(&format!(
        "human VQ-VAE reconstruction: {} motions",
        indices.len()
    ));
    let (mut sums, mut relative) = ([0f64; JOINT_COUNT], [0f64; JOINT_COUNT]);
    let (mut real_speed, mut recon_speed) = ([0f64; JOINT_COUNT], [0f64; JOINT_COUNT]);
    let mut steps = 0usize;
    let (mut frames, mut failed) = (0usize, 0usize);
    let (mut waves, mut turns) = (Vec::new(), Vec::new());
    for &i in &indices {
        let sample = &data.human[i];
        let Some((real, recon)) = reconstruct(cx, sample) else {
            failed += 1;
            continue;
        };
        for (a, b) in real.iter().zip(&recon) {
            for joint in 0..JOINT_COUNT {
                sums[joint] += f64::from(norm(sub(a[joint], b[joint])));
                let (ra, rb) = (sub(a[joint], a[0]), sub(b[joint], b[0]));
                relative[joint] += f64::from(norm(sub(ra, rb)));
            }
        }
        frames += real.len().min(recon.len());
        steps += real.len().saturating_sub(1);
        add_pose_speeds(&real, &mut real_speed);
        add_pose_speeds(&recon, &mut recon_speed);
        waves.extend(wave_heights(sample, &real, &recon));
        turns.extend(turns_around(sample, &real, &recon));
    }
    let mm = |sum: f64, count: usize| (count > 0).then(|| 1000.0 * sum / count as f64);
    let fps = f64::from(motionglot_core::motion::human::FPS);
    let speed = |sum: f64| (steps > 0).then(|| sum * fps / steps as f64);
    let per_joint = (0..JOINT_COUNT)
        .map(|j| JointError {
            joint: JOINT_NAMES[j].to_owned(),
            mean_error_mm: mm(sums[j], frames),
            root_relative_error_mm: mm(relative[j], frames),
            real_speed_m_s: speed(real_speed[j]),
            reconstructed_speed_m_s: speed(recon_speed[j]),
        })
        .collect::<Vec<_>>();
    let mean_error_mm = mm(sums.iter().sum(), frames * JOINT_COUNT);
    let root_relative_error_mm = mm(relative.iter().sum(), frames * (JOINT_COUNT - 1));
    HumanVqReport {
        motions: indices.len(),
        failed,
        frames,
        mean_error_mm,
        root_relative_error_mm,
        per_joint,
        waves: summarise_waves(&waves),
        turns: summarise_turns(&turns),
    }
}

/// Adds each joint's frame-to-frame displacement relative to the pelvis (m): summed over a
/// clip and divided by its steps, the pose's speed, which a decoder that jitters inflates.
fn add_pose_speeds(poses: &[Pose], sums: &mut [f64; JOINT_COUNT]) {
    for pair in poses.windows(2) {
        for (joint, sum) in sums.iter_mut().enumerate() {
            let before = sub(pair[0][joint], pair[0][0]);
            let after = sub(pair[1][joint], pair[1][0]);
            *sum += f64::from(norm(sub(after, before)));
        }
    }
}

/// Joints recovered from the sample's features and from their VQ-VAE reconstruction, cut to
/// the same length.
fn reconstruct(cx: &Context, sample: &HumanSample) -> Option<(Vec<Pose>, Vec<Pose>)> {
    let decoded = through_tokenizer(cx, &sample.features)?;
    let mut real = recover_from_ric(&sample.features).ok()?;
    let mut recon = recover_from_ric(&decoded).ok()?;
    let n = real.len().min(recon.len());
    real.truncate(n);
    recon.truncate(n);
    Some((real, recon))
}

/// 263-d features encoded to the bundle's human codes and decoded again.
pub(in crate::eval) fn through_tokenizer(cx: &Context, features: &[f32]) -> Option<Vec<f32>> {
    let tokenizer = &cx.bundle.human;
    let frames = features.len() / FEATURE_DIM;
    let device = candle_core::Device::Cpu;
    let features =
        candle_core::Tensor::from_slice(features, (frames, FEATURE_DIM), &device).ok()?;
    let codes = tokenizer.encode(&features).ok()?;
    tokenizer
        .decode(&codes)
        .ok()?
        .flatten_all()
        .ok()?
        .to_vec1()
        .ok()
}

/// For each wave of `sample`: the highest the waving wrist gets above its shoulder (m, y up)
/// during the wave, in the real and in the reconstructed motion.
fn wave_heights(sample: &HumanSample, real: &[Pose], recon: &[Pose]) -> Vec<(f32, f32)> {
    sample
        .actions
        .iter()
        .zip(&sample.segments)
        .filter_map(|(action, span)| {
            let Action::Wave { side } = action else {
                return None;
            };
            let arm = match side {
                Side::Left => 0,
                Side::Right => 1,
            };
            let peak = |poses: &[Pose]| {
                poses
                    .get(span.start..span.end.min(poses.len()))?
                    .iter()
                    .map(|p| p[WRISTS[arm]][1] - p[SHOULDERS[arm]][1])
                    .reduce(f32::max)
            };
            Some((peak(real)?, peak(recon)?))
        })
        .collect()
}

/// For each turn around of `sample`: the net turn (rad) over its frames in the real and in the
/// reconstructed motion.
fn turns_around(sample: &HumanSample, real: &[Pose], recon: &[Pose]) -> Vec<(f32, f32)> {
    sample
        .actions
        .iter()
        .zip(&sample.segments)
        .filter(|(action, _)| matches!(action, Action::TurnAround { .. }))
        .filter_map(|(_, span)| {
            let turn = |poses: &[Pose]| {
                let frames = poses.get(span.start..span.end.min(poses.len()))?;
                (frames.len() > 1).then(|| net_turn(frames))
            };
            Some((turn(real)?, turn(recon)?))
        })
        .collect()
}

/// The mean of `value` over the (real, reconstructed) pairs; None for none.
fn mean_of(pairs: &[(f32, f32)], value: fn(&(f32, f32)) -> f32) -> Option<f64> {
    let n = pairs.len();
    (n > 0).then(|| pairs.iter().map(|p| f64::from(value(p))).sum::<f64>() / n as f64)
}

/// The % of the pairs that pass `test`; None for none.
fn share_of(pairs: &[(f32, f32)], test: fn(&(f32, f32)) -> bool) -> Option<f64> {
    let n = pairs.len();
    (n > 0).then(|| 100.0 * pairs.iter().filter(|p| test(p)).count() as f64 / n as f64)
}

fn summarise_turns(turns: &[(f32, f32)]) -> TurnAmounts {
    TurnAmounts {
        turns: turns.len(),
        real_mean_rad: mean_of(turns, |t| t.0.abs()),
        reconstructed_mean_error_rad: mean_of(turns, |t| (t.1 - t.0).abs()),
        reconstructed_within_a_third: share_of(turns, |t| (t.1 - t.0).abs() <= t.0.abs() / 3.0),
    }
}

fn summarise_waves(waves: &[(f32, f32)]) -> WaveHeights {
    WaveHeights {
        waves: waves.len(),
        real_peak_above_shoulder_m: mean_of(waves, |w| w.0),
        reconstructed_peak_above_shoulder_m: mean_of(waves, |w| w.1),
        real_above_shoulder: share_of(waves, |w| w.0 > 0.0),
        reconstructed_above_shoulder: share_of(waves, |w| w.1 > 0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_speeds_leave_out_the_root_and_add_each_step() {
        let pose = |pelvis: f32, wrist: f32| {
            let mut p: Pose = [[pelvis, 0.0, 0.0]; JOINT_COUNT];
            p[WRISTS[1]] = [pelvis + wrist, 1.0, 0.0];
            p
        };
        // The body walks 1 m a frame; the wrist moves 0.1 then 0.3 m relative to it.
        let poses = [pose(0.0, 0.0), pose(1.0, 0.1), pose(2.0, 0.4)];
        let mut sums = [0f64; JOINT_COUNT];
        add_pose_speeds(&poses, &mut sums);
        assert!((sums[WRISTS[1]] - 0.4).abs() < 1e-6);
        assert_eq!(sums[0], 0.0);
        assert!(sums[SHOULDERS[0]].abs() < 1e-6);
    }

    #[test]
    fn wave_summary_counts_peaks_above_the_shoulder() {
        let summary = summarise_waves(&[(0.3, 0.1), (0.2, -0.1)]);
        assert_eq!(summary.waves, 2);
        assert!((summary.real_peak_above_shoulder_m.unwrap() - 0.25).abs() < 1e-6);
        assert!(summary.reconstructed_peak_above_shoulder_m.unwrap().abs() < 1e-6);
        assert_eq!(summary.real_above_shoulder, Some(100.0));
        assert_eq!(summary.reconstructed_above_shoulder, Some(50.0));
        assert_eq!(summarise_waves(&[]).real_above_shoulder, None);
    }

    #[test]
    fn turn_summary_compares_the_reconstructed_turn_with_the_real_one() {
        let pi = std::f32::consts::PI;
        let summary = summarise_turns(&[(pi, 0.5 * pi), (-pi, -0.9 * pi)]);
        assert_eq!(summary.turns, 2);
        assert!((summary.real_mean_rad.unwrap() - f64::from(pi)).abs() < 1e-5);
        let error = summary.reconstructed_mean_error_rad.unwrap();
        assert!((error - 0.3 * f64::from(pi)).abs() < 1e-5, "{error}");
        assert_eq!(summary.reconstructed_within_a_third, Some(50.0));
        assert_eq!(summarise_turns(&[]).reconstructed_within_a_third, None);
    }
}
