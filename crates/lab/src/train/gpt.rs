//! Stage 2: next-token training of the GPT-2 on the mixed six-task corpus ([`super::corpus`]).
//!
//! - Loss: cross-entropy on the answer tokens only (everything after the task start token,
//!   the gait token and the task end token included); the prompt is context.
//! - Batches: a pool of `batch * 8` sequences is drawn (task uniformly among the tasks present,
//!   then a sequence of that task uniformly), sorted by length and cut into batches, so that
//!   padding stays small; pads are `<|endoftext|>` and carry no loss.
//! - AdamW, linear warm-up then cosine decay to 10 % of the peak rate, gradient norm clipped
//!   at 1.
//! - A checkpoint is a complete model bundle (`BundleParts::write`, so it is loaded back and
//!   validated) plus `train_state.json` ([`GptState`]). The AdamW moments are not saved
//!   (candle keeps them private): a resumed run restarts them with a short re-warm-up.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::Context;
use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::{Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::corpus::Sequence;
use super::{
    clip_gradients, learning_rate, lock_vars, read_json, restore, seeded_init, snapshot,
    write_json, Init, Progress,
};
use motionglot_core::model::bundle::{BundleConfig, BundleParts, GPT_FILE};
use motionglot_core::model::gpt2::Gpt2;
use motionglot_core::model::template::Task;
use motionglot_core::motion::robot::GoalGrid;

pub const STATE_FILE: &str = "train_state.json";
/// Sequences drawn per pool, in batches.
const POOL_BATCHES: usize = 8;

/// Everything of the bundle that stage 2 does not train.
#[derive(Clone)]
pub struct GptSetup {
    pub config: BundleConfig,
    pub tokenizer: tokenizers::Tokenizer,
    pub human_vqvae: HashMap<String, Tensor>,
    pub robot_vqvae: HashMap<String, Tensor>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GptTrainOptions {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub warmup: usize,
    pub weight_decay: f64,
    pub seed: u64,
    pub val_every: usize,
    pub checkpoint_every: usize,
    pub log_every: usize,
    /// Validation sequences per task, at most.
    pub val_per_task: usize,
    /// How a fresh run initialises the goal-cell token embeddings.
    #[serde(default)]
    pub goal_init: GoalInit,
    #[serde(skip)]
    pub quiet: bool,
}

/// Initial goal-cell token embeddings of a fresh run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum GoalInit {
    /// Independent random rows, like every other token.
    #[default]
    Random,
    /// A Fourier encoding of the cell centre (x and y at wavelengths from twice the grid's
    /// size down to two cells), so that nearby cells start alike: each of the 784 tokens is
    /// seen only a few dozen times in training, and independent rows must each learn where
    /// their cell is.
    Grid,
}

impl Default for GptTrainOptions {
    fn default() -> Self {
        Self {
            steps: 2000,
            batch: 16,
            lr: 1e-3,
            warmup: 100,
            weight_decay: 0.01,
            seed: 1234,
            val_every: 250,
            checkpoint_every: 250,
            log_every: 25,
            val_per_task: 48,
            goal_init: GoalInit::Random,
            quiet: false,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GptState {
    pub kind: String,
    pub step: usize,
    pub options: GptTrainOptions,
    pub train_loss: Option<f32>,
    pub val_loss: Option<f32>,
    pub val_loss_per_task: BTreeMap<String, f32>,
    pub history: Vec<super::vqvae::LossPoint>,
    pub tokens_seen: u64,
    pub elapsed_s: f64,
    pub note: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GptReport {
    pub out: PathBuf,
    pub step: usize,
    pub train_loss: Option<f32>,
    pub val_loss: Option<f32>,
    pub val_loss_per_task: BTreeMap<String, f32>,
    pub elapsed_s: f64,
}

/// One padded batch: inputs `[B, T]`, targets `[B*T]`, loss mask `[B*T]`.
struct Batch {
    inputs: Tensor,
    targets: Tensor,
    mask: Tensor,
    tokens: usize,
}

fn make_batch(seqs: &[&Sequence], pad: u32) -> anyhow::Result<Batch> {
    let t = seqs
        .iter()
        .map(|s| s.ids.len() - 1)
        .max()
        .unwrap_or(1)
        .max(1);
    let b = seqs.len();
    let mut inputs = vec![pad; b * t];
    let mut targets = vec![pad; b * t];
    let mut mask = vec![0f32; b * t];
    let mut tokens = 0;
    for (i, s) in seqs.iter().enumerate() {
        for j in 0..s.ids.len() - 1 {
            inputs[i * t + j] = s.ids[j];
            targets[i * t + j] = s.ids[j + 1];
            if j + 1 >= s.prompt_len {
                mask[i * t + j] = 1.0;
                tokens += 1;
            }
        }
    }
    let dev = Device::Cpu;
    Ok(Batch {
        inputs: Tensor::from_vec(inputs, (b, t), &dev)?,
        targets: Tensor::from_vec(targets, b * t, &dev)?,
        mask: Tensor::from_vec(mask, b * t, &dev)?,
        tokens,
    })
}

/// Masked mean cross-entropy of a batch (a differentiable scalar) and its token count.
fn batch_loss(model: &Gpt2, batch: &Batch) -> anyhow::Result<Tensor> {
    let logits = model.forward_dense(&batch.inputs)?;
    let v = logits.dim(D::Minus1)?;
    let logp = candle_nn::ops::log_softmax(&logits.reshape(((), v))?, D::Minus1)?;
    let picked = logp.gather(&batch.targets.unsqueeze(1)?, 1)?.squeeze(1)?;
    let total = (picked * &batch.mask)?.sum_all()?;
    Ok((total.neg()? / batch.tokens.max(1) as f64)?)
}

/// Draws pools of sequences and serves them as length-sorted batches.
struct Sampler<'a> {
    by_task: Vec<Vec<&'a Sequence>>,
    queue: Vec<Vec<&'a Sequence>>,
    batch: usize,
}

impl<'a> Sampler<'a> {
    fn new(train: &'a [Sequence], batch: usize) -> Self {
        let mut groups: BTreeMap<&'static str, Vec<&Sequence>> = BTreeMap::new();
        for s in train {
            groups.entry(s.task.name()).or_default().push(s);
        }
        Self {
            by_task: groups.into_values().collect(),
            queue: Vec::new(),
            batch,
        }
    }

    fn next(&mut self, rng: &mut ChaCha8Rng) -> Vec<&'a Sequence> {
        if self.queue.is_empty() {
            let mut pool: Vec<&Sequence> = (0..self.batch * POOL_BATCHES)
                .map(|_| {
                    let task = &self.by_task[rng.random_range(0..self.by_task.len())];
                    task[rng.random_range(0..task.len())]
                })
                .collect();
            pool.sort_by_key(|s| s.ids.len());
            self.queue = pool.chunks(self.batch).map(<[_]>::to_vec).collect();
            self.queue.shuffle(rng);
        }
        self.queue.pop().unwrap_or_default()
    }
}

/// A fixed validation subset: up to `per_task` sequences of each task, chosen by the seed.
fn validation_subset(val: &[Sequence], per_task: usize, seed: u64) -> Vec<&Sequence> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED);
    let mut groups: BTreeMap<&'static str, Vec<&Sequence>> = BTreeMap::new();
    for s in val {
        groups.entry(s.task.name()).or_default().push(s);
    }
    let mut out = Vec::new();
    for mut g in groups.into_values() {
        g.shuffle(&mut rng);
        g.truncate(per_task);
        out.extend(g);
    }
    out.sort_by_key(|s| s.ids.len());
    out
}

/// Token-weighted validation loss over all tasks, and per task.
fn evaluate(
    model: &Gpt2,
    val: &[&Sequence],
    batch: usize,
    pad: u32,
) -> anyhow::Result<(Option<f32>, BTreeMap<String, f32>)> {
    let mut per_task: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for task in Task::ALL {
        let seqs: Vec<&Sequence> = val.iter().copied().filter(|s| s.task == task).collect();
        for chunk in seqs.chunks(batch.max(1)) {
            let b = make_batch(chunk, pad)?;
            let loss = batch_loss(model, &b)?.to_scalar::<f32>()?;
            let e = per_task.entry(task.name().to_string()).or_default();
            e.0 += f64::from(loss) * b.tokens as f64;
            e.1 += b.tokens;
        }
    }
    let (sum, n) = per_task
        .values()
        .fold((0f64, 0usize), |(s, n), (ls, ln)| (s + ls, n + ln));
    let overall = (n > 0).then(|| (sum / n as f64) as f32);
    let per_task = per_task
        .into_iter()
        .filter(|(_, (_, n))| *n > 0)
        .map(|(k, (s, n))| (k, (s / n as f64) as f32))
        .collect();
    Ok((overall, per_task))
}

fn check_sequences(seqs: &[Sequence], config: &BundleConfig, what: &str) -> anyhow::Result<()> {
    let vocab = config.gpt.vocab_size as u32;
    for (i, s) in seqs.iter().enumerate() {
        if s.ids.len() < 2 || s.prompt_len == 0 || s.prompt_len >= s.ids.len() {
            anyhow::bail!("{what} sequence {i} has no answer or no prompt");
        }
        if s.ids.len() > config.gpt.n_positions + 1 {
            anyhow::bail!(
                "{what} sequence {i} has {} tokens, the context holds {}",
                s.ids.len(),
                config.gpt.n_positions
            );
        }
        if let Some(id) = s.ids.iter().find(|&&id| id >= vocab) {
            anyhow::bail!("{what} sequence {i} holds id {id}, the vocabulary has {vocab}");
        }
    }
    Ok(())
}

/// The [`GoalInit::Grid`] rows `[cells, n_embd]`: per wavelength `λ`, `sin` and `cos` of
/// `2πx/λ` and of `2πy/λ` at the cell centre, scaled to the random rows' spread (0.02).
fn goal_grid_rows(grid: &GoalGrid, n_embd: usize) -> anyhow::Result<Vec<f32>> {
    let bands = (n_embd / 4).max(1);
    let longest = 2.0 * f64::from(grid.size_m());
    let shortest = 2.0 * f64::from(grid.cell_m());
    let wavelength = |k: usize| {
        let t = if bands > 1 {
            k as f64 / (bands - 1) as f64
        } else {
            0.0
        };
        longest * (shortest / longest).powf(t)
    };
    // sin/cos entries have RMS 1/sqrt(2).
    let scale = 0.02 * std::f64::consts::SQRT_2;
    let mut rows = Vec::with_capacity(grid.cell_count() as usize * n_embd);
    for cell in 0..grid.cell_count() {
        let (x, y) = grid.cell_center(cell)?;
        let mut row = vec![0f32; n_embd];
        for (i, value) in row.iter_mut().enumerate() {
            let (band, part) = (i / 4 % bands, i % 4);
            let coordinate = if part < 2 { f64::from(x) } else { f64::from(y) };
            let phase = std::f64::consts::TAU * coordinate / wavelength(band);
            let v = if part % 2 == 0 {
                phase.sin()
            } else {
                phase.cos()
            };
            *value = (scale * v) as f32;
        }
        rows.extend(row);
    }
    Ok(rows)
}

/// Overwrites the goal-token rows of the (tied) embedding matrix with [`goal_grid_rows`].
fn init_goal_rows(varmap: &VarMap, config: &BundleConfig) -> anyhow::Result<()> {
    let vars = lock_vars(varmap)?;
    let wte = vars
        .get("wte.weight")
        .context("the model has no wte.weight to initialise goal tokens in")?;
    let goal = &config.vocabulary.goal;
    let n_embd = config.gpt.n_embd;
    let rows = goal_grid_rows(&config.goal_grid, n_embd)?;
    let goal_rows = Tensor::from_vec(rows, (goal.count as usize, n_embd), wte.device())?;
    let before = wte.narrow(0, 0, goal.start as usize)?;
    let after_start = goal.end() as usize;
    let after = wte.narrow(0, after_start, wte.dim(0)? - after_start)?;
    wte.set(&Tensor::cat(&[&before, &goal_rows, &after], 0)?)?;
    Ok(())
}

/// Trains (or, with `resume` and a checkpoint in `out`, continues) the GPT-2 of `setup`.
pub fn train_gpt(
    setup: &GptSetup,
    train: &[Sequence],
    val: &[Sequence],
    opts: &GptTrainOptions,
    out: &Path,
    resume: bool,
) -> anyhow::Result<GptReport> {
    setup
        .config
        .validate()
        .map_err(|e| anyhow::anyhow!("bundle config: {e}"))?;
    if train.is_empty() {
        anyhow::bail!("the training corpus is empty");
    }
    if opts.batch == 0 {
        anyhow::bail!("--batch must be positive");
    }
    check_sequences(train, &setup.config, "training")?;
    check_sequences(val, &setup.config, "validation")?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let cfg = setup.config.gpt.clone();
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = Gpt2::load(vb, &cfg)?;
    let state_path = out.join(STATE_FILE);
    let mut state = if resume && state_path.is_file() {
        let state: GptState = read_json(&state_path)?;
        let saved = motionglot_core::model::bundle::read_config(
            &out.join(motionglot_core::model::bundle::CONFIG_FILE),
        )?;
        if saved.gpt != cfg || saved.vocabulary != setup.config.vocabulary {
            anyhow::bail!(
                "{}: the checkpoint's model or vocabulary differs from this run's",
                out.display()
            );
        }
        let path = out.join(GPT_FILE);
        let tensors = motionglot_core::model::bundle::read_finite_tensors(&path, &Device::Cpu)?;
        restore(&varmap, &tensors, &path)?;
        state
    } else {
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        let residual = 0.02 / (2.0 * cfg.n_layer as f32).sqrt();
        seeded_init(&varmap, &mut rng, |name, shape| match (name, shape.len()) {
            (n, 1) if n.ends_with("bias") => Init::Zero,
            (_, 1) => Init::One,
            (n, _) if n.ends_with("c_proj.weight") => Init::Normal(residual),
            ("wpe.weight", _) => Init::Normal(0.01),
            _ => Init::Normal(0.02),
        })?;
        if opts.goal_init == GoalInit::Grid {
            init_goal_rows(&varmap, &setup.config)?;
        }
        GptState {
            kind: "gpt".into(),
            step: 0,
            options: opts.clone(),
            train_loss: None,
            val_loss: None,
            val_loss_per_task: BTreeMap::new(),
            history: Vec::new(),
            tokens_seen: 0,
            elapsed_s: 0.0,
            note: "Loss on answer tokens only. AdamW moments are not checkpointed; a resumed \
                   run restarts them."
                .into(),
        }
    };
    state.options = opts.clone();
    let resumed_at = state.step;
    let mut rng = ChaCha8Rng::seed_from_u64(
        opts.seed ^ (resumed_at as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 2,
    );
    let pad = setup.config.vocabulary.end_of_text.id;
    let val_subset = validation_subset(val, opts.val_per_task, opts.seed);
    let vars: Vec<Var> = {
        let map = lock_vars(&varmap)?;
        let mut names: Vec<&String> = map.keys().collect();
        names.sort();
        names.into_iter().map(|n| map[n].clone()).collect()
    };
    let mut opt = candle_nn::AdamW::new(
        vars.clone(),
        ParamsAdamW {
            lr: opts.lr,
            weight_decay: opts.weight_decay,
            ..Default::default()
        },
    )?;
    let mut sampler = Sampler::new(train, opts.batch);
    let progress = Progress::new(opts.steps as u64, resumed_at as u64, opts.quiet);
    let elapsed_before = state.elapsed_s;
    let (mut acc, mut acc_n, mut run_tokens) = (0f64, 0usize, 0u64);
    let rewarm = if resumed_at > 0 {
        20.min(opts.warmup.max(1))
    } else {
        0
    };
    while state.step < opts.steps {
        let step = state.step;
        let mut lr = learning_rate(step, opts.steps, opts.warmup, opts.lr, 0.1);
        if step - resumed_at < rewarm {
            lr *= (step - resumed_at + 1) as f64 / rewarm as f64;
        }
        opt.set_learning_rate(lr);
        let seqs = sampler.next(&mut rng);
        let batch = make_batch(&seqs, pad)?;
        let loss = batch_loss(&model, &batch)?;
        let mut grads = loss.backward()?;
        clip_gradients(&mut grads, &vars, 1.0)?;
        opt.step(&grads)?;
        let value = loss.to_scalar::<f32>()?;
        if !value.is_finite() {
            anyhow::bail!("the loss became {value} at step {step} (lower --lr)");
        }
        acc += f64::from(value);
        acc_n += 1;
        state.tokens_seen += batch.inputs.elem_count() as u64;
        run_tokens += batch.inputs.elem_count() as u64;
        state.step += 1;
        let done = state.step;
        let elapsed = progress.elapsed_s();
        let rate = run_tokens as f64 / elapsed.max(1e-9);
        progress.step(format!("loss {value:.4} | {rate:.0} tok/s"));
        if done % opts.log_every.max(1) == 0 || done == opts.steps {
            let mean = (acc / acc_n.max(1) as f64) as f32;
            state.train_loss = Some(mean);
            progress.log(format!(
                "step {done}/{} loss {mean:.4} lr {lr:.2e} {rate:.0} tok/s {:.0}s",
                opts.steps,
                elapsed_before + elapsed
            ));
            acc = 0.0;
            acc_n = 0;
        }
        if done % opts.val_every.max(1) == 0 || done == opts.steps {
            let (v, per_task) = evaluate(&model, &val_subset, opts.batch, pad)?;
            state.val_loss = v;
            state.val_loss_per_task = per_task.clone();
            let detail: Vec<String> = per_task
                .iter()
                .map(|(k, v)| format!("{k} {v:.3}"))
                .collect();
            progress.log(format!(
                "step {done} val_loss {} ({})",
                v.map_or("n/a".into(), |v| format!("{v:.4}")),
                detail.join(", ")
            ));
            state.history.push(super::vqvae::LossPoint {
                step: done,
                train: state.train_loss,
                val: v,
            });
        }
        if done % opts.checkpoint_every.max(1) == 0 || done == opts.steps {
            state.elapsed_s = elapsed_before + progress.elapsed_s();
            save_checkpoint(setup, &varmap, &state, out)?;
        }
    }
    progress.finish();
    if !out.join(GPT_FILE).is_file() {
        save_checkpoint(setup, &varmap, &state, out)?;
    }
    Ok(GptReport {
        out: out.to_path_buf(),
        step: state.step,
        train_loss: state.train_loss,
        val_loss: state.val_loss,
        val_loss_per_task: state.val_loss_per_task,
        elapsed_s: state.elapsed_s,
    })
}

fn save_checkpoint(
    setup: &GptSetup,
    varmap: &VarMap,
    state: &GptState,
    out: &Path,
) -> anyhow::Result<()> {
    let parts = BundleParts {
        config: setup.config.clone(),
        tokenizer: setup.tokenizer.clone(),
        gpt: snapshot(varmap)?,
        human_vqvae: setup.human_vqvae.clone(),
        robot_vqvae: setup.robot_vqvae.clone(),
    };
    parts.write(out)?;
    write_json(&out.join(STATE_FILE), state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::corpus::{text_count, train_bpe};
    use crate::train::vqvae::tests::tiny_config;
    use motionglot_core::model::bundle::{MotionConfig, TextVocabulary, FORMAT_VERSION};
    use motionglot_core::model::gpt2::Config;
    use motionglot_core::model::template::{TaskInput, TaskPrefixes, Template};
    use motionglot_core::model::tokenizer::{extend_with_motion_tokens, TextCodec};
    use motionglot_core::model::vocabulary::VocabLayout;
    use motionglot_core::motion::robot::GoalGrid;

    fn setup() -> (GptSetup, Vec<Sequence>) {
        let texts: Vec<String> = ["walk forward", "turn left", "a person waves", "jump twice"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let bpe = train_bpe(&texts, 280).unwrap();
        let layout = VocabLayout::after_text(text_count(&bpe), 16, 16, 784);
        let tokenizer = extend_with_motion_tokens(bpe, &layout).unwrap();
        let gpt = Config::with_shape(layout.size as usize, 64, 32, 2, 4);
        let (h, r) = (tiny_config(263), tiny_config(3));
        let config = BundleConfig {
            format_version: FORMAT_VERSION,
            name: "test".into(),
            description: String::new(),
            text_vocabulary: TextVocabulary::CompactBpe,
            gpt,
            human_vqvae: h.clone(),
            robot_vqvae: r.clone(),
            vocabulary: layout.clone(),
            prefixes: TaskPrefixes::default(),
            motion: MotionConfig::fitting(64),
            goal_grid: GoalGrid::default(),
        };
        let template = Template::new(layout.clone(), TaskPrefixes::default());
        let codec = TextCodec::new(tokenizer.clone()).unwrap();
        let mut seqs = Vec::new();
        for (i, text) in texts.iter().enumerate() {
            let prompt = template
                .prompt(&codec, Task::Robot, &TaskInput::Text(text.clone()), None)
                .unwrap();
            let mut ids = prompt.clone();
            ids.push(template.gait_token(motionglot_core::model::template::Gait::Trot));
            ids.extend((0..6).map(|k| layout.robot_motion.start + ((i * 3 + k) % 16) as u32));
            ids.push(template.end_token(Task::Robot));
            seqs.push(Sequence {
                task: Task::Robot,
                ids,
                prompt_len: prompt.len(),
            });
        }
        let setup = GptSetup {
            config,
            tokenizer,
            human_vqvae: crate::train::vqvae::initial_tensors(&h, 1).unwrap(),
            robot_vqvae: crate::train::vqvae::initial_tensors(&r, 2).unwrap(),
        };
        (setup, seqs)
    }

    fn options(steps: usize) -> GptTrainOptions {
        GptTrainOptions {
            steps,
            batch: 4,
            lr: 3e-3,
            warmup: 2,
            val_every: 10,
            checkpoint_every: 10,
            log_every: 10,
            quiet: true,
            ..Default::default()
        }
    }

    #[test]
    fn grid_goal_rows_make_neighbouring_cells_alike() {
        let grid = GoalGrid::default();
        let n = 192;
        let rows = goal_grid_rows(&grid, n).unwrap();
        assert_eq!(rows.len(), grid.cell_count() as usize * n);
        let row = |c: u32| &rows[c as usize * n..(c as usize + 1) * n];
        let cosine = |a: &[f32], b: &[f32]| {
            let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
            let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
            dot / (norm(a) * norm(b))
        };
        let side = grid.side();
        let centre = side / 2 * side + side / 2;
        let (next, far) = (
            cosine(row(centre), row(centre + 1)),
            cosine(row(centre), row(0)),
        );
        assert!(
            next > 0.6 && far < next - 0.3,
            "neighbour {next}, far {far}"
        );
        // The random rows' spread.
        let rms = (rows.iter().map(|x| x * x).sum::<f32>() / rows.len() as f32).sqrt();
        assert!((rms - 0.02).abs() < 2e-3, "{rms}");
    }

    #[test]
    fn grid_goal_init_sets_only_the_goal_rows() {
        let (setup, seqs) = setup();
        let dir = tempfile::tempdir().unwrap();
        let opts = GptTrainOptions {
            goal_init: GoalInit::Grid,
            ..options(1)
        };
        train_gpt(&setup, &seqs, &seqs, &opts, dir.path(), false).unwrap();
        let bundle =
            motionglot_core::model::bundle::ModelBundle::load(dir.path(), &Device::Cpu).unwrap();
        let config = &bundle.config;
        let goal = &config.vocabulary.goal;
        let tensors =
            candle_core::safetensors::load(dir.path().join(GPT_FILE), &Device::Cpu).unwrap();
        let wte = tensors
            .iter()
            .find(|(k, _)| k.ends_with("wte.weight"))
            .map(|(_, v)| v.clone())
            .unwrap();
        let expected = goal_grid_rows(&config.goal_grid, config.gpt.n_embd).unwrap();
        let got: Vec<f32> = wte
            .narrow(0, goal.start as usize, goal.count as usize)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // One optimiser step moves the rows a little, not away from the encoding.
        let diff = got
            .iter()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(diff < 0.01, "{diff}");
    }

    #[test]
    fn training_lowers_the_loss_and_writes_a_loadable_bundle() {
        let (setup, seqs) = setup();
        let dir = tempfile::tempdir().unwrap();
        let report = train_gpt(&setup, &seqs, &seqs, &options(30), dir.path(), false).unwrap();
        let state: GptState = read_json(&dir.path().join(STATE_FILE)).unwrap();
        let first = state.history[0].val.unwrap();
        let last = report.val_loss.unwrap();
        assert!(last < first, "validation loss {first} -> {last}");
        let bundle =
            motionglot_core::model::bundle::ModelBundle::load(dir.path(), &Device::Cpu).unwrap();
        assert_eq!(bundle.config.text_vocabulary, TextVocabulary::CompactBpe);
    }

    #[test]
    fn resume_continues_from_the_checkpoint() {
        let (setup, seqs) = setup();
        let dir = tempfile::tempdir().unwrap();
        train_gpt(&setup, &seqs, &seqs, &options(10), dir.path(), false).unwrap();
        let report = train_gpt(&setup, &seqs, &seqs, &options(20), dir.path(), true).unwrap();
        assert_eq!(report.step, 20);
        let state: GptState = read_json(&dir.path().join(STATE_FILE)).unwrap();
        assert_eq!(state.history.len(), 2);
        // A model of another shape is refused.
        let (mut other, _) = (setup.clone(), ());
        other.config.gpt.n_embd = 64;
        assert!(train_gpt(&other, &seqs, &seqs, &options(30), dir.path(), true).is_err());
    }

    /// Every parameter gets a gradient through `forward_dense` (candle's fused layer norm
    /// records no backward op, which once left only the embedding trainable), and attention
    /// weights' gradients match finite differences.
    #[test]
    fn every_parameter_gets_the_right_gradient() {
        let dev = Device::Cpu;
        let cfg = Config::with_shape(31, 16, 16, 1, 2);
        let varmap = VarMap::new();
        let model = Gpt2::load(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        seeded_init(&varmap, &mut rng, |name, _| {
            if name.contains("ln") && name.ends_with("weight") {
                Init::One
            } else {
                Init::Normal(0.5)
            }
        })
        .unwrap();
        let tokens = Tensor::new(&[[1u32, 5, 9, 3, 7, 2]], &dev).unwrap();
        let r = Tensor::randn(0f32, 1.0, (1, 6, 31), &dev).unwrap();
        let loss = |m: &Gpt2| {
            (m.forward_dense(&tokens).unwrap() * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_dtype(DType::F64)
                .unwrap()
        };
        let grads = loss(&model).backward().unwrap();
        let vars = varmap.data().lock().unwrap().clone();
        for (name, var) in &vars {
            assert!(
                grads.get(var.as_tensor()).is_some(),
                "no gradient for {name}"
            );
        }
        let var = &vars["h.0.attn.c_attn.weight"];
        let g = grads
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let orig = var
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        // Query, key and value columns of a few input rows.
        for idx in [0usize, 20, 40, 48 * 5 + 3, 48 * 7 + 35] {
            let eps = 1e-2f32;
            let at = |delta: f32| {
                let mut w = orig.clone();
                w[idx] += delta;
                var.set(&Tensor::from_vec(w, var.dims(), &dev).unwrap())
                    .unwrap();
                loss(&model).to_scalar::<f64>().unwrap() as f32
            };
            let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
            var.set(&Tensor::from_vec(orig.clone(), var.dims(), &dev).unwrap())
                .unwrap();
            let tol = 2e-2 * numeric.abs().max(g[idx].abs()).max(1e-2);
            assert!(
                (g[idx] - numeric).abs() < tol,
                "entry {idx}: {} vs {numeric}",
                g[idx]
            );
        }
    }

    #[test]
    fn bad_sequences_are_rejected() {
        let (setup, mut seqs) = setup();
        seqs[0].ids.push(setup.config.gpt.vocab_size as u32);
        let dir = tempfile::tempdir().unwrap();
        assert!(train_gpt(&setup, &seqs, &seqs, &options(2), dir.path(), false).is_err());
    }
}
