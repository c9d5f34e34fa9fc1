//! Training throughput of the engine on random tokens, measured the way the PyTorch
//! reference script measures it (`torch_train_speed.py` of the benchmark scripts):
//! a few untimed steps, then full steps (forward, backward, clipping, AdamW).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{AdamW, AdamWParams, Batch, FastGpt, Layout};
use crate::train::standard_normal;
use motionglot_core::model::gpt2::Config;

#[derive(Debug, Clone, Serialize)]
pub struct TrainingSpeed {
    pub batch: usize,
    pub seq: usize,
    pub threads: usize,
    pub steps: usize,
    pub tokens_per_s: f64,
    pub ms_per_step: f64,
    /// CPU time of the process per training step (all threads; Linux only), which other
    /// processes on the machine slow down less than the wall clock.
    pub cpu_ms_per_step: Option<f64>,
    /// The forward pass alone (loss only), for the split between forward and backward.
    pub forward_ms: f64,
}

/// User plus system CPU time of this process in seconds, from `/proc/self/stat`.
fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // The kernel reports in USER_HZ, 100 on every Linux platform.
    Some(ticks / 100.0)
}

/// `batch` random sequences of `seq` tokens, each position predicting the next (the last has
/// no target, as in HF's shifted labels).
pub fn random_batch(vocab: usize, batch: usize, seq: usize, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let tokens: Vec<u32> = (0..batch * seq)
        .map(|_| rng.random_range(0..vocab as u32))
        .collect();
    let mut targets = tokens.clone();
    let mut scored = vec![true; batch * seq];
    for b in 0..batch {
        let row = &mut targets[b * seq..(b + 1) * seq];
        row.rotate_left(1);
        scored[(b + 1) * seq - 1] = false;
    }
    Batch {
        size: batch,
        time: seq,
        inputs: tokens,
        targets,
        scored,
    }
}

/// Times `steps` training steps after `warmup` untimed ones.
pub fn measure(
    cfg: &Config,
    batch: usize,
    seq: usize,
    warmup: usize,
    steps: usize,
    threads: usize,
) -> anyhow::Result<TrainingSpeed> {
    let layout = Layout::new(cfg)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let params = (0..layout.len())
        .map(|_| 0.02 * standard_normal(&mut rng))
        .collect();
    let mut engine = FastGpt::new(layout, params, threads)?;
    let mut optimizer = AdamW::new(engine.layout().len(), AdamWParams::default());
    let data = random_batch(cfg.vocab_size, batch, seq, 1);
    let mut step = |engine: &mut FastGpt| -> anyhow::Result<()> {
        engine.loss_and_gradients(&data)?;
        engine.clip_gradients(1.0)?;
        engine.apply(&mut optimizer, 1e-3);
        Ok(())
    };
    for _ in 0..warmup {
        step(&mut engine)?;
    }
    let (start, cpu_start) = (Instant::now(), process_cpu_s());
    for _ in 0..steps {
        step(&mut engine)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let steps_f = steps.max(1) as f64;
    let cpu_ms_per_step = cpu_start
        .zip(process_cpu_s())
        .map(|(a, b)| (b - a) * 1e3 / steps_f);
    let start = Instant::now();
    for _ in 0..steps {
        engine.loss(&data)?;
    }
    let forward_s = start.elapsed().as_secs_f64();
    Ok(TrainingSpeed {
        batch,
        seq,
        threads,
        steps,
        tokens_per_s: (batch * seq * steps) as f64 / seconds,
        ms_per_step: seconds * 1e3 / steps_f,
        cpu_ms_per_step,
        forward_ms: forward_s * 1e3 / steps_f,
    })
}
