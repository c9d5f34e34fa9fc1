//! `motionglot dataset build`: the synthetic training sets (see `motionglot_lab::data`).

use std::path::PathBuf;

use clap::{Args, Subcommand};

use super::print_json;
use motionglot_lab::data::{build_dataset, DatasetOptions, DatasetSize};

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Generate the robot, goal, human and question sets with train/val/test splits.
    Build(BuildArgs),
}

#[derive(Args)]
pub struct BuildArgs {
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 2024)]
    seed: u64,
    /// tiny (seconds, for tests), small, medium (the default model's) or full (~48k robot
    /// pairs, 14.6k human motions).
    #[arg(long, default_value = "full")]
    size: DatasetSize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

pub fn run(command: DatasetCommand) -> anyhow::Result<()> {
    match command {
        DatasetCommand::Build(args) => {
            let options = DatasetOptions {
                seed: args.seed,
                size: args.size,
            };
            let summary = build_dataset(&options, &args.out, !args.quiet)?;
            print_json(&summary)
        }
    }
}
