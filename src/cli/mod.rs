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
mod soak;
mod train;

use clap::{Parser, Subcommand};
use motionglot_core::model::bundle::{ModelBundle, DEFAULT_BUNDLE};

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

impl Cli {
    /// The log filter when RUST_LOG is unset: info, except the engine's per-request lines
    /// for commands that run thousands of requests.
    pub fn default_log_filter(&self) -> &'static str {
        match self.command {
            Command::Eval(_) => "info,motionglot_core::engine=warn",
            _ => "info",
        }
    }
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
    /// Print the OpenAPI document (YAML) with a bundle's limits.
    Openapi(OpenapiArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Train the VQ-VAEs (stage 1) and the GPT-2 (stage 2) on a synthetic dataset.
    #[command(subcommand)]
    Train(train::TrainCommand),
    /// Measure a bundle on held-out synthetic data with the paper's metrics.
    Eval(eval::EvalArgs),
}

#[derive(clap::Args)]
pub struct OpenapiArgs {
    #[arg(long, default_value = DEFAULT_BUNDLE, env = "MOTIONGLOT_BUNDLE")]
    bundle: std::path::PathBuf,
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
        Command::Openapi(args) => {
            let bundle = ModelBundle::load(&args.bundle, &candle_core::Device::Cpu)?;
            let limits = motionglot_server::openapi::BundleLimits::of(&bundle)?;
            print!(
                "{}",
                motionglot_server::openapi::yaml(&limits).map_err(anyhow::Error::msg)?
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

/// The weights `serve` runs by default, and so what the benchmarks measure unless told
/// otherwise: `eval --dtype q8_0` stays within 1.4 points of f32 on the shipped model.
const SERVING_DTYPE: &str = "q8_0";

/// How the GPT's weights are stored (see `motionglot_core::model::gpt2::Weights`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WeightDtype {
    /// The reference: HF parity.
    F32,
    /// Dense layers in half precision.
    F16,
    /// 8-bit ggml blocks for the dense layers and the LM head.
    #[value(name = "q8_0")]
    Q8_0,
    /// 4-bit ggml k-quants (layers narrower than 256 stay f32).
    #[value(name = "q4k")]
    Q4K,
}

impl WeightDtype {
    pub fn weights(self) -> motionglot_core::model::gpt2::Weights {
        use motionglot_core::model::gpt2::Weights;
        match self {
            WeightDtype::F32 => Weights::F32,
            WeightDtype::F16 => Weights::F16,
            WeightDtype::Q8_0 => Weights::Q8_0,
            WeightDtype::Q4K => Weights::Q4K,
        }
    }
}
