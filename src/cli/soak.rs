//! `motionglot bench soak`: mixed REST, REST + server-sent events and gRPC robot-stream load on a
//! running server for a given time, reporting errors, latency percentiles per window and the
//! server's resident memory over time.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use serde_json::json;

use super::load::{one_request, one_stream, percentiles, Command, Shape};
use super::print_json;
use motionglot_server::grpc::pb::motion_glot_service_client::MotionGlotServiceClient;

#[derive(Args)]
pub struct SoakArgs {
    /// The server's HTTP base, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    url: String,
    /// The server's gRPC address, e.g. http://127.0.0.1:50051.
    #[arg(long)]
    grpc_url: String,
    /// The server's process id, to read its resident memory from /proc.
    #[arg(long)]
    pid: Option<u32>,
    /// How long to drive load, in seconds.
    #[arg(long, default_value_t = 1800)]
    duration_s: u64,
    /// Seconds per report line.
    #[arg(long, default_value_t = 60)]
    window_s: u64,
    /// Clients in a closed loop; each cycles through REST, SSE and gRPC streams.
    #[arg(long, default_value_t = 8)]
    concurrency: usize,
    /// Answer length limit of each request, in tokens.
    #[arg(long, default_value_t = 48)]
    max_tokens: usize,
}

const COMMANDS: [&str; 4] = [
    "walk forward, then turn left",
    "happily walk backward for two meters",
    "turn right",
    "side-step to the left slowly",
];

/// Latencies (ms) and errors of the current window.
#[derive(Default)]
struct Window {
    latencies: Vec<f64>,
    errors: usize,
}

fn rss_mib(pid: Option<u32>) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{}/status", pid?)).ok()?;
    let kib: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib / 1024.0)
}

pub fn run(args: SoakArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(drive(args))
}

async fn drive(args: SoakArgs) -> anyhow::Result<()> {
    let base = args.url.trim_end_matches('/').to_string();
    let grpc = MotionGlotServiceClient::connect(args.grpc_url.clone())
        .await
        .with_context(|| format!("connecting to {}", args.grpc_url))?;
    let client = reqwest::Client::new();
    let window = Arc::new(Mutex::new(Window::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let seeds = Arc::new(AtomicU64::new(0));
    let mut workers = Vec::new();
    for worker in 0..args.concurrency.max(1) {
        let (client, base, mut grpc) = (client.clone(), base.clone(), grpc.clone());
        let (window, stop, seeds, max_tokens) =
            (window.clone(), stop.clone(), seeds.clone(), args.max_tokens);
        let shape = Shape {
            max_tokens,
            best_of: 1,
        };
        workers.push(tokio::spawn(async move {
            let mut turn = worker;
            while !stop.load(Ordering::Relaxed) {
                let seed = seeds.fetch_add(1, Ordering::Relaxed);
                let command = Command::Text(COMMANDS[turn % COMMANDS.len()].to_string());
                let result = match turn % 3 {
                    0 => one_request(&client, &base, &command, shape, seed, false).await,
                    1 => one_request(&client, &base, &command, shape, seed, true).await,
                    _ => one_stream(&mut grpc, &command, max_tokens, seed).await,
                };
                let mut w = window.lock().unwrap_or_else(|e| e.into_inner());
                match result {
                    Ok(timing) => w.latencies.push(timing.total.as_secs_f64() * 1e3),
                    Err(e) => {
                        w.errors += 1;
                        tracing::warn!("soak request failed: {e:#}");
                    }
                }
                turn += 1;
            }
        }));
    }
    let started = Instant::now();
    let (mut requests, mut errors) = (0usize, 0usize);
    let mut first_rss = None;
    let mut last_rss = None;
    while started.elapsed() < Duration::from_secs(args.duration_s) {
        tokio::time::sleep(Duration::from_secs(args.window_s.max(1))).await;
        let mut w = std::mem::take(&mut *window.lock().unwrap_or_else(|e| e.into_inner()));
        requests += w.latencies.len();
        errors += w.errors;
        let rss = rss_mib(args.pid);
        first_rss = first_rss.or(rss);
        last_rss = rss.or(last_rss);
        print_json(&json!({
            "t_s": started.elapsed().as_secs(),
            "requests": w.latencies.len(),
            "errors": w.errors,
            "requests_per_s": w.latencies.len() as f64 / args.window_s.max(1) as f64,
            "latency_ms": percentiles(&mut w.latencies),
            "rss_mib": rss,
        }))?;
    }
    stop.store(true, Ordering::Relaxed);
    for w in workers {
        w.await?;
    }
    let growth = first_rss
        .zip(last_rss)
        .map(|(first, last)| (last - first) / first * 100.0);
    print_json(&json!({
        "summary": true,
        "duration_s": started.elapsed().as_secs(),
        "requests": requests,
        "errors": errors,
        "rss_after_first_window_mib": first_rss,
        "rss_at_end_mib": last_rss,
        "rss_growth_percent": growth,
    }))
}
