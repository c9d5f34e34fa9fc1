//! Stage 2: next-token training of the GPT-2 on the mixed six-task corpus ([`super::corpus`]).
//!
//! - Loss: cross-entropy on the answer tokens only (everything after the task start token,
//!   the gait token and the task end token included); the prompt is context.
//! - Batches: a pool of `batch * 8` sequences is drawn (task among the tasks present, uniformly
//!   or in proportion to `task_weights`, then a sequence of that task uniformly), sorted by
//!   length and cut into batches, so that padding stays small; pads are `<|endoftext|>` and
//!   carry no loss.
//! - AdamW, linear warm-up then cosine decay to 10 % of the peak rate, gradient norm clipped
//!   at 1.
//! - A checkpoint is a complete model bundle (`BundleParts::write`, so it is loaded back and
//!   validated) plus the AdamW moments (`adamw.safetensors`) and `train_state.json`
//!   ([`GptState`]); batches depend on the seed and the step only, so a resumed run
//!   continues exactly as an uninterrupted one.
//! - The arithmetic runs on [`super::fast_gpt`], one thread per core.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::Context;
use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::corpus::Sequence;
use super::fast_gpt::{default_threads, AdamW, AdamWParams, Batch, FastGpt, Layout};
use super::{init_values, learning_rate, read_json, save_tensors, write_json, Init, Progress};
use motionglot_core::model::bundle::{read_finite_tensors, BundleConfig, BundleParts, GPT_FILE};
use motionglot_core::model::template::Task;
use motionglot_core::motion::robot::GoalGrid;

pub const STATE_FILE: &str = "train_state.json";
/// The AdamW moments of a checkpoint, one tensor per parameter and moment.
pub const OPTIMIZER_FILE: &str = "adamw.safetensors";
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
    /// RMS of the grid goal rows ([`GoalInit::Grid`], [`GoalInit::FixedGrid`]). At 0.02, the
    /// other rows' initial scale, fixed rows end up a quarter of the trained rows' RMS
    /// (about 0.09 on the shipped shape).
    #[serde(default = "default_goal_rms")]
    pub goal_rms: f64,
    /// Relative draw weight of a task's sequences (by [`Task::name`]); a task not named
    /// weighs 1. Empty: every task equally often.
    #[serde(default)]
    pub task_weights: BTreeMap<String, f64>,
    #[serde(skip)]
    pub quiet: bool,
}

/// Initial goal-cell token embeddings of a fresh run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GoalInit {
    /// Independent random rows, like every other token.
    #[default]
    Random,
    /// A Fourier encoding of the cell centre (x and y at wavelengths from twice the grid's
    /// size down to two cells), so that nearby cells start alike: each of the 784 tokens is
    /// seen only a few dozen times in training, and independent rows must each learn where
    /// their cell is.
    Grid,
    /// The [`GoalInit::Grid`] rows, held fixed through training: every cell, including those
    /// no training pair ends in, keeps the same geometric code, and the network learns to
    /// read it.
    FixedGrid,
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
            goal_rms: default_goal_rms(),
            task_weights: BTreeMap::new(),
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
    /// AdamW updates behind the saved moments (0: none saved).
    #[serde(default)]
    pub optimizer_step: u64,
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

/// One padded batch of `seqs` (pads are `pad` and carry no loss).
fn make_batch(seqs: &[&Sequence], pad: u32) -> Batch {
    let time = seqs
        .iter()
        .map(|s| s.ids.len() - 1)
        .max()
        .unwrap_or(1)
        .max(1);
    let size = seqs.len();
    let mut batch = Batch {
        size,
        time,
        inputs: vec![pad; size * time],
        targets: vec![pad; size * time],
        scored: vec![false; size * time],
    };
    for (i, s) in seqs.iter().enumerate() {
        for j in 0..s.ids.len() - 1 {
            let r = i * time + j;
            batch.inputs[r] = s.ids[j];
            batch.targets[r] = s.ids[j + 1];
            batch.scored[r] = j + 1 >= s.prompt_len;
        }
    }
    batch
}

