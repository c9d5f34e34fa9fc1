//! `motionglot bench decode|train|serve|soak`: decode throughput of a bundle's GPT at several
//! batch sizes, training throughput of the GPT trainer, and load tests of the service.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, Subcommand};
use serde_json::json;

use super::print_json;
use motionglot_core::model::bundle::{ModelBundle, DEFAULT_BUNDLE};
use motionglot_core::model::gpt2::{Gpt2, KvCache, Outputs, SequenceStep};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Tokens per second of batched decoding (prefill excluded).
    Decode(DecodeArgs),
    /// Training throughput of the GPT trainer on random tokens (compare with
    /// `torch_train_speed.py` of the benchmark scripts, same arguments).
    Train(TrainArgs),
    /// Load test of the HTTP service at several concurrency levels.
    Serve(super::load::LoadArgs),
    /// Mixed REST, SSE and gRPC-stream load on a running server for a long time: errors,
    /// latency per window and the server's memory.
    Soak(super::soak::SoakArgs),
}

#[derive(Args)]
pub struct DecodeArgs {
    #[arg(long, default_value = DEFAULT_BUNDLE, env = "MOTIONGLOT_BUNDLE")]
    bundle: PathBuf,
    /// Batch sizes, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    batch: Vec<usize>,
    /// Decode steps timed per batch size.
    #[arg(long, default_value_t = 64)]
    new_tokens: usize,
    #[arg(long, default_value_t = 16)]
    prompt_len: usize,
    /// Precision of the GPT's dense-layer weights (default: the serving default).
    #[arg(long, value_enum, default_value = super::SERVING_DTYPE)]
    dtype: super::WeightDtype,
}

#[derive(Args)]
pub struct TrainArgs {
    #[arg(long, default_value_t = 2206)]
    vocab: usize,
    #[arg(long, default_value_t = 192)]
    n_embd: usize,
    #[arg(long, default_value_t = 4)]
    n_layer: usize,
    #[arg(long, default_value_t = 6)]
    n_head: usize,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[arg(long, default_value_t = 128)]
    seq: usize,
    /// Timed steps (after 3 untimed ones).
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Compute threads (the PyTorch script uses 2).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Repetitions; each prints a line (take the best under contention).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
}

pub fn run(command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::Decode(args) => decode(args),
        BenchCommand::Train(args) => train(args),
        BenchCommand::Serve(args) => super::load::run(args),
        BenchCommand::Soak(args) => super::soak::run(args),
    }
}

/// One row of figures: full-vocabulary logits (what a text task or HF `generate` computes) and
/// robot-motion logits only (the 129 rows a motion task needs).
fn decode(args: DecodeArgs) -> anyhow::Result<()> {
    let bundle = ModelBundle::load_with_weights(
        &args.bundle,
        &candle_core::Device::Cpu,
        args.dtype.weights(),
    )?;
    let batches = args.batch.clone();
    let motion_rows: Vec<u32> = bundle.template.legal_ids(
        motionglot_core::model::template::Task::Goal,
        motionglot_core::model::template::Phase::Rest,
    );
    let head = bundle.gpt.head_rows(&motion_rows)?;
    for &batch in &batches {
        for (label, restricted) in [("full_vocabulary", false), ("motion_rows", true)] {
            // Greedy choice included, as in HF `generate`.
            let seconds = time_decode(&bundle.gpt, batch, args.prompt_len, args.new_tokens, |h| {
                let logits = if restricted {
                    head.logits(h)?
                } else {
                    bundle.gpt.logits(h)?
                };
                logits.argmax(candle_core::D::Minus1)?.to_vec1::<u32>()?;
                Ok(())
            })?;
            let tokens = (batch * args.new_tokens) as f64;
            print_json(&json!({
                "bundle": bundle.config.name,
                "batch": batch,
                "dtype": format!("{:?}", args.dtype),
                "head": label,
                "ms_per_step": seconds * 1e3 / args.new_tokens as f64,
                "tokens_per_s": tokens / seconds,
            }))?;
        }
    }
    Ok(())
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    let cfg = motionglot_core::model::gpt2::Config::with_shape(
        args.vocab,
        args.seq.max(256),
        args.n_embd,
        args.n_layer,
        args.n_head,
    );
    for _ in 0..args.repeat.max(1) {
        let speed = motionglot_lab::train::fast_gpt::speed::measure(
            &cfg,
            args.batch,
            args.seq,
            3,
            args.steps,
            args.threads,
        )?;
        print_json(&json!({
            "vocab": args.vocab,
            "n_embd": args.n_embd,
            "n_layer": args.n_layer,
            "n_head": args.n_head,
            "speed": speed,
        }))?;
    }
    Ok(())
}

fn time_decode(
    model: &Gpt2,
    batch: usize,
    prompt_len: usize,
    steps: usize,
    head: impl Fn(&candle_core::Tensor) -> Result<(), motionglot_core::model::gpt2::GptError>,
) -> anyhow::Result<f64> {
    let prompt: Vec<u32> = (0..prompt_len as u32).map(|i| 100 + i).collect();
    let mut caches: Vec<KvCache> = (0..batch).map(|_| model.new_cache()).collect();
    let steps_in = |tokens: &[u32], caches: &mut [KvCache]| -> anyhow::Result<()> {
        let mut batch: Vec<SequenceStep> = caches
            .iter_mut()
            .map(|cache| SequenceStep { cache, tokens })
            .collect();
        let hidden = model.forward(&mut batch, Outputs::LastPerSequence)?;
        head(&hidden)?;
        Ok(())
    };
    steps_in(&prompt, &mut caches)?;
    let start = Instant::now();
    for i in 0..steps {
        steps_in(&[(200 + i) as u32], &mut caches)?;
    }
    Ok(start.elapsed().as_secs_f64())
}
