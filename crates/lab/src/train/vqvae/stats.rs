//! Per-channel feature statistics of a training set, the normalisation a bundle ships with.

use super::MotionSet;

/// Feature statistics, `x_norm = (x - mean) / std`.
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Stats {
    /// Per-channel mean and std over every frame of `set`. For 263-d HumanML3D features the
    /// std of the root channels 0..4 and of the foot contacts 259..263 is divided by 5, as in
    /// T2M-GPT's `meta/std.npy`. Constant channels get std 1.
    pub fn compute(set: &MotionSet) -> anyhow::Result<Self> {
        let d = set.dim;
        let mut sum = vec![0f64; d];
        let mut sq = vec![0f64; d];
        let mut n = 0usize;
        for motion in &set.motions {
            for frame in motion.chunks_exact(d) {
                for (c, &v) in frame.iter().enumerate() {
                    sum[c] += f64::from(v);
                    sq[c] += f64::from(v) * f64::from(v);
                }
                n += 1;
            }
        }
        if n == 0 {
            anyhow::bail!("no motion frames to compute feature statistics from");
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
        let mut std: Vec<f32> = sq
            .iter()
            .zip(&mean)
            .map(|(s, m)| {
                let var = (s / n as f64 - m * m).max(0.0);
                let sd = var.sqrt() as f32;
                if sd < 1e-5 {
                    1.0
                } else {
                    sd
                }
            })
            .collect();
        if d == 263 {
            for c in (0..4).chain(259..263) {
                std[c] /= 5.0;
            }
        }
        if mean.iter().any(|m| !m.is_finite()) || std.iter().any(|s| !s.is_finite()) {
            anyhow::bail!("the motion data contains NaN or infinite values");
        }
        Ok(Self {
            mean: mean.into_iter().map(|m| m as f32).collect(),
            std,
        })
    }

    pub(super) fn normalize(&self, motion: &[f32]) -> Vec<f32> {
        let d = self.mean.len();
        motion
            .iter()
            .enumerate()
            .map(|(i, v)| (v - self.mean[i % d]) / self.std[i % d])
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn human_statistics_scale_root_and_contacts() {
        let set = MotionSet {
            dim: 263,
            motions: vec![(0..263 * 2)
                .map(|i| (i % 263) as f32 * (i / 263) as f32)
                .collect()],
        };
        let s = Stats::compute(&set).unwrap();
        assert!((s.std[1] - 0.5 / 5.0).abs() < 1e-5);
        assert!((s.std[10] - 5.0).abs() < 1e-4);
        assert!((s.std[260] - 260.0 / 2.0 / 5.0).abs() < 1e-3);
        assert_eq!(s.std[0], 1.0 / 5.0, "constant channel: std 1, then /5");
    }
}