/// Serves length-sorted batches from pools of `batch * POOL_BATCHES` sequences. The pool of
/// a step depends on the seed and the step only, so a resumed run sees the batches that an
/// uninterrupted one would.
struct Sampler<'a> {
    by_task: Vec<Vec<&'a Sequence>>,
    /// Running sums of the tasks' draw weights (`None`: uniform, which draws as runs before
    /// weights existed did).
    cumulative_weights: Option<Vec<f64>>,
    batch: usize,
    seed: u64,
    pool_index: Option<usize>,
    pool: Vec<Vec<&'a Sequence>>,
}

impl<'a> Sampler<'a> {
    fn new(
        train: &'a [Sequence],
        batch: usize,
        seed: u64,
        weights: &BTreeMap<String, f64>,
    ) -> anyhow::Result<Self> {
        let mut groups: BTreeMap<&'static str, Vec<&Sequence>> = BTreeMap::new();
        for s in train {
            groups.entry(s.task.name()).or_default().push(s);
        }
        for (task, weight) in weights {
            task.parse::<Task>()
                .map_err(|e| anyhow::anyhow!("task weight: {e}"))?;
            anyhow::ensure!(
                weight.is_finite() && *weight > 0.0,
                "task weight of {task}: {weight} (must be a positive number)"
            );
        }
        let cumulative_weights = (!weights.is_empty()).then(|| {
            groups
                .keys()
                .scan(0.0, |sum, task| {
                    *sum += weights.get(*task).copied().unwrap_or(1.0);
                    Some(*sum)
                })
                .collect()
        });
        Ok(Self {
            by_task: groups.into_values().collect(),
            cumulative_weights,
            batch,
            seed,
            pool_index: None,
            pool: Vec::new(),
        })
    }

    fn draw_task(&self, rng: &mut ChaCha8Rng) -> usize {
        match &self.cumulative_weights {
            None => rng.random_range(0..self.by_task.len()),
            Some(sums) => {
                let total = sums.last().copied().unwrap_or(0.0);
                let x = rng.random::<f64>() * total;
                sums.iter().position(|&s| x < s).unwrap_or(sums.len() - 1)
            }
        }
    }

