//! AdamW as candle_nn's `AdamW` computes it (decoupled weight decay on every parameter, bias
//! corrections from the step count), on flat buffers, with moments that can be saved and
//! restored so that a resumed run continues exactly.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWParams {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWParams {
    /// candle_nn's `ParamsAdamW` defaults.
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

#[derive(Debug, Clone)]
pub struct AdamW {
    pub params: AdamWParams,
    /// Updates applied so far.
    pub step: u64,
    pub first_moment: Vec<f32>,
    pub second_moment: Vec<f32>,
}

/// Parameters per parallel update task.
const CHUNK: usize = 1 << 14;

impl AdamW {
    pub fn new(len: usize, params: AdamWParams) -> Self {
        Self {
            params,
            step: 0,
            first_moment: vec![0.0; len],
            second_moment: vec![0.0; len],
        }
    }

    /// One update of `weights` from `grads` at learning rate `lr`.
    pub fn update(&mut self, weights: &mut [f32], grads: &[f32], lr: f64) {
        assert!(weights.len() == grads.len() && grads.len() == self.first_moment.len());
        self.step += 1;
        let p = self.params;
        let t = i32::try_from(self.step).unwrap_or(i32::MAX);
        // The scalars are rounded to f32 where candle rounds them (its affine ops on f32).
        let (beta1, beta2) = (p.beta1 as f32, p.beta2 as f32);
        let (keep1, keep2) = ((1.0 - p.beta1) as f32, (1.0 - p.beta2) as f32);
        let scale_m = (1.0 / (1.0 - p.beta1.powi(t))) as f32;
        let scale_v = (1.0 / (1.0 - p.beta2.powi(t))) as f32;
        let decay = (1.0 - lr * p.weight_decay) as f32;
        let (eps, lr) = (p.eps as f32, lr as f32);
        weights
            .par_chunks_mut(CHUNK)
            .zip(grads.par_chunks(CHUNK))
            .zip(self.first_moment.par_chunks_mut(CHUNK))
            .zip(self.second_moment.par_chunks_mut(CHUNK))
            .for_each(|(((w, g), m), v)| {
                for (((w, &g), m), v) in w.iter_mut().zip(g).zip(m).zip(v) {
                    *m = *m * beta1 + g * keep1;
                    *v = *v * beta2 + g * g * keep2;
                    let adjusted = (*m * scale_m) / ((*v * scale_v).sqrt() + eps);
                    *w = *w * decay - adjusted * lr;
                }
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor, Var};
    use candle_nn::Optimizer;

    /// Three steps of candle_nn's AdamW and of ours on the same gradients.
    #[test]
    fn updates_equal_candle_nn_adamw() {
        let dev = Device::Cpu;
        let n = 1000;
        let initial: Vec<f32> = (0..n)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 40.0)
            .collect();
        let var = Var::from_vec(initial.clone(), n, &dev).unwrap();
        let params = AdamWParams {
            weight_decay: 0.1,
            ..Default::default()
        };
        let mut reference = candle_nn::AdamW::new(
            vec![var.clone()],
            candle_nn::ParamsAdamW {
                lr: 3e-3,
                beta1: params.beta1,
                beta2: params.beta2,
                eps: params.eps,
                weight_decay: params.weight_decay,
            },
        )
        .unwrap();
        let mut ours = AdamW::new(n, params);
        let mut weights = initial;
        for step in 0..3 {
            let g: Vec<f32> = (0..n)
                .map(|i| (((i + step * 11) * 53 % 97) as f32 - 48.0) / 30.0)
                .collect();
            // The gradient of sum(w * g) is g.
            let loss = (var.as_tensor() * Tensor::new(g.as_slice(), &dev).unwrap())
                .unwrap()
                .sum_all()
                .unwrap();
            let lr = 3e-3 * (step + 1) as f64;
            reference.set_learning_rate(lr);
            reference.backward_step(&loss).unwrap();
            ours.update(&mut weights, &g, lr);
        }
        let expected = var.as_tensor().to_vec1::<f32>().unwrap();
        for (a, b) in weights.iter().zip(&expected) {
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{a} vs {b}");
        }
        assert_eq!(ours.step, 3);
    }
}
