//! The `motionglot` command line. Commands print JSON on stdout; errors go to stderr with a
//! non-zero exit status.

mod bench;
mod bundle;
mod dataset;
mod eval;
mod load;
mod model_tools;
mod robot_client;
mod serve;
mod train;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "motionglot",
    version,
    about = "MotionGlot multi-embodiment motion generation"
)]
pub struct Cli {
    /// Log format on stderr (set the level with RUST_LOG, default info).
    #[arg(
        long,
        global = true,
        value_enum,
        default_value = "text",
        env = "MOTIONGLOT_LOG_FORMAT"
    )]
    pub log_format: LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    /// One JSON object per line, with the request span's fields.
    Json,
}

#[derive(Subcommand)]
enum Command {
    /// Create, import or inspect model bundles.
    #[command(subcommand)]
    Bundle(bundle::BundleCommand),
    /// Generate the synthetic training data.
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Continue a token sequence with a GPT-2 (an HF directory or a bundle).
    Lm(model_tools::LmArgs),
    /// Encode features to codes or decode codes with a T2M-GPT VQ-VAE checkpoint.
    #[command(subcommand)]
    Vq(model_tools::VqCommand),
    /// Motion conversions.
    #[command(subcommand)]
    Motion(model_tools::MotionCommand),
    /// Run one task on a bundle and print the decoded result.
    Generate(model_tools::GenerateArgs),
    /// Serve the HTTP API on a bundle.
    Serve(serve::ServeArgs),
    /// Stream a robot motion over gRPC and apply its commands at the control rate.
    RobotClient(robot_client::RobotClientArgs),
    /// Print the OpenAPI document (YAML).
    Openapi,
    /// Benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Train the VQ-VAEs (stage 1) and the GPT-2 (stage 2) on a synthetic dataset.
    #[command(subcommand)]
    Train(train::TrainCommand),
    /// Measure a bundle on held-out synthetic data with the paper's metrics.
    Eval(eval::EvalArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Bundle(cmd) => bundle::run(cmd),
        Command::Dataset(cmd) => dataset::run(cmd),
        Command::Lm(args) => model_tools::lm(args),
        Command::Vq(cmd) => model_tools::vq(cmd),
        Command::Motion(cmd) => model_tools::motion(cmd),
        Command::Generate(args) => model_tools::generate(args),
        Command::Serve(args) => serve::run(args),
        Command::RobotClient(args) => robot_client::run(args),
        Command::Openapi => {
            print!(
                "{}",
                motionglot_server::openapi::yaml().map_err(anyhow::Error::msg)?
            );
            Ok(())
        }
        Command::Bench(cmd) => bench::run(cmd),
        Command::Train(cmd) => train::run(cmd),
        Command::Eval(args) => eval::run(args),
    }
}

/// Prints a value as one line of JSON (an error, not a panic, when stdout is closed).
fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, value)?;
    writeln!(out)?;
    out.flush()?;
    Ok(())
}

/// Weight precision of the GPT's dense layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WeightDtype {
    F32,
    /// Half the memory traffic per decode step; activations stay f32.
    F16,
}

impl WeightDtype {
    pub fn dtype(self) -> candle_core::DType {
        match self {
            WeightDtype::F32 => candle_core::DType::F32,
            WeightDtype::F16 => candle_core::DType::F16,
        }
    }
}
