//! The `motionglot` binary: logging set-up, then the command line.

use std::process::ExitCode;

use clap::Parser;
mod cli;

use cli::LogFormat;

fn main() -> ExitCode {
    // candle attaches a backtrace to every error when RUST_BACKTRACE is set, which buries the
    // message a user needs; panics keep their backtraces.
    if std::env::var_os("RUST_LIB_BACKTRACE").is_none() {
        std::env::set_var("RUST_LIB_BACKTRACE", "0");
    }
    pin_thread_count();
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
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let threads = candle_core::utils::get_num_threads();
        std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    }
}
