//! `motionglot train vqvae|gpt|export|grow|synonyms`: the training pipeline (see
//! `motionglot_lab::train`).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};

use super::print_json;
use motionglot_core::model::bundle::{
    self, BundleConfig, BundleParts, MotionConfig, TextVocabulary, FORMAT_VERSION,
};
use motionglot_core::model::gpt2;
use motionglot_core::model::template::{Task, TaskPrefixes, Template};
use motionglot_core::model::tokenizer::{extend_with_motion_tokens, TextCodec};
use motionglot_core::model::vocabulary::VocabLayout;
use motionglot_core::model::vqvae::{Activation, VqVaeConfig};
use motionglot_core::motion::robot::{velocities_to_flat, GoalGrid};
use motionglot_lab::data::{load_samples, HumanSample, QuestionSample, RobotSample, Split};
use motionglot_lab::train::corpus::{
    self, corpus_texts, motion_tokenizer, task_sequences, train_bpe,
};
use motionglot_lab::train::distractors::Distractors;
use motionglot_lab::train::gpt::{self, GoalInit, GptSetup, GptTrainOptions};
use motionglot_lab::train::vqvae::{self, MotionSet, VqTrainOptions};

#[derive(Subcommand)]
pub enum TrainCommand {
    /// Stage 1: train a motion VQ-VAE (T2M-GPT objective, EMA codebook with resets).
    Vqvae(VqArgs),
    /// Stage 2: train the GPT-2 on the six tasks; every checkpoint is a complete bundle.
    Gpt(GptArgs),
    /// Copy a stage-2 checkpoint into a clean bundle directory (validated on write).
    Export(ExportArgs),
    /// Write a deeper copy of a bundle or checkpoint that computes what it did (each layer
    /// followed by copies of itself with zero output projections), to train on with
    /// `train gpt --init-from`.
    Grow(GrowArgs),
    /// Write a bundle's synonyms.tsv (the thesaurus words its training texts never use, each
    /// with a synonym they do use: text prompts are rewritten with it) and known_words.txt
    /// (the words of those texts: other words without a synonym are left out of prompts).
    Synonyms(SynonymsArgs),
}

