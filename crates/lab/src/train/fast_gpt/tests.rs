//! The engine against candle's autograd on `Gpt2::forward_dense` (the reference).

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::train::standard_normal;
use motionglot_core::model::gpt2::{Config, Gpt2};

fn tiny_config() -> Config {
    Config::with_shape(37, 12, 24, 2, 3)
}

/// Random parameters with layer-norm weights near one, large enough that every path matters.
fn random_params(layout: &Layout, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut params = vec![0f32; layout.len()];
    for e in layout.entries_by_name() {
        let centre = if e.name.contains("ln") && e.name.ends_with("weight") {
            1.0
        } else {
            0.0
        };
        for p in &mut params[e.range()] {
            *p = centre + 0.3 * standard_normal(&mut rng);
        }
    }
    params
}

/// Three sequences of lengths 7, 4 and 6 padded to 7, scored after a prompt of 2.
fn padded_batch(vocab: u32) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (size, time) = (3, 7);
    let lengths = [7, 4, 6];
    let pad = vocab - 1;
    let mut batch = Batch {
        size,
        time,
        inputs: vec![pad; size * time],
        targets: vec![pad; size * time],
        scored: vec![false; size * time],
    };
    for (b, &len) in lengths.iter().enumerate() {
        for j in 0..len {
            let r = b * time + j;
            batch.inputs[r] = rng.random_range(0..vocab - 1);
            batch.targets[r] = rng.random_range(0..vocab - 1);
            batch.scored[r] = j >= 2;
        }
    }
    batch
}

/// candle's model on the same parameters, with its variables by name.
fn reference(cfg: &Config, layout: &Layout, params: &[f32]) -> (Gpt2, HashMap<String, Var>) {
    let varmap = VarMap::new();
    let vb = || VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    Gpt2::load(vb(), cfg).unwrap();
    let tensors = layout.tensors(params).unwrap();
    let vars = varmap.data().lock().unwrap().clone();
    for (name, var) in &vars {
        var.set(&tensors[name]).unwrap();
    }
    (Gpt2::load(vb(), cfg).unwrap(), vars)
}

/// The masked mean cross-entropy as the candle trainer computed it.
fn reference_loss(model: &Gpt2, batch: &Batch) -> Tensor {
    let dev = Device::Cpu;
    let inputs = Tensor::from_vec(batch.inputs.clone(), (batch.size, batch.time), &dev).unwrap();
    let targets = Tensor::from_vec(batch.targets.clone(), batch.rows(), &dev).unwrap();
    let mask: Vec<f32> = batch
        .scored
        .iter()
        .map(|&s| f32::from(u8::from(s)))
        .collect();
    let mask = Tensor::from_vec(mask, batch.rows(), &dev).unwrap();
    let logits = model.forward_dense(&inputs).unwrap();
    let v = logits.dim(D::Minus1).unwrap();
    let logp = candle_nn::ops::log_softmax(&logits.reshape(((), v)).unwrap(), D::Minus1).unwrap();
    let picked = logp
        .gather(&targets.unsqueeze(1).unwrap(), 1)
        .unwrap()
        .squeeze(1)
        .unwrap();
    let total = (picked * mask).unwrap().sum_all().unwrap();
    (total.neg().unwrap() / batch.scored_tokens() as f64).unwrap()
}

fn max_abs(x: &[f32]) -> f32 {
    x.iter().fold(0f32, |m, v| m.max(v.abs()))
}

#[test]
fn loss_and_every_gradient_equal_candle_autograd() {
    let cfg = tiny_config();
    let layout = Layout::new(&cfg).unwrap();
    let params = random_params(&layout, 3);
    let batch = padded_batch(cfg.vocab_size as u32);
    let (model, vars) = reference(&cfg, &layout, &params);
    let expected_loss = reference_loss(&model, &batch);
    let grads = expected_loss.backward().unwrap();
    let expected_loss = expected_loss.to_scalar::<f32>().unwrap();

    let mut engine = FastGpt::new(layout.clone(), params, 2).unwrap();
    let loss = engine.loss_and_gradients(&batch).unwrap();
    assert!(
        (loss - expected_loss).abs() < 1e-5 * expected_loss.abs(),
        "loss {loss} vs {expected_loss}"
    );
    assert_eq!(engine.loss(&batch).unwrap(), loss);
    for e in layout.entries_by_name() {
        let expected = grads
            .get(vars[&e.name].as_tensor())
            .unwrap_or_else(|| panic!("candle has no gradient for {}", e.name))
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let ours = &engine.grads()[e.range()];
        let diff: Vec<f32> = ours.iter().zip(&expected).map(|(a, b)| a - b).collect();
        let scale = max_abs(&expected);
        assert!(scale > 0.0, "{}: the reference gradient is zero", e.name);
        assert!(
            max_abs(&diff) <= 1e-4 * scale,
            "{}: max difference {} for gradients up to {scale}",
            e.name,
            max_abs(&diff)
        );
    }
}

#[test]
fn a_larger_batch_after_a_smaller_one_reuses_the_buffers_correctly() {
    let cfg = tiny_config();
    let layout = Layout::new(&cfg).unwrap();
    let params = random_params(&layout, 5);
    let big = padded_batch(cfg.vocab_size as u32);
    let small = Batch {
        size: 1,
        time: 3,
        inputs: vec![1, 2, 3],
        targets: vec![2, 3, 4],
        scored: vec![false, true, true],
    };
    let mut fresh = FastGpt::new(layout.clone(), params.clone(), 1).unwrap();
    let expected = fresh.loss_and_gradients(&big).unwrap();
    let mut reused = FastGpt::new(layout, params, 1).unwrap();
    reused.loss_and_gradients(&small).unwrap();
    assert_eq!(reused.loss_and_gradients(&big).unwrap(), expected);
    assert_eq!(reused.grads(), fresh.grads());
}

#[test]
fn bad_batches_are_rejected() {
    let cfg = tiny_config();
    let layout = Layout::new(&cfg).unwrap();
    let params = random_params(&layout, 1);
    let mut engine = FastGpt::new(layout, params, 1).unwrap();
    let mut batch = padded_batch(cfg.vocab_size as u32);
    batch.inputs[0] = cfg.vocab_size as u32;
    assert!(engine.loss(&batch).is_err());
    let long = Batch {
        size: 1,
        time: 13,
        inputs: vec![0; 13],
        targets: vec![0; 13],
        scored: vec![true; 13],
    };
    assert!(engine.loss(&long).is_err());
}

#[test]
fn clipping_bounds_the_global_norm() {
    let cfg = tiny_config();
    let layout = Layout::new(&cfg).unwrap();
    let params = random_params(&layout, 2);
    let mut engine = FastGpt::new(layout, params, 1).unwrap();
    engine
        .loss_and_gradients(&padded_batch(cfg.vocab_size as u32))
        .unwrap();
    let before = engine.clip_gradients(1e-3).unwrap();
    assert!(before > 1e-3);
    let after: f64 = engine
        .grads()
        .iter()
        .map(|&g| f64::from(g) * f64::from(g))
        .sum();
    assert!((after.sqrt() - 1e-3).abs() < 1e-6, "{}", after.sqrt());
}