    /// The batch of training step `step`: a task by the draw weights, then a sequence of
    /// that task uniformly.
    fn batch_at(&mut self, step: usize) -> &[&'a Sequence] {
        let index = step / POOL_BATCHES;
        if self.pool_index != Some(index) {
            let mut rng = ChaCha8Rng::seed_from_u64(
                self.seed ^ (index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            let mut pool: Vec<&Sequence> = (0..self.batch * POOL_BATCHES)
                .map(|_| {
                    let task = &self.by_task[self.draw_task(&mut rng)];
                    task[rng.random_range(0..task.len())]
                })
                .collect();
            pool.sort_by_key(|s| s.ids.len());
            self.pool = pool.chunks(self.batch).map(<[_]>::to_vec).collect();
            self.pool.shuffle(&mut rng);
            self.pool_index = Some(index);
        }
        &self.pool[step % POOL_BATCHES]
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
    engine: &mut FastGpt,
    val: &[&Sequence],
    batch: usize,
    pad: u32,
) -> anyhow::Result<(Option<f32>, BTreeMap<String, f32>)> {
    let mut per_task: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for task in Task::ALL {
        let seqs: Vec<&Sequence> = val.iter().copied().filter(|s| s.task == task).collect();
        for chunk in seqs.chunks(batch.max(1)) {
            let b = make_batch(chunk, pad);
            let loss = engine.loss(&b)?;
            let tokens = b.scored_tokens();
            let e = per_task.entry(task.name().to_string()).or_default();
            e.0 += f64::from(loss) * tokens as f64;
            e.1 += tokens;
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
fn default_goal_rms() -> f64 {
    0.02
}

fn goal_grid_rows(grid: &GoalGrid, n_embd: usize, rms: f64) -> anyhow::Result<Vec<f32>> {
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
    let scale = rms * std::f64::consts::SQRT_2;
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
fn init_goal_rows(
    layout: &Layout,
    params: &mut [f32],
    config: &BundleConfig,
    rms: f64,
) -> anyhow::Result<()> {
    let (start, rows) = fixed_goal_rows(layout, config, rms)?;
    params[start..start + rows.len()].copy_from_slice(&rows);
    Ok(())
}

/// Where the goal rows start in the flat parameters, and their [`goal_grid_rows`] values.
fn fixed_goal_rows(
    layout: &Layout,
    config: &BundleConfig,
    rms: f64,
) -> anyhow::Result<(usize, Vec<f32>)> {
    let n_embd = config.gpt.n_embd;
    let rows = goal_grid_rows(&config.goal_grid, n_embd, rms)?;
    let start = layout.wte + config.vocabulary.goal.start as usize * n_embd;
    Ok((start, rows))
}

/// The initial parameters of a fresh run, drawn from the seed in name order.
fn initial_params(
    layout: &Layout,
    config: &BundleConfig,
    opts: &GptTrainOptions,
) -> anyhow::Result<Vec<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let residual = 0.02 / (2.0 * config.gpt.n_layer as f32).sqrt();
    let mut params = vec![0f32; layout.len()];
    for entry in layout.entries_by_name() {
        let init = match (entry.name.as_str(), entry.shape.len()) {
            (n, 1) if n.ends_with("bias") => Init::Zero,
            (_, 1) => Init::One,
            (n, _) if n.ends_with("c_proj.weight") => Init::Normal(residual),
            ("wpe.weight", _) => Init::Normal(0.01),
            _ => Init::Normal(0.02),
        };
        let range = entry.range();
        params[range.clone()].copy_from_slice(&init_values(init, range.len(), &mut rng));
    }
    if opts.goal_init != GoalInit::Random {
        init_goal_rows(layout, &mut params, config, opts.goal_rms)?;
    }
    Ok(params)
}

/// The optimiser state file's tensor names for the moments of parameter `name`.
fn moment_names(name: &str) -> [String; 2] {
    [
        format!("first_moment.{name}"),
        format!("second_moment.{name}"),
    ]
}

fn save_optimizer(layout: &Layout, optimizer: &AdamW, path: &Path) -> anyhow::Result<()> {
    let first = layout.tensors(&optimizer.first_moment)?;
    let second = layout.tensors(&optimizer.second_moment)?;
    let mut tensors = HashMap::new();
    for (name, tensor) in first {
        tensors.insert(moment_names(&name)[0].clone(), tensor);
    }
    for (name, tensor) in second {
        tensors.insert(moment_names(&name)[1].clone(), tensor);
    }
    save_tensors(path, &tensors)
}

/// The moments saved by [`save_optimizer`], or None for a checkpoint without them (written
/// before they were saved).
fn load_optimizer(
    layout: &Layout,
    params: AdamWParams,
    step: u64,
    path: &Path,
) -> anyhow::Result<Option<AdamW>> {
    if !path.is_file() || step == 0 {
        return Ok(None);
    }
    let saved = read_finite_tensors(path, &Device::Cpu)?;
    let part = |k: usize| -> anyhow::Result<Vec<f32>> {
        let renamed: HashMap<String, Tensor> = layout
            .entries_by_name()
            .iter()
            .filter_map(|e| {
                let key = &moment_names(&e.name)[k];
                saved.get(key).map(|t| (e.name.clone(), t.clone()))
            })
            .collect();
        layout.flatten(&renamed, &path.display().to_string())
    };
    Ok(Some(AdamW {
        params,
        step,
        first_moment: part(0)?,
        second_moment: part(1)?,
    }))
}

/// Where a run's GPT weights come from.
#[derive(Debug, Clone, Copy)]
pub enum GptStart<'a> {
    /// Seeded initialisation.
    Fresh,
    /// The checkpoint in `out`, continued up to the run's steps (fresh when there is none).
    Resume,
    /// The weights of another bundle or checkpoint directory (its `gpt2.safetensors`, of the
    /// run's shape), with a schedule and optimiser moments of the run's own.
    From(&'a Path),
}

/// Trains the GPT-2 of `setup` from `start`, writing checkpoints to `out`.
pub fn train_gpt(
    setup: &GptSetup,
    train: &[Sequence],
    val: &[Sequence],
    opts: &GptTrainOptions,
    out: &Path,
    start: GptStart<'_>,
) -> anyhow::Result<GptReport> {
    train_gpt_until(setup, train, val, opts, out, start, opts.steps)
}

/// [`train_gpt`] stopping after step `stop_at` (at most `opts.steps`), as a run killed there
/// would after its checkpoint.
fn train_gpt_until(
    setup: &GptSetup,
    train: &[Sequence],
    val: &[Sequence],
    opts: &GptTrainOptions,
    out: &Path,
    start: GptStart<'_>,
    stop_at: usize,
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
    let layout = Layout::new(&cfg)?;
    let adam_params = AdamWParams {
        weight_decay: opts.weight_decay,
        ..Default::default()
    };
    let state_path = out.join(STATE_FILE);
    let resuming = matches!(start, GptStart::Resume) && state_path.is_file();
    let (mut state, params, optimizer) = if resuming {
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
        let tensors = read_finite_tensors(&path, &Device::Cpu)?;
        let params = layout.flatten(&tensors, &path.display().to_string())?;
        let optimizer = load_optimizer(
            &layout,
            adam_params,
            state.optimizer_step,
            &out.join(OPTIMIZER_FILE),
        )?;
        (state, params, optimizer)
    } else {
        let state = GptState {
            kind: "gpt".into(),
            step: 0,
            options: opts.clone(),
            train_loss: None,
            val_loss: None,
            val_loss_per_task: BTreeMap::new(),
            history: Vec::new(),
            tokens_seen: 0,
            elapsed_s: 0.0,
            optimizer_step: 0,
            note: format!(
                "Loss on answer tokens only. The AdamW moments are in {OPTIMIZER_FILE}, so a \
                 resumed run continues exactly.{}",
                match start {
                    GptStart::From(dir) => format!(
                        " Started from the weights of {} (--init-from), steps counted from 0.",
                        dir.display()
                    ),
                    GptStart::Fresh | GptStart::Resume => String::new(),
                }
            ),
        };
        let params = match start {
            GptStart::From(dir) => weights_to_start_from(dir, setup, &layout, out)?,
            GptStart::Fresh | GptStart::Resume => initial_params(&layout, &setup.config, opts)?,
        };
        (state, params, Some(AdamW::new(layout.len(), adam_params)))
    };
    state.options = opts.clone();
    let resumed_at = state.step;
    // A checkpoint without moments restarts them; a short re-warm-up keeps the first
    // updates (normalised by a nearly empty second moment) from being too large.
    let rewarm = if optimizer.is_none() && resumed_at > 0 {
        20.min(opts.warmup.max(1))
    } else {
        0
    };
    let mut optimizer = optimizer.unwrap_or_else(|| AdamW::new(layout.len(), adam_params));
    let fixed_rows = match opts.goal_init {
        GoalInit::FixedGrid => Some(fixed_goal_rows(&layout, &setup.config, opts.goal_rms)?),
        GoalInit::Random | GoalInit::Grid => None,
    };
    if let (GptStart::From(dir), Some((start, rows))) = (start, &fixed_rows) {
        // Overwriting other rows after every step would not continue the source's model.
        if params[*start..*start + rows.len()] != rows[..] {
            anyhow::bail!(
                "{}: its goal rows are not the fixed grid of --goal-rms {} (give the goal \
                 options it was trained with)",
                dir.display(),
                opts.goal_rms
            );
        }
    }
    let mut engine = FastGpt::new(layout, params, default_threads())?;
    let pad = setup.config.vocabulary.end_of_text.id;
    let val_subset = validation_subset(val, opts.val_per_task, opts.seed);
    let mut sampler = Sampler::new(train, opts.batch, opts.seed ^ 2, &opts.task_weights)?;
    let progress = Progress::new(opts.steps as u64, resumed_at as u64, opts.quiet);
    let elapsed_before = state.elapsed_s;
    let (mut acc, mut acc_n, mut run_tokens) = (0f64, 0usize, 0u64);
    let stop_at = stop_at.min(opts.steps);
    while state.step < stop_at {
        let step = state.step;
        let mut lr = learning_rate(step, opts.steps, opts.warmup, opts.lr, 0.1);
        if step - resumed_at < rewarm {
            lr *= (step - resumed_at + 1) as f64 / rewarm as f64;
        }
        let batch = make_batch(sampler.batch_at(step), pad);
        let value = engine.loss_and_gradients(&batch)?;
        if !value.is_finite() {
            anyhow::bail!("the loss became {value} at step {step} (lower --lr)");
        }
        engine.clip_gradients(1.0)?;
        engine.apply(&mut optimizer, lr);
        if let Some((start, rows)) = &fixed_rows {
            engine.overwrite(*start, rows);
        }
        acc += f64::from(value);
        acc_n += 1;
        state.tokens_seen += batch.rows() as u64;
        run_tokens += batch.rows() as u64;
        state.step += 1;
        state.optimizer_step = optimizer.step;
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
            let (v, per_task) = evaluate(&mut engine, &val_subset, opts.batch, pad)?;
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
            save_checkpoint(setup, &engine, &optimizer, &state, out)?;
        }
    }
    progress.finish();
    if !out.join(GPT_FILE).is_file() {
        save_checkpoint(setup, &engine, &optimizer, &state, out)?;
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

/// The GPT weights of `dir` for a run of `setup` into `out`: the same model and vocabulary,
/// and `out` not holding a run already (that one continues with `--resume`).
fn weights_to_start_from(
    dir: &Path,
    setup: &GptSetup,
    layout: &Layout,
    out: &Path,
) -> anyhow::Result<Vec<f32>> {
    if out.join(STATE_FILE).is_file() {
        anyhow::bail!(
            "{} already holds a run: continue it with --resume",
            out.display()
        );
    }
    let saved = motionglot_core::model::bundle::read_config(
        &dir.join(motionglot_core::model::bundle::CONFIG_FILE),
    )?;
    if saved.gpt != setup.config.gpt || saved.vocabulary != setup.config.vocabulary {
        anyhow::bail!(
            "{}: its model or vocabulary differs from this run's",
            dir.display()
        );
    }
    let path = dir.join(GPT_FILE);
    let tensors = read_finite_tensors(&path, &Device::Cpu)?;
    layout.flatten(&tensors, &path.display().to_string())
}

/// Writes the bundle, then the optimiser moments, then the state that points at both.
fn save_checkpoint(
    setup: &GptSetup,
    engine: &FastGpt,
    optimizer: &AdamW,
    state: &GptState,
    out: &Path,
) -> anyhow::Result<()> {
    let layout = engine.layout();
    let parts = BundleParts {
        config: setup.config.clone(),
        tokenizer: setup.tokenizer.clone(),
        gpt: layout.tensors(engine.params())?,
        human_vqvae: setup.human_vqvae.clone(),
        robot_vqvae: setup.robot_vqvae.clone(),
    };
    parts.write(out)?;
    save_optimizer(layout, optimizer, &out.join(OPTIMIZER_FILE))?;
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

    /// `count` one-token sequences of each task.
    fn sequences_of(tasks: &[Task], count: usize) -> Vec<Sequence> {
        tasks
            .iter()
            .flat_map(|&task| {
                (0..count).map(move |i| Sequence {
                    task,
                    ids: vec![i as u32, 1],
                    prompt_len: 1,
                })
            })
            .collect()
    }

    fn drawn_share(sampler: &mut Sampler, task: Task, steps: usize) -> f64 {
        let drawn: Vec<Task> = (0..steps)
            .flat_map(|step| {
                sampler
                    .batch_at(step)
                    .iter()
                    .map(|s| s.task)
                    .collect::<Vec<_>>()
            })
            .collect();
        drawn.iter().filter(|&&t| t == task).count() as f64 / drawn.len() as f64
    }

    #[test]
    fn task_weights_set_how_often_a_task_is_drawn() {
        let tasks = [Task::Robot, Task::Human, Task::Goal];
        let seqs = sequences_of(&tasks, 5);
        let uniform = BTreeMap::new();
        let mut plain = Sampler::new(&seqs, 8, 3, &uniform).unwrap();
        let share = drawn_share(&mut plain, Task::Robot, 400);
        assert!((share - 1.0 / 3.0).abs() < 0.03, "{share}");
        // Robot 3, goal 1 (not named), human 1: three fifths robot.
        let weights = BTreeMap::from([("robot".to_owned(), 3.0), ("human".to_owned(), 1.0)]);
        let mut weighted = Sampler::new(&seqs, 8, 3, &weights).unwrap();
        let share = drawn_share(&mut weighted, Task::Robot, 400);
        assert!((share - 0.6).abs() < 0.03, "{share}");
        assert_eq!(
            weighted.batch_at(17).to_vec(),
            Sampler::new(&seqs, 8, 3, &weights)
                .unwrap()
                .batch_at(17)
                .to_vec(),
            "a step's batch depends on the seed and the step only"
        );
        for bad in [("robot", 0.0), ("robot", f64::NAN), ("walking", 1.0)] {
            let weights = BTreeMap::from([(bad.0.to_owned(), bad.1)]);
            assert!(Sampler::new(&seqs, 8, 3, &weights).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn grid_goal_rows_make_neighbouring_cells_alike() {
        let grid = GoalGrid::default();
        let n = 192;
        let rows = goal_grid_rows(&grid, n, 0.02).unwrap();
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

    /// The largest difference between the goal rows of a bundle trained with `goal_init`
    /// for `steps` and the grid encoding.
    fn goal_rows_drift(goal_init: GoalInit, steps: usize) -> f32 {
        let (setup, seqs) = setup();
        let dir = tempfile::tempdir().unwrap();
        // Not the default RMS, so that the option is seen to reach the rows.
        let opts = GptTrainOptions {
            goal_init,
            goal_rms: 0.1,
            ..options(steps)
        };
        train_gpt(&setup, &seqs, &seqs, &opts, dir.path(), GptStart::Fresh).unwrap();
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
        let expected = goal_grid_rows(&config.goal_grid, config.gpt.n_embd, opts.goal_rms).unwrap();
        let got: Vec<f32> = wte
            .narrow(0, goal.start as usize, goal.count as usize)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        got.iter()
            .zip(&expected)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max)
    }

    #[test]
    fn grid_goal_init_sets_only_the_goal_rows() {
        // One optimiser step moves the rows a little, not away from the encoding.
        let diff = goal_rows_drift(GoalInit::Grid, 1);
        assert!(diff > 0.0 && diff < 0.01, "{diff}");
    }

    #[test]
    fn fixed_grid_goal_rows_stay_the_encoding() {
        assert_eq!(goal_rows_drift(GoalInit::FixedGrid, 3), 0.0);
    }

    #[test]
    fn training_lowers_the_loss_and_writes_a_loadable_bundle() {
        let (setup, seqs) = setup();
        let dir = tempfile::tempdir().unwrap();
        let report = train_gpt(
            &setup,
            &seqs,
            &seqs,
            &options(30),
            dir.path(),
            GptStart::Fresh,
        )
        .unwrap();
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
        train_gpt(
            &setup,
            &seqs,
            &seqs,
            &options(10),
            dir.path(),
            GptStart::Fresh,
        )
        .unwrap();
        let report = train_gpt(
            &setup,
            &seqs,
            &seqs,
            &options(20),
            dir.path(),
            GptStart::Resume,
        )
        .unwrap();
        assert_eq!(report.step, 20);
        let state: GptState = read_json(&dir.path().join(STATE_FILE)).unwrap();
        assert_eq!(state.history.len(), 2);
        // A model of another shape is refused.
        let (mut other, _) = (setup.clone(), ());
        other.config.gpt.n_embd = 64;
        assert!(train_gpt(
            &other,
            &seqs,
            &seqs,
            &options(30),
            dir.path(),
            GptStart::Resume
        )
        .is_err());
    }

    /// A run from another checkpoint starts from its weights (at learning rate 0 it keeps
    /// them) with a schedule of its own.
    #[test]
    fn a_run_from_another_checkpoint_starts_from_its_weights() {
        let (setup, seqs) = setup();
        let (source, tuned) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        train_gpt(
            &setup,
            &seqs,
            &seqs,
            &options(10),
            source.path(),
            GptStart::Fresh,
        )
        .unwrap();
        let still = GptTrainOptions {
            lr: 0.0,
            ..options(3)
        };
        let from = GptStart::From(source.path());
        let report = train_gpt(&setup, &seqs, &seqs, &still, tuned.path(), from).unwrap();
        assert_eq!(report.step, 3);
        let read = |dir: &Path| read_finite_tensors(&dir.join(GPT_FILE), &Device::Cpu).unwrap();
        let (a, b) = (read(source.path()), read(tuned.path()));
        let values = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (name, tensor) in &a {
            assert_eq!(values(tensor), values(&b[name]), "{name}");
        }
        // A folder holding a run already is continued with Resume, not overwritten.
        let again = train_gpt(&setup, &seqs, &seqs, &still, tuned.path(), from);
        assert!(format!("{:#}", again.unwrap_err()).contains("--resume"));
        // So are weights of another model, and goal rows the run would overwrite.
        let mut other = setup.clone();
        other.config.gpt.n_layer += 1;
        let fresh = tempfile::tempdir().unwrap();
        assert!(train_gpt(&other, &seqs, &seqs, &still, fresh.path(), from).is_err());
        let fixed = GptTrainOptions {
            goal_init: GoalInit::FixedGrid,
            ..still
        };
        assert!(train_gpt(&setup, &seqs, &seqs, &fixed, fresh.path(), from).is_err());
    }

    /// A resumed run repeats an uninterrupted one bit for bit: parameters, moments and
    /// batches all carry over.
    #[test]
    fn a_resumed_run_continues_exactly() {
        let (setup, seqs) = setup();
        let (straight, resumed) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let opts = options(20);
        train_gpt(
            &setup,
            &seqs,
            &seqs,
            &opts,
            straight.path(),
            GptStart::Fresh,
        )
        .unwrap();
        train_gpt_until(
            &setup,
            &seqs,
            &seqs,
            &opts,
            resumed.path(),
            GptStart::Fresh,
            10,
        )
        .unwrap();
        let state: GptState = read_json(&resumed.path().join(STATE_FILE)).unwrap();
        assert_eq!((state.step, state.optimizer_step), (10, 10));
        train_gpt(
            &setup,
            &seqs,
            &seqs,
            &opts,
            resumed.path(),
            GptStart::Resume,
        )
        .unwrap();
        for file in [GPT_FILE, OPTIMIZER_FILE] {
            let read = |dir: &Path| read_finite_tensors(&dir.join(file), &Device::Cpu).unwrap();
            let (a, b) = (read(straight.path()), read(resumed.path()));
            assert_eq!(a.len(), b.len());
            for (name, tensor) in &a {
                let values = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                assert_eq!(values(tensor), values(&b[name]), "{file}: {name}");
            }
        }
    }

    /// The flat initialisation draws what `seeded_init` drew on the candle model's variables.
    #[test]
    fn initial_parameters_follow_the_seeded_init_of_the_candle_model() {
        let (setup, _) = setup();
        let cfg = &setup.config.gpt;
        let layout = Layout::new(cfg).unwrap();
        let opts = options(1);
        let params = initial_params(&layout, &setup.config, &opts).unwrap();
        let varmap = candle_nn::VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
        motionglot_core::model::gpt2::Gpt2::load(vb, cfg).unwrap();
        let residual = 0.02 / (2.0 * cfg.n_layer as f32).sqrt();
        let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
        crate::train::seeded_init(&varmap, &mut rng, |name, shape| match (name, shape.len()) {
            (n, 1) if n.ends_with("bias") => Init::Zero,
            (_, 1) => Init::One,
            (n, _) if n.ends_with("c_proj.weight") => Init::Normal(residual),
            ("wpe.weight", _) => Init::Normal(0.01),
            _ => Init::Normal(0.02),
        })
        .unwrap();
        let expected = crate::train::snapshot(&varmap).unwrap();
        assert_eq!(layout.flatten(&expected, "candle").unwrap(), params);
    }

    /// Every parameter gets a gradient, and the attention weights' gradients match finite
    /// differences of the loss.
    #[test]
    fn every_parameter_gets_the_right_gradient() {
        let cfg = Config::with_shape(31, 16, 16, 1, 2);
        let layout = Layout::new(&cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut params = vec![0f32; layout.len()];
        for e in layout.entries_by_name() {
            let init = if e.name.contains("ln") && e.name.ends_with("weight") {
                Init::One
            } else {
                Init::Normal(0.5)
            };
            let range = e.range();
            params[range.clone()].copy_from_slice(&init_values(init, range.len(), &mut rng));
        }
        let batch = Batch {
            size: 1,
            time: 6,
            inputs: vec![1, 5, 9, 3, 7, 2],
            targets: vec![4, 11, 0, 30, 8, 13],
            scored: vec![true; 6],
        };
        let mut engine = FastGpt::new(layout.clone(), params.clone(), 1).unwrap();
        engine.loss_and_gradients(&batch).unwrap();
        let grads = engine.grads().to_vec();
        for e in layout.entries_by_name() {
            assert!(
                grads[e.range()].iter().any(|&g| g != 0.0),
                "no gradient for {}",
                e.name
            );
        }
        let attn = layout.entry("h.0.attn.c_attn.weight").unwrap().offset;
        // Query, key and value columns of a few input rows.
        for idx in [0usize, 20, 40, 48 * 5 + 3, 48 * 7 + 35] {
            let eps = 1e-2f32;
            let at = |delta: f32| {
                let mut p = params.clone();
                p[attn + idx] += delta;
                FastGpt::new(layout.clone(), p, 1)
                    .unwrap()
                    .loss(&batch)
                    .unwrap()
            };
            let numeric = (at(eps) - at(-eps)) / (2.0 * eps);
            let g = grads[attn + idx];
            let tol = 2e-2 * numeric.abs().max(g.abs()).max(1e-2);
            assert!((g - numeric).abs() < tol, "entry {idx}: {g} vs {numeric}");
        }
    }

    #[test]
    fn bad_sequences_are_rejected() {
        let (setup, mut seqs) = setup();
        seqs[0].ids.push(setup.config.gpt.vocab_size as u32);
        let dir = tempfile::tempdir().unwrap();
        assert!(train_gpt(
            &setup,
            &seqs,
            &seqs,
            &options(2),
            dir.path(),
            GptStart::Fresh
        )
        .is_err());
    }
}
