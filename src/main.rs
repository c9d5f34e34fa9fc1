//! The `motionglot` binary: logging set-up, then the command line.

use std::process::ExitCode;

use clap::Parser;
mod cli;

use cli::LogFormat;

fn main() -> ExitCode {
    // candle attaches a backtrace to every error when RUST_BACKTRACE is set, which buries the
    // message a user needs; panics keep their backtraces.
    default_env("RUST_LIB_BACKTRACE", || "0".to_string());
    pin_thread_count();
    shorten_idle_spinning();
    let cli = cli::Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(cli.default_log_filter()));
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match cli.log_format {
        LogFormat::Json => logs.json().with_current_span(true).init(),
        LogFormat::Text => logs.init(),
    }
    match cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

/// candle asks for its thread count on every matmul and elementwise op, and without
/// RAYON_NUM_THREADS it counts the physical cores by parsing /proc/cpuinfo each time: a third
/// of a small model's decode step. Counting once, before any thread starts, keeps the same
/// default at the cost of one environment lookup per op.
fn pin_thread_count() {
    default_env("RAYON_NUM_THREADS", || {
        candle_core::utils::get_num_threads().to_string()
    });
}

/// candle's worker threads spin up to 25,000 pause instructions before they sleep, waiting for
/// the next parallel op. A pause takes ~140 cycles on Skylake-class cores, so between two ops
/// of a decode step a worker burns up to ~1.7 ms of a core that the server's network threads
/// need. 2,000 spins still bridge the gap between the ops of one step: with it the shipped
/// model served 10-17 % more requests/s at concurrency 1 and 8 on a 2-core Skylake VM.
fn shorten_idle_spinning() {
    default_env("CANDLE_BARRIER_POOL_SPIN_LIMIT", || "2000".to_string());
}

/// Sets `var` unless the user did; called before any thread starts.
fn default_env(var: &str, value: impl FnOnce() -> String) {
    if std::env::var_os(var).is_none() {
        std::env::set_var(var, value());
    }
}
