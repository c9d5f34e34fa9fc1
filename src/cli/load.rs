//! `motionglot bench serve`: a bounded load test of the service at several concurrency levels:
//! plain REST requests, REST with server-sent events (time to the first token and motion chunk)
//! or gRPC robot streams (time to the first velocity chunk, stream throughput).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;
use futures_util::StreamExt;
use serde_json::json;

use super::print_json;
use motionglot_core::engine::batcher::{Engine, EngineConfig, DEFAULT_STREAM_START_PRIORITY};
use motionglot_core::model::bundle::{ModelBundle, DEFAULT_BUNDLE};
use motionglot_server::server::{serve, ServeOptions};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Protocol {
    /// POST /v1/robot/motion, one JSON answer.
    Rest,
    /// POST /v1/robot/motion with "stream": true (server-sent events).
    RestSse,
    /// gRPC StreamRobotMotion (pacing asap).
    GrpcStream,
}

#[derive(Args)]
pub struct LoadArgs {
    /// A running server (`http://host:port`, the gRPC address for grpc-stream); without it, one
    /// is started in-process on the bundle.
    #[arg(long)]
    url: Option<String>,
    #[arg(long, value_enum, default_value = "rest")]
    protocol: Protocol,
    #[arg(long, default_value = DEFAULT_BUNDLE, env = "MOTIONGLOT_BUNDLE")]
    bundle: PathBuf,
    /// Concurrency levels, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    concurrency: Vec<usize>,
    /// Requests per level (default: 4 x concurrency, at least 8).
    #[arg(long)]
    requests: Option<usize>,
    /// Answer length limit of each request, in tokens.
    #[arg(long, default_value_t = 48)]
    max_tokens: usize,
    /// Candidates per sample of each request, the best kept (`best_of`; REST text commands).
    #[arg(long, default_value_t = 1)]
    best_of: usize,
    #[arg(long, default_value = "walk forward, then turn left")]
    text: String,
    /// Send goal requests for this point "X,Y" (metres) instead of the text command.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    goal: Option<Vec<f32>>,
    /// With --goal: the requests' `replan_tokens` (0: open loop; default: the model's).
    #[arg(long, requires = "goal")]
    replan_tokens: Option<u32>,
    /// Precision of the GPT's dense-layer weights (in-process server only; default: the
    /// serving default).
    #[arg(long, value_enum, default_value = super::SERVING_DTYPE)]
    dtype: super::WeightDtype,
    /// The in-process server's `serve --stream-start-priority`.
    #[arg(long, default_value_t = DEFAULT_STREAM_START_PRIORITY)]
    stream_start_priority: f32,
    /// The in-process server's `serve --max-step-samples`.
    #[arg(long)]
    max_step_samples: Option<usize>,
    /// Give up on a level after this many seconds.
    #[arg(long, default_value_t = 600)]
    level_timeout_s: u64,
}

/// What each request of a load asks for.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Command {
    Text(String),
    Goal {
        x: f32,
        y: f32,
        replan_tokens: Option<u32>,
    },
}

impl Command {
    fn of(args: &LoadArgs) -> anyhow::Result<Self> {
        Ok(match args.goal.as_deref() {
            None => Command::Text(args.text.clone()),
            Some(&[x, y]) => Command::Goal {
                x,
                y,
                replan_tokens: args.replan_tokens,
            },
            Some(_) => bail!("--goal takes X,Y"),
        })
    }

    fn path(&self) -> &'static str {
        match self {
            Command::Text(_) => "/v1/robot/motion",
            Command::Goal { .. } => "/v1/robot/goal",
        }
    }

    fn body(&self, options: serde_json::Value, stream: bool) -> serde_json::Value {
        match self {
            Command::Text(text) => json!({"text": text, "stream": stream, "options": options}),
            Command::Goal {
                x,
                y,
                replan_tokens,
            } => {
                let mut body =
                    json!({"goal": {"x": x, "y": y}, "stream": stream, "options": options});
                if let Some(n) = replan_tokens {
                    body["replan_tokens"] = json!(n);
                }
                body
            }
        }
    }

    fn stream_request(&self) -> motionglot_server::grpc::pb::StreamRobotMotionRequest {
        use motionglot_server::grpc::pb;
        use pb::stream_robot_motion_request::Command as Wire;
        let (command, replan_tokens) = match self {
            Command::Text(text) => (Wire::Text(text.clone()), None),
            Command::Goal {
                x,
                y,
                replan_tokens,
            } => (Wire::Goal(pb::GoalPoint { x: *x, y: *y }), *replan_tokens),
        };
        pb::StreamRobotMotionRequest {
            command: Some(command),
            replan_tokens,
            ..Default::default()
        }
    }
}

pub(super) struct Timing {
    pub(super) total: Duration,
    first_token: Option<Duration>,
    first_chunk: Option<Duration>,
    tokens: usize,
}

pub fn run(args: LoadArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(drive(args))
}