#[derive(Args)]
pub struct SynonymsArgs {
    #[arg(long)]
    bundle: PathBuf,
    /// The dataset whose train split the bundle's GPT was trained on.
    #[arg(long)]
    data: PathBuf,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Embodiment {
    Human,
    Robot,
}

#[derive(Args)]
pub struct VqArgs {
    #[arg(long, value_enum)]
    embodiment: Embodiment,
    /// A dataset directory written by `motionglot dataset build`.
    #[arg(long)]
    data: PathBuf,
    /// Checkpoint directory (created; holds vqvae.safetensors, ema.safetensors, state.json).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Training window in frames (a multiple of 4).
    #[arg(long, default_value_t = 64)]
    window: usize,
    #[arg(long, default_value_t = 5e-4)]
    lr: f64,
    #[arg(long, default_value_t = 100)]
    warmup: usize,
    #[arg(long, default_value_t = 1234)]
    seed: u64,
    /// Continue from the checkpoint in --out (if there is one) up to --steps.
    #[arg(long, conflicts_with = "init_from")]
    resume: bool,
    /// Start from the weights of this checkpoint directory (or bundle-style directory with a
    /// vqvae.safetensors), with a schedule of its own: a fine-tune.
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Train the decoder alone (with --init-from): every motion keeps its codes, so a GPT
    /// trained on them stays valid.
    #[arg(long, requires = "init_from")]
    decoder_only: bool,
    /// Weight of a term on the heading the decoded motion drifts to (the running sum of the
    /// root's yaw-velocity error; human only, 0: off).
    #[arg(long, default_value_t = 0.0)]
    heading_weight: f64,
    /// Weight of a term on the path the decoded root drifts from (the running sum of its
    /// ground-plane velocity error; human only, 0: off).
    #[arg(long, default_value_t = 0.0)]
    root_path_weight: f64,
    /// Codebook size (default: 256 human, 128 robot).
    #[arg(long)]
    nb_code: Option<usize>,
    /// Channels of the convolutions and of the codes (default: 128 human, 64 robot).
    #[arg(long)]
    width: Option<usize>,
    /// Residual blocks per stack.
    #[arg(long, default_value_t = 2)]
    depth: usize,
    /// Weight of an extra reconstruction term on the shoulder, elbow and wrist positions
    /// (human only; 0 is T2M-GPT's objective).
    #[arg(long, default_value_t = 0.0)]
    arm_weight: f64,
    /// The same on the knee, ankle and foot positions (human only).
    #[arg(long, default_value_t = 0.0)]
    leg_weight: f64,
    #[arg(long, default_value_t = 250)]
    val_every: usize,
    #[arg(long, default_value_t = 250)]
    checkpoint_every: usize,
    #[arg(long, default_value_t = 25)]
    log_every: usize,
    /// No progress bar or log lines.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
pub struct GptArgs {
    #[arg(long)]
    data: PathBuf,
    /// Stage-1 checkpoint directory of the human VQ-VAE.
    #[arg(long)]
    human_vqvae: PathBuf,
    /// Stage-1 checkpoint directory of the robot VQ-VAE.
    #[arg(long)]
    robot_vqvae: PathBuf,
    /// Checkpoint directory: a complete bundle plus train_state.json.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    #[arg(long, default_value_t = 100)]
    warmup: usize,
    #[arg(long, default_value_t = 0.01)]
    weight_decay: f64,
    #[arg(long, default_value_t = 1234)]
    seed: u64,
    /// Continue from the checkpoint in --out (its tokenizer and config) up to --steps.
    #[arg(long, conflicts_with = "init_from")]
    resume: bool,
    /// Start from the weights, tokenizer and config of this bundle or checkpoint directory
    /// (the shape options are then its own), with a schedule of this run's own.
    #[arg(long)]
    init_from: Option<PathBuf>,
    #[arg(long, default_value_t = 4)]
    n_layer: usize,
    #[arg(long, default_value_t = 192)]
    n_embd: usize,
    #[arg(long, default_value_t = 6)]
    n_head: usize,
    #[arg(long, default_value_t = 256)]
    n_positions: usize,
    /// Size of the compact text BPE (256 bytes + merges).
    #[arg(long, default_value_t = 1024)]
    text_vocab: usize,
    #[arg(long, default_value = "motionglot-tiny")]
    name: String,
    #[arg(long, default_value_t = 250)]
    val_every: usize,
    #[arg(long, default_value_t = 250)]
    checkpoint_every: usize,
    #[arg(long, default_value_t = 25)]
    log_every: usize,
    /// Validation sequences per task.
    #[arg(long, default_value_t = 48)]
    val_per_task: usize,
    /// Initial goal-cell token embeddings of a fresh run: random or grid (a Fourier encoding
    /// of the cell centre).
    #[arg(long, value_enum, default_value_t = GoalInit::Random)]
    goal_init: GoalInit,
    /// RMS of the grid goal rows (0.02 is the other rows' initial scale; trained rows grow to
    /// about 0.09 on the shipped shape, fixed ones do not).
    #[arg(long, default_value_t = 0.02)]
    goal_rms: f64,
    /// How often a task's sequences are drawn relative to the others, as TASK=WEIGHT
    /// (repeatable; tasks: robot, human, goal, answer, caption-human, caption-robot; a task
    /// not named weighs 1).
    #[arg(long = "task-weight", value_parser = parse_task_weight)]
    task_weights: Vec<(String, f64)>,
    /// Share of the training text-to-robot and text-to-human prompts that also appear with one
    /// or two nouns of things inserted (WordNet artifacts, foods, animals, ... that no training
    /// text uses; the same motion), so that the model learns to pass over words that say
    /// nothing about motion (0: none).
    #[arg(long, default_value_t = 0.0, value_parser = parse_share)]
    distractor_share: f64,
    #[arg(long)]
    quiet: bool,
}

fn parse_share(arg: &str) -> Result<f64, String> {
    let share: f64 = arg
        .trim()
        .parse()
        .map_err(|_| format!("{arg:?} is not a number"))?;
    if !(0.0..=1.0).contains(&share) {
        return Err(format!("{arg:?}: a share lies between 0 and 1"));
    }
    Ok(share)
}

fn parse_task_weight(arg: &str) -> Result<(String, f64), String> {
    let (task, weight) = arg
        .split_once('=')
        .ok_or_else(|| format!("{arg:?}: expected TASK=WEIGHT"))?;
    let task: Task = task.trim().parse().map_err(|e| format!("{e}"))?;
    let weight: f64 = weight
        .trim()
        .parse()
        .map_err(|_| format!("{arg:?}: the weight is not a number"))?;
    if !(weight.is_finite() && weight > 0.0) {
        return Err(format!("{arg:?}: the weight must be positive"));
    }
    Ok((task.name().to_owned(), weight))
}

#[derive(Args)]
pub struct GrowArgs {
    /// A bundle or stage-2 checkpoint directory.
    #[arg(long)]
    checkpoint: PathBuf,
    #[arg(long)]
    out: PathBuf,
    /// Layers of the grown GPT (at least the checkpoint's).
    #[arg(long)]
    n_layer: usize,
}

#[derive(Args)]
pub struct ExportArgs {
    /// A stage-2 checkpoint directory.
    #[arg(long)]
    checkpoint: PathBuf,
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    name: Option<String>,
    #[arg(long)]
    description: Option<String>,
    /// The dataset the GPT was trained on: also writes the bundle's synonyms.tsv and
    /// known_words.txt (as `train synonyms` does).
    #[arg(long)]
    data: Option<PathBuf>,
}

pub fn run(command: TrainCommand) -> anyhow::Result<()> {
    match command {
        TrainCommand::Vqvae(args) => train_vq(args),
        TrainCommand::Gpt(args) => train_gpt(args),
        TrainCommand::Export(args) => export(args),
        TrainCommand::Grow(args) => grow(args),
        TrainCommand::Synonyms(args) => {
            let (synonyms, known_words) = write_synonyms(&args.bundle, &args.data)?;
            print_json(&serde_json::json!({
                "bundle": args.bundle,
                "synonyms": synonyms,
                "known_words": known_words,
            }))
        }
    }
}

fn human_motions(data: &Path, split: Split) -> anyhow::Result<MotionSet> {
    let mut motions: Vec<Vec<f32>> = load_samples::<HumanSample>(data, split)?
        .into_iter()
        .map(|s| s.features)
        .collect();
    motions.extend(
        load_samples::<QuestionSample>(data, split)?
            .into_iter()
            .map(|s| s.features),
    );
    Ok(MotionSet { dim: 263, motions })
}

fn robot_motions(data: &Path, split: Split) -> anyhow::Result<MotionSet> {
    let motions = load_samples::<RobotSample>(data, split)?
        .iter()
        .map(|s| velocities_to_flat(&s.velocities))
        .collect();
    Ok(MotionSet { dim: 3, motions })
}

fn train_vq(args: VqArgs) -> anyhow::Result<()> {
    let (input_dim, nb_code, width) = match args.embodiment {
        Embodiment::Human => (263, 256, 128),
        Embodiment::Robot => (3, 128, 64),
    };
    let width = args.width.unwrap_or(width);
    let cfg = VqVaeConfig {
        input_dim,
        nb_code: args.nb_code.unwrap_or(nb_code),
        code_dim: width,
        output_emb_width: width,
        width,
        depth: args.depth,
        down_t: 2,
        stride_t: 2,
        dilation_growth_rate: 3,
        activation: Activation::Relu,
    };
    let load = |split| match args.embodiment {
        Embodiment::Human => human_motions(&args.data, split),
        Embodiment::Robot => robot_motions(&args.data, split),
    };
    let train = load(Split::Train)?;
    let val = load(Split::Val)?;
    let opts = VqTrainOptions {
        steps: args.steps,
        batch: args.batch,
        window: args.window,
        arm_weight: args.arm_weight,
        leg_weight: args.leg_weight,
        heading_weight: args.heading_weight,
        root_path_weight: args.root_path_weight,
        decoder_only: args.decoder_only,
        lr: args.lr,
        warmup: args.warmup,
        seed: args.seed,
        val_every: args.val_every,
        checkpoint_every: args.checkpoint_every,
        log_every: args.log_every,
        quiet: args.quiet,
        ..Default::default()
    };
    let start = match (&args.init_from, args.resume) {
        (Some(dir), _) => vqvae::VqStart::From(dir),
        (None, true) => vqvae::VqStart::Resume,
        (None, false) => vqvae::VqStart::Fresh,
    };
    let report = vqvae::train_vqvae(&cfg, &train, &val, &opts, &args.out, start)?;
    print_json(&report)
}

fn train_gpt(args: GptArgs) -> anyhow::Result<()> {
    let human = vqvae::load_checkpoint(&args.human_vqvae)?;
    let robot = vqvae::load_checkpoint(&args.robot_vqvae)?;
    let resuming = args.resume && args.out.join(gpt::STATE_FILE).is_file();
    let start = match (&args.init_from, resuming) {
        (Some(dir), _) => gpt::GptStart::From(dir),
        (None, true) => gpt::GptStart::Resume,
        (None, false) => gpt::GptStart::Fresh,
    };
    let earlier = match start {
        gpt::GptStart::From(dir) => Some(dir),
        gpt::GptStart::Resume => Some(args.out.as_path()),
        gpt::GptStart::Fresh => None,
    };
    let (config, tokenizer) = if let Some(dir) = earlier {
        let (config, tokenizer) = read_config_and_tokenizer(dir)?;
        if config.human_vqvae != human.config || config.robot_vqvae != robot.config {
            anyhow::bail!(
                "{}: the checkpoint was trained with other VQ-VAE architectures",
                dir.display()
            );
        }
        (config, tokenizer)
    } else {
        let prefixes = TaskPrefixes::default();
        let texts = corpus_texts(&args.data, &prefixes)?;
        let bpe = train_bpe(&texts, args.text_vocab)?;
        let layout = VocabLayout::after_text(
            corpus::text_count(&bpe),
            human.config.nb_code as u32,
            robot.config.nb_code as u32,
            GoalGrid::default().cell_count(),
        );
        let tokenizer = extend_with_motion_tokens(bpe, &layout)?;
        let mut gpt = gpt2::Config::with_shape(
            layout.size as usize,
            args.n_positions,
            args.n_embd,
            args.n_layer,
            args.n_head,
        );
        gpt.eos_token_id = Some(layout.end_of_text.id);
        let config = BundleConfig {
            format_version: FORMAT_VERSION,
            name: args.name.clone(),
            description: "MotionGlot trained from scratch on the synthetic MotionGlot Server \
                          dataset (not motion capture, no real robot data); see README.md."
                .into(),
            text_vocabulary: TextVocabulary::CompactBpe,
            gpt,
            human_vqvae: human.config.clone(),
            robot_vqvae: robot.config.clone(),
            vocabulary: layout,
            prefixes,
            motion: MotionConfig::fitting(args.n_positions),
            goal_grid: GoalGrid::default(),
        };
        (config, tokenizer)
    };
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("bundle config: {e}"))?;
    let codec = TextCodec::new(tokenizer.clone())?;
    let template = Template::new(config.vocabulary.clone(), config.prefixes.clone());
    let human_tok = motion_tokenizer(&human.config, &human.tensors)?;
    let robot_tok = motion_tokenizer(&robot.config, &robot.tensors)?;
    let max_len = config.gpt.n_positions;
    let distractors = if args.distractor_share > 0.0 {
        let texts = corpus_texts(&args.data, &config.prefixes)?;
        Some(Distractors::excluding_words_of(
            &texts,
            args.distractor_share,
        ))
    } else {
        None
    };
    if let (Some(d), false) = (&distractors, args.quiet) {
        eprintln!("distractors: {} words", d.words.len());
    }
    let (train, train_stats) = task_sequences(
        &args.data,
        Split::Train,
        &template,
        &codec,
        &human_tok,
        &robot_tok,
        max_len,
        distractors.as_ref().map(|d| (d, args.seed)),
    )
    .context("building the training sequences")?;
    let (val, _) = task_sequences(
        &args.data,
        Split::Val,
        &template,
        &codec,
        &human_tok,
        &robot_tok,
        max_len,
        None,
    )
    .context("building the validation sequences")?;
    if !args.quiet {
        eprintln!(
            "corpus: {} training sequences {} ({} with distractors; dropped: {} too long, {} too \
             short), {} validation",
            train.len(),
            serde_json::to_string(&train_stats.per_task)?,
            train_stats.distracted,
            train_stats.too_long,
            train_stats.too_short,
            val.len()
        );
    }
    let setup = GptSetup {
        config,
        tokenizer,
        human_vqvae: human.tensors,
        robot_vqvae: robot.tensors,
    };
    let opts = GptTrainOptions {
        steps: args.steps,
        batch: args.batch,
        lr: args.lr,
        warmup: args.warmup,
        weight_decay: args.weight_decay,
        seed: args.seed,
        val_every: args.val_every,
        checkpoint_every: args.checkpoint_every,
        log_every: args.log_every,
        val_per_task: args.val_per_task,
        goal_init: args.goal_init,
        goal_rms: args.goal_rms,
        task_weights: args.task_weights.into_iter().collect(),
        quiet: args.quiet,
    };
    let report = gpt::train_gpt(&setup, &train, &val, &opts, &args.out, start)?;
    print_json(&report)
}

fn read_config_and_tokenizer(dir: &Path) -> anyhow::Result<(BundleConfig, tokenizers::Tokenizer)> {
    let config = bundle::read_config(&dir.join(bundle::CONFIG_FILE))?;
    let path = dir.join(bundle::TOKENIZER_FILE);
    let tokenizer = tokenizers::Tokenizer::from_file(&path)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    Ok((config, tokenizer))
}

/// The parts of the bundle or checkpoint in `dir`, as written there.
fn read_parts(dir: &Path) -> anyhow::Result<BundleParts> {
    let (config, tokenizer) = read_config_and_tokenizer(dir)?;
    let dev = candle_core::Device::Cpu;
    let read = |file: &str| bundle::read_finite_tensors(&dir.join(file), &dev);
    Ok(BundleParts {
        config,
        tokenizer,
        gpt: read(bundle::GPT_FILE)?,
        human_vqvae: read(bundle::HUMAN_VQVAE_FILE)?,
        robot_vqvae: read(bundle::ROBOT_VQVAE_FILE)?,
    })
}

fn grow(args: GrowArgs) -> anyhow::Result<()> {
    let mut parts = read_parts(&args.checkpoint)?;
    let from_layers = parts.config.gpt.n_layer;
    let (gpt, grown) =
        motionglot_lab::train::grow::deepen(&parts.gpt, &parts.config.gpt, args.n_layer)?;
    (parts.gpt, parts.config.gpt) = (gpt, grown);
    let written = parts.write(&args.out)?;
    // A bundle's synonyms and known words go with it: the grown model should read prompts as
    // it did.
    for file in [bundle::SYNONYMS_FILE, bundle::KNOWN_WORDS_FILE] {
        let from = args.checkpoint.join(file);
        if from.is_file() {
            std::fs::copy(&from, args.out.join(file))
                .with_context(|| format!("copying {}", from.display()))?;
        }
    }
    print_json(&serde_json::json!({
        "bundle": args.out,
        "from_layers": from_layers,
        "n_layer": written.config.gpt.n_layer,
        "bytes": written.size_on_disk(),
    }))
}

fn export(args: ExportArgs) -> anyhow::Result<()> {
    let mut parts = read_parts(&args.checkpoint)?;
    if let Some(name) = args.name {
        parts.config.name = name;
    }
    if let Some(description) = args.description {
        parts.config.description = description;
    }
    let written = parts.write(&args.out)?;
    let (synonyms, known_words) = match &args.data {
        Some(data) => {
            let (synonyms, known) = write_synonyms(&args.out, data)?;
            (Some(synonyms), Some(known))
        }
        None => (None, None),
    };
    print_json(&serde_json::json!({
        "bundle": args.out,
        "name": written.config.name,
        "vocab_size": written.config.gpt.vocab_size,
        "bytes": written.size_on_disk(),
        "synonyms": synonyms,
        "known_words": known_words,
    }))
}

/// Writes `bundle`'s synonyms.tsv and known_words.txt for the train texts of `data`, checks
/// that they read back as written, and returns the number of entries of each.
fn write_synonyms(bundle_dir: &Path, data: &Path) -> anyhow::Result<(usize, usize)> {
    use motionglot_core::model::synonyms::{KnownWords, Synonyms};
    let config = bundle::read_config(&bundle_dir.join(bundle::CONFIG_FILE))?;
    let texts = corpus_texts(data, &config.prefixes)?;
    let synonyms = motionglot_lab::data::thesaurus::synonyms_for(&texts);
    let known = KnownWords::from_texts(texts.iter().map(String::as_str));
    write_read_back(
        &bundle_dir.join(bundle::SYNONYMS_FILE),
        &synonyms,
        &synonyms.to_tsv(),
        Synonyms::read,
    )?;
    write_read_back(
        &bundle_dir.join(bundle::KNOWN_WORDS_FILE),
        &known,
        &known.to_text(),
        KnownWords::read,
    )?;
    Ok((synonyms.len(), known.len()))
}

/// Writes `text` (the form of `value`) to `path` and checks that `read` gives `value` back.
fn write_read_back<T: PartialEq, E: std::error::Error + Send + Sync + 'static>(
    path: &Path,
    value: &T,
    text: &str,
    read: impl Fn(&Path) -> Result<T, E>,
) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    let loaded = read(path).with_context(|| format!("reading back {}", path.display()))?;
    anyhow::ensure!(
        &loaded == value,
        "{} does not read back as written",
        path.display()
    );
    Ok(())
}
