//! `motionglot serve`: the HTTP service on a bundle.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use clap::Args;

use motionglot_core::engine::batcher::{Engine, EngineConfig, DEFAULT_STREAM_START_PRIORITY};
use motionglot_core::model::bundle::{ModelBundle, DEFAULT_BUNDLE};
use motionglot_core::motion::robot::VelocityLimits;
use motionglot_server::auth::ApiKeys;
use motionglot_server::grpc::StreamConfig;
use motionglot_server::listener::{HttpLimits, TlsFiles};
use motionglot_server::server::{install_metrics, serve, Access, MetricsAccess, ServeOptions};

#[derive(Args)]
pub struct ServeArgs {
    /// The model bundle to serve.
    #[arg(long, default_value = DEFAULT_BUNDLE, env = "MOTIONGLOT_BUNDLE")]
    bundle: PathBuf,
    /// HTTP address; port 0 picks a free port (the bound address is printed as JSON on stdout).
    #[arg(long, default_value = "127.0.0.1:8080", env = "MOTIONGLOT_HTTP_ADDR")]
    http_addr: SocketAddr,
    /// gRPC address (API, grpc.health.v1, reflection); "off" disables gRPC.
    #[arg(long, default_value = "127.0.0.1:50051", env = "MOTIONGLOT_GRPC_ADDR")]
    grpc_addr: String,
    /// Server cap on robot forward speed (m/s); requests may only lower the limits.
    #[arg(long, default_value_t = VelocityLimits::default().forward_max, env = "MOTIONGLOT_MAX_FORWARD")]
    max_forward: f32,
    #[arg(long, default_value_t = VelocityLimits::default().backward_max, env = "MOTIONGLOT_MAX_BACKWARD")]
    max_backward: f32,
    #[arg(long, default_value_t = VelocityLimits::default().lateral_max, env = "MOTIONGLOT_MAX_LATERAL")]
    max_lateral: f32,
    #[arg(long, default_value_t = VelocityLimits::default().yaw_rate_max, env = "MOTIONGLOT_MAX_YAW_RATE")]
    max_yaw_rate: f32,
    /// Realtime pacing sends chunk k at k x 0.2 s minus this lead (milliseconds).
    #[arg(long, default_value_t = 100, env = "MOTIONGLOT_REALTIME_LEAD_MS")]
    realtime_lead_ms: u64,
    /// A stream client more than this many chunks behind is cut off (RESOURCE_EXHAUSTED).
    #[arg(long, default_value_t = 25, env = "MOTIONGLOT_MAX_STREAM_LAG")]
    max_stream_lag: usize,
    /// Most samples decoded together.
    #[arg(long, default_value_t = 32, env = "MOTIONGLOT_MAX_BATCH_SIZE")]
    max_batch_size: usize,
    /// Most requests waiting for a batch slot (more get 429).
    #[arg(long, default_value_t = 64, env = "MOTIONGLOT_MAX_QUEUE")]
    max_queue: usize,
    /// Most tokens (prompts + answer limits) in the running batch.
    #[arg(long, default_value_t = 8192, env = "MOTIONGLOT_MAX_BATCH_TOKENS")]
    max_batch_tokens: usize,
    /// Longest wait in the queue, in milliseconds (then 504).
    #[arg(long, default_value_t = 30_000, env = "MOTIONGLOT_MAX_QUEUE_WAIT_MS")]
    max_queue_wait_ms: u64,
    /// Longest total time of a request, in milliseconds (then 504).
    #[arg(long, default_value_t = 120_000, env = "MOTIONGLOT_REQUEST_TIMEOUT_MS")]
    request_timeout_ms: u64,
    /// Streaming requests decode motion every this many tokens once their first chunk is out
    /// (each decode recomputes the VQ-VAE decoder's receptive field, ~45 tokens, so 1 is the
    /// lowest latency and the most work; the first chunk leaves as soon as its frames are final
    /// whatever the interval). 8 codes are 1.6 s of motion at 20 fps.
    #[arg(long, default_value_t = 8, env = "MOTIONGLOT_STREAM_DECODE_INTERVAL")]
    stream_decode_interval: usize,
    /// Streams that have not sent their first chunk step ahead of the rest of the batch, for
    /// up to this multiple of a batch step between two batch steps (3 gives them
    /// at most three quarters of the model's time; 0 turns the priority off).
    #[arg(long, default_value_t = DEFAULT_STREAM_START_PRIORITY, env = "MOTIONGLOT_STREAM_START_PRIORITY")]
    stream_start_priority: f32,
    /// Most samples stepped in one forward call; a larger batch steps in turns, the requests
    /// stepped longest ago first (0: the whole batch in every step). Default: 4 per thread for
    /// a model whose int8 weights fit the caches (the shipped one in q8_0), else 0.
    #[arg(long, env = "MOTIONGLOT_MAX_STEP_SAMPLES")]
    max_step_samples: Option<usize>,
    /// Precision of the GPT's dense-layer weights: q8_0 reads a quarter of f32's bytes per step;
    /// f32 is the reference.
    #[arg(long, value_enum, default_value = super::SERVING_DTYPE, env = "MOTIONGLOT_DTYPE")]
    dtype: super::WeightDtype,
    /// Threads for the model's matrix work (default: all cores).
    #[arg(long, env = "MOTIONGLOT_THREADS")]
    threads: Option<usize>,
    /// Largest accepted request body in bytes (then 413).
    #[arg(long, default_value_t = 4 * 1024 * 1024, env = "MOTIONGLOT_BODY_LIMIT")]
    body_limit: usize,
    /// After SIGTERM, keep answering (503 for new work) this long before closing the listener.
    #[arg(long, default_value_t = 0, env = "MOTIONGLOT_DRAIN_DELAY_MS")]
    drain_delay_ms: u64,
    /// How long running requests may finish after SIGTERM, in seconds.
    #[arg(long, default_value_t = 20, env = "MOTIONGLOT_SHUTDOWN_GRACE_S")]
    shutdown_grace_s: u64,
    /// Origins (e.g. https://app.example.com) whose browser apps may call the REST API and
    /// gRPC-Web, comma separated; none by default (same origin only).
    #[arg(long, value_delimiter = ',', env = "MOTIONGLOT_CORS_ALLOW_ORIGINS")]
    cors_allow_origin: Vec<String>,
    /// API keys, comma separated (at least 16 characters each). With keys, REST needs
    /// `Authorization: Bearer <key>` and gRPC `authorization` metadata; probes stay open.
    #[arg(
        long,
        value_delimiter = ',',
        env = "MOTIONGLOT_API_KEYS",
        hide_env_values = true
    )]
    api_keys: Vec<String>,
    /// A file of API keys, one per line (`#` comments allowed); adds to --api-keys.
    #[arg(long, env = "MOTIONGLOT_API_KEYS_FILE")]
    api_keys_file: Option<PathBuf>,
    /// Most requests one API key may have in flight (more get 429); 0 = no limit.
    #[arg(long, default_value_t = 0, env = "MOTIONGLOT_MAX_REQUESTS_PER_KEY")]
    max_requests_per_key: usize,
    /// Who may read /metrics: keyed (with an API key when the server has keys), open, off.
    #[arg(long, value_enum, default_value = "keyed", env = "MOTIONGLOT_METRICS")]
    metrics: MetricsArg,
    /// gRPC server reflection (grpcurl discovers the API with it).
    #[arg(long, value_enum, default_value = "on", env = "MOTIONGLOT_REFLECTION")]
    reflection: Switch,
    /// TLS certificate chain (PEM) for both listeners; needs --tls-key.
    #[arg(long, env = "MOTIONGLOT_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// TLS private key (PEM) for both listeners.
    #[arg(long, env = "MOTIONGLOT_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Longest wait for a request's headers, and for the next request on an idle kept-alive
    /// HTTP/1 connection (seconds).
    #[arg(long, default_value_t = 30, env = "MOTIONGLOT_HEADER_TIMEOUT_S")]
    header_timeout_s: u64,
    /// Longest a client may take to send a request body (seconds).
    #[arg(long, default_value_t = 30, env = "MOTIONGLOT_BODY_TIMEOUT_S")]
    body_timeout_s: u64,
    /// Most HTTP connections open at once.
    #[arg(long, default_value_t = 1024, env = "MOTIONGLOT_MAX_CONNECTIONS")]
    max_connections: usize,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum MetricsArg {
    Keyed,
    Open,
    Off,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Switch {
    On,
    Off,
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    if let Some(threads) = args.threads {
        // candle reads this on every op: setting it before the engine starts is enough.
        std::env::set_var("RAYON_NUM_THREADS", threads.max(1).to_string());
    }
    let bundle = Arc::new(ModelBundle::load_with_weights(
        &args.bundle,
        &candle_core::Device::Cpu,
        args.dtype.weights(),
    )?);
    let config = EngineConfig {
        max_batch_size: args.max_batch_size.max(1),
        max_queue: args.max_queue.max(1),
        max_batch_tokens: args.max_batch_tokens.max(1),
        max_queue_wait: Duration::from_millis(args.max_queue_wait_ms),
        max_request_time: Duration::from_millis(args.request_timeout_ms),
        stream_decode_interval: args.stream_decode_interval.max(1),
        stream_start_priority: args.stream_start_priority.max(0.0),
        max_step_samples: args.max_step_samples,
    };
    let grpc_addr = match args.grpc_addr.as_str() {
        "off" => None,
        addr => Some(
            addr.parse()
                .map_err(|e| anyhow::anyhow!("--grpc-addr {addr:?}: {e}"))?,
        ),
    };
    let limits = VelocityLimits {
        forward_max: args.max_forward,
        backward_max: args.max_backward,
        lateral_max: args.max_lateral,
        yaw_rate_max: args.max_yaw_rate,
    };
    limits.validate()?;
    let stream = StreamConfig {
        limits,
        realtime_lead: Duration::from_millis(args.realtime_lead_ms),
        max_lag_chunks: args.max_stream_lag.max(1),
        max_duration: Duration::from_millis(args.request_timeout_ms),
    };
    let metrics = install_metrics()?;
    let engine = Engine::start(bundle, config);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(serve(
        engine,
        Some(metrics),
        ServeOptions {
            http_addr: args.http_addr,
            grpc_addr,
            stream,
            body_limit: args.body_limit,
            drain_delay: Duration::from_millis(args.drain_delay_ms),
            shutdown_grace: Duration::from_secs(args.shutdown_grace_s),
            http: HttpLimits {
                header_timeout: Duration::from_secs(args.header_timeout_s.max(1)),
                body_timeout: Duration::from_secs(args.body_timeout_s.max(1)),
                max_connections: args.max_connections.max(1),
            },
            tls: args
                .tls_cert
                .zip(args.tls_key)
                .map(|(cert, key)| TlsFiles { cert, key }),
            access: Access {
                keys: ApiKeys::load(
                    args.api_keys_file.as_deref(),
                    &args.api_keys,
                    Some(args.max_requests_per_key),
                )?,
                metrics: match args.metrics {
                    MetricsArg::Keyed => MetricsAccess::Keyed,
                    MetricsArg::Open => MetricsAccess::Open,
                    MetricsArg::Off => MetricsAccess::Off,
                },
                reflection: args.reflection == Switch::On,
                cors_origins: args.cors_allow_origin,
            },
        },
    ))
}