async fn drive(args: LoadArgs) -> anyhow::Result<()> {
    let levels = args.concurrency.clone();
    let command = Command::of(&args)?;
    if args.best_of > 1 && (args.protocol != Protocol::Rest || args.goal.is_some()) {
        bail!("--best-of ranks the answers of plain REST text commands only");
    }
    let (base, bundle_name) = match &args.url {
        Some(url) => (url.trim_end_matches('/').to_string(), url.clone()),
        None => start_server(&args).await?,
    };
    let client = reqwest::Client::new();
    for &concurrency in &levels {
        if concurrency == 0 {
            bail!("--concurrency levels must be positive");
        }
        // One connection per stream client, as robots have: HTTP/2 would otherwise carry every
        // stream on one connection, served by one task.
        let mut channels = Vec::new();
        if args.protocol == Protocol::GrpcStream {
            for _ in 0..concurrency {
                channels.push(
                    motionglot_server::grpc::pb::motion_glot_service_client::MotionGlotServiceClient::connect(base.clone())
                        .await
                        .with_context(|| format!("connecting to {base}"))?,
                );
            }
        }
        let total = args.requests.unwrap_or((4 * concurrency).max(8));
        let started = Instant::now();
        let deadline = started + Duration::from_secs(args.level_timeout_s);
        let next = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let mut workers = Vec::new();
        for _ in 0..concurrency {
            let (client, base, next, command) =
                (client.clone(), base.clone(), next.clone(), command.clone());
            let (max_tokens, best_of) = (args.max_tokens, args.best_of);
            let (protocol, mut grpc) = (args.protocol, channels.pop());
            workers.push(tokio::spawn(async move {
                let mut results = Vec::new();
                loop {
                    let index = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if index >= total || Instant::now() >= deadline {
                        break;
                    }
                    let seed = index as u64;
                    let result = match grpc.as_mut() {
                        Some(grpc) => one_stream(grpc, &command, max_tokens, seed).await,
                        None => {
                            let sse = protocol == Protocol::RestSse;
                            let shape = Shape {
                                max_tokens,
                                best_of,
                            };
                            one_request(&client, &base, &command, shape, seed, sse).await
                        }
                    };
                    results.push(result);
                }
                results
            }));
        }
        let mut timings = Vec::new();
        let mut errors = 0;
        for w in workers {
            for r in w.await? {
                match r {
                    Ok(t) => timings.push(t),
                    Err(e) => {
                        errors += 1;
                        tracing::warn!("request failed: {e:#}");
                    }
                }
            }
        }
        let elapsed = started.elapsed().as_secs_f64();
        let mut latencies: Vec<f64> = timings
            .iter()
            .map(|t| t.total.as_secs_f64() * 1e3)
            .collect();
        let mut first_tokens: Vec<f64> = timings
            .iter()
            .filter_map(|t| t.first_token)
            .map(|d| d.as_secs_f64() * 1e3)
            .collect();
        let mut first_chunks: Vec<f64> = timings
            .iter()
            .filter_map(|t| t.first_chunk)
            .map(|d| d.as_secs_f64() * 1e3)
            .collect();
        let tokens: usize = timings.iter().map(|t| t.tokens).sum();
        print_json(&json!({
            "bundle": bundle_name,
            "protocol": format!("{:?}", args.protocol),
            "command": format!("{command:?}"),
            // Only known of the in-process server.
            "dtype": args.url.is_none().then(|| format!("{:?}", args.dtype)),
            "concurrency": concurrency,
            "requests": timings.len(),
            "errors": errors,
            "requests_per_s": timings.len() as f64 / elapsed,
            "tokens_per_s": tokens as f64 / elapsed,
            "latency_ms": percentiles(&mut latencies),
            "time_to_first_token_ms": percentiles(&mut first_tokens),
            "time_to_first_chunk_ms": percentiles(&mut first_chunks),
        }))?;
    }
    Ok(())
}

