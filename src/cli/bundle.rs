//! `motionglot bundle`: random bundles for tests and benchmarks, import of real checkpoints, and
//! a bundle's summary.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use serde_json::json;

use super::print_json;
use motionglot_core::model::bundle::{ModelBundle, DEFAULT_BUNDLE};
use motionglot_core::model::import::{import, ImportSources, VqVaeSource};
use motionglot_core::model::presets::{random_bundle, Preset};

#[derive(Subcommand)]
pub enum BundleCommand {
    /// Write a new bundle with random weights and the published MotionGlot vocabulary.
    Init(InitArgs),
    /// Assemble a bundle from an HF GPT-2 directory and two T2M-GPT VQ-VAE checkpoints.
    Import(Box<ImportArgs>),
    /// Load and validate a bundle, and print what it holds.
    Info {
        #[arg(long, default_value = DEFAULT_BUNDLE, env = "MOTIONGLOT_BUNDLE")]
        bundle: PathBuf,
    },
}

#[derive(Args)]
pub struct InitArgs {
    /// Random weights (the only kind `init` makes; trained weights come from `train`).
    #[arg(long, required = true)]
    random: bool,
    #[arg(long, value_enum)]
    preset: Preset,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args)]
pub struct ImportArgs {
    /// HF GPT-2 directory: config.json, model.safetensors (and tokenizer.json, if it has one).
    #[arg(long)]
    gpt: PathBuf,
    /// A tokenizer.json to use instead of the GPT directory's.
    #[arg(long)]
    tokenizer: Option<PathBuf>,
    #[arg(long)]
    human_vqvae: PathBuf,
    #[arg(long)]
    human_arch: PathBuf,
    /// mean.npy of the human features (identity normalisation without it).
    #[arg(long)]
    human_mean: Option<PathBuf>,
    #[arg(long)]
    human_std: Option<PathBuf>,
    #[arg(long)]
    robot_vqvae: PathBuf,
    #[arg(long)]
    robot_arch: PathBuf,
    #[arg(long)]
    robot_mean: Option<PathBuf>,
    #[arg(long)]
    robot_std: Option<PathBuf>,
    #[arg(long, default_value = "imported")]
    name: String,
    #[arg(long)]
    out: PathBuf,
}

pub fn run(command: BundleCommand) -> anyhow::Result<()> {
    match command {
        BundleCommand::Init(args) => {
            let bundle = random_bundle(args.preset, args.seed)?.write(&args.out)?;
            print_json(&summary(&bundle))
        }
        BundleCommand::Import(args) => {
            let pair = |mean: &Option<PathBuf>, std: &Option<PathBuf>, what: &str| {
                if mean.is_none() != std.is_none() {
                    anyhow::bail!("--{what}-mean and --{what}-std go together");
                }
                if mean.is_none() {
                    eprintln!("warning: no --{what}-mean/--{what}-std: {what} features are used as they are");
                }
                Ok(())
            };
            pair(&args.human_mean, &args.human_std, "human")?;
            pair(&args.robot_mean, &args.robot_std, "robot")?;
            let args = *args;
            let sources = ImportSources {
                name: args.name,
                gpt_dir: args.gpt,
                tokenizer: args.tokenizer,
                human: VqVaeSource {
                    checkpoint: args.human_vqvae,
                    arch: args.human_arch,
                    mean: args.human_mean,
                    std: args.human_std,
                },
                robot: VqVaeSource {
                    checkpoint: args.robot_vqvae,
                    arch: args.robot_arch,
                    mean: args.robot_mean,
                    std: args.robot_std,
                },
            };
            let bundle = import(&sources)?.write(&args.out)?;
            print_json(&summary(&bundle))
        }
        BundleCommand::Info { bundle } => {
            let bundle = ModelBundle::load(&bundle, &candle_core::Device::Cpu)?;
            print_json(&summary(&bundle))
        }
    }
}

fn summary(bundle: &ModelBundle) -> serde_json::Value {
    let c = &bundle.config;
    json!({
        "dir": bundle.dir,
        "name": c.name,
        "text_vocabulary": c.text_vocabulary,
        "vocab_size": c.vocabulary.size,
        "gpt": {"n_layer": c.gpt.n_layer, "n_head": c.gpt.n_head, "n_embd": c.gpt.n_embd, "n_positions": c.gpt.n_positions},
        "human_vqvae": c.human_vqvae,
        "robot_vqvae": c.robot_vqvae,
        "synonyms": bundle.synonyms.len(),
        "known_words": bundle.synonyms.known_word_count(),
        "bytes": bundle.size_on_disk(),
    })
}