async fn start_server(args: &LoadArgs) -> anyhow::Result<(String, String)> {
    let bundle = Arc::new(ModelBundle::load_with_weights(
        &args.bundle,
        &candle_core::Device::Cpu,
        args.dtype.weights(),
    )?);
    let name = bundle.config.name.clone();
    let engine = Engine::start(
        bundle,
        EngineConfig {
            max_queue: 1024,
            stream_start_priority: args.stream_start_priority.max(0.0),
            max_step_samples: args.max_step_samples,
            ..EngineConfig::default()
        },
    );
    let free_port = || -> std::io::Result<std::net::SocketAddr> {
        std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()
    };
    let addr = free_port()?;
    let grpc_addr = free_port()?;
    let options = ServeOptions {
        http_addr: addr,
        grpc_addr: Some(grpc_addr),
        stream: motionglot_server::grpc::StreamConfig::default(),
        body_limit: 1 << 20,
        drain_delay: Duration::ZERO,
        shutdown_grace: Duration::from_secs(1),
        http: Default::default(),
        tls: None,
        access: motionglot_server::server::Access {
            reflection: true,
            ..Default::default()
        },
    };
    tokio::spawn(async move {
        if let Err(e) = serve(engine, None, options).await {
            tracing::error!("benchmark server: {e:#}");
        }
    });
    let base = format!("http://{addr}");
    let client = reqwest::Client::new();
    for _ in 0..100 {
        if client
            .get(format!("{base}/health/ready"))
            .send()
            .await
            .is_ok()
        {
            let base = match args.protocol {
                Protocol::GrpcStream => format!("http://{grpc_addr}"),
                _ => base,
            };
            return Ok((base, name));
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    bail!("the benchmark server did not come up")
}

/// The options every request of a load sends besides its seed.
#[derive(Debug, Clone, Copy)]
pub(super) struct Shape {
    pub(super) max_tokens: usize,
    pub(super) best_of: usize,
}

pub(super) async fn one_request(
    client: &reqwest::Client,
    base: &str,
    command: &Command,
    shape: Shape,
    seed: u64,
    stream: bool,
) -> anyhow::Result<Timing> {
    let started = Instant::now();
    let mut options = json!({"seed": seed, "max_tokens": shape.max_tokens});
    if shape.best_of > 1 {
        options["best_of"] = json!(shape.best_of);
    }
    let body = command.body(options, stream);
    let response = client
        .post(format!("{base}{}", command.path()))
        .json(&body)
        .send()
        .await
        .context("sending")?;
    if !response.status().is_success() {
        bail!(
            "status {}: {}",
            response.status(),
            response.text().await.unwrap_or_default()
        );
    }
    if !stream {
        let body: serde_json::Value = response.json().await?;
        let tokens = body["stats"]["generated_tokens"].as_u64().unwrap_or(0) as usize;
        return Ok(Timing {
            total: started.elapsed(),
            first_token: None,
            first_chunk: None,
            tokens,
        });
    }
    let mut stream = response.bytes_stream();
    let mut timing = Timing {
        total: Duration::ZERO,
        first_token: None,
        first_chunk: None,
        tokens: 0,
    };
    let mut buffer = String::new();
    while let Some(bytes) = stream.next().await {
        buffer.push_str(&String::from_utf8_lossy(&bytes?));
        while let Some(end) = buffer.find("\n\n") {
            let event: String = buffer.drain(..end + 2).collect();
            let name = event
                .lines()
                .find_map(|l| l.strip_prefix("event: "))
                .unwrap_or("");
            match name {
                "tokens" => {
                    timing.tokens += 1;
                    timing.first_token.get_or_insert(started.elapsed());
                }
                "chunk" => {
                    timing.first_chunk.get_or_insert(started.elapsed());
                }
                "error" => bail!("error event: {event}"),
                "done" => {
                    timing.total = started.elapsed();
                    return Ok(timing);
                }
                _ => {}
            }
        }
    }
    bail!("the stream ended without a done event")
}

pub(super) async fn one_stream(
    client: &mut motionglot_server::grpc::pb::motion_glot_service_client::MotionGlotServiceClient<
        tonic::transport::Channel,
    >,
    command: &Command,
    max_tokens: usize,
    seed: u64,
) -> anyhow::Result<Timing> {
    use motionglot_server::grpc::pb;
    let started = Instant::now();
    let request = pb::StreamRobotMotionRequest {
        options: Some(pb::GenerationOptions {
            seed: Some(seed),
            max_tokens: Some(max_tokens as u32),
            ..Default::default()
        }),
        ..command.stream_request()
    };
    let mut stream = client.stream_robot_motion(request).await?.into_inner();
    let mut timing = Timing {
        total: Duration::ZERO,
        first_token: None,
        first_chunk: None,
        tokens: 0,
    };
    while let Some(chunk) = stream.message().await? {
        if chunk.r#final {
            timing.total = started.elapsed();
            return Ok(timing);
        }
        timing.first_chunk.get_or_insert(started.elapsed());
        timing.tokens += 1;
    }
    bail!("the stream ended without its final chunk")
}

pub(super) fn percentiles(values: &mut [f64]) -> serde_json::Value {
    if values.is_empty() {
        return serde_json::Value::Null;
    }
    values.sort_by(f64::total_cmp);
    let at = |p: f64| values[((values.len() - 1) as f64 * p).round() as usize];
    json!({ "p50": at(0.5), "p90": at(0.9), "p99": at(0.99) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_loads_post_goal_requests_with_their_horizon() {
        let goal = Command::Goal {
            x: 3.0,
            y: -1.5,
            replan_tokens: Some(0),
        };
        assert_eq!(goal.path(), "/v1/robot/goal");
        let body = goal.body(json!({"seed": 1}), true);
        assert_eq!(body["goal"], json!({"x": 3.0, "y": -1.5}));
        assert_eq!(body["replan_tokens"], 0);
        assert_eq!(body["stream"], true);
        let default = Command::Goal {
            x: 1.0,
            y: 1.0,
            replan_tokens: None,
        };
        assert!(default
            .body(json!({}), false)
            .get("replan_tokens")
            .is_none());
        let wire = goal.stream_request();
        assert_eq!(wire.replan_tokens, Some(0));
        let text = Command::Text("walk".into());
        assert_eq!(text.path(), "/v1/robot/motion");
        assert_eq!(text.body(json!({}), false)["text"], "walk");
        assert_eq!(text.stream_request().replan_tokens, None);
    }
}
