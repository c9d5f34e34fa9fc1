//! The HTTP server: routes, limits, tracing, metrics and graceful shutdown.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post};
use axum::Router;
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use tower::util::option_layer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::timeout::RequestBodyTimeoutLayer;
use tower_http::trace::TraceLayer;

use crate::auth::{ApiKeys, Keyed};
use crate::frontend::Frontend;
use crate::grpc::{pb, MotionGlotService, StreamConfig, FILE_DESCRIPTOR_SET};
use crate::listener::{serve_http, HttpLimits, TlsFiles};
use crate::rest::{self, AppState};
use motionglot_core::engine::batcher::Engine;
use motionglot_core::model::bundle::ModelBundle;

/// Who may read `/metrics`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MetricsAccess {
    /// With API keys when the server has keys, else open.
    #[default]
    Keyed,
    Open,
    Off,
}

/// Who may call the service and what it exposes besides the API.
#[derive(Debug, Clone, Default)]
pub struct Access {
    /// None: no keys, the API is open.
    pub keys: Option<Arc<ApiKeys>>,
    pub metrics: MetricsAccess,
    /// gRPC server reflection.
    pub reflection: bool,
    /// Origins whose browser apps may call the API (REST and gRPC-Web).
    pub cors_origins: Vec<String>,
}

fn openapi_json(bundle: &ModelBundle, max_batch_size: usize) -> anyhow::Result<bytes::Bytes> {
    let limits = crate::openapi::BundleLimits::of(bundle)?.with_max_batch_size(max_batch_size);
    Ok(serde_json::to_vec(&crate::openapi::document(&limits))?.into())
}

pub fn router(
    state: Arc<AppState>,
    access: &Access,
    limits: &HttpLimits,
) -> anyhow::Result<Router> {
    let body_limit = state.body_limit;
    let mut api = Router::new()
        .route("/v1/robot/motion", post(rest::robot_motion))
        .route("/v1/robot/goal", post(rest::robot_goal))
        .route("/v1/robot/caption", post(rest::robot_caption))
        .route("/v1/human/motion", post(rest::human_motion))
        .route("/v1/human/answer", post(rest::human_answer))
        .route("/v1/human/caption", post(rest::human_caption))
        .route("/v1/models", get(rest::models));
    let mut open = Router::new()
        .route("/health/live", get(rest::live))
        .route("/health/ready", get(rest::ready))
        .route("/openapi.json", get(rest::openapi))
        .merge(crate::web::routes());
    match access.metrics {
        MetricsAccess::Keyed => api = api.route("/metrics", get(rest::metrics)),
        MetricsAccess::Open => open = open.route("/metrics", get(rest::metrics)),
        MetricsAccess::Off => {}
    }
    if let Some(keys) = &access.keys {
        api = api.route_layer(axum::middleware::from_fn_with_state(
            keys.clone(),
            crate::auth::require_key,
        ));
    }
    let router = api
        .merge(open)
        .fallback(rest::not_found)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(RequestBodyTimeoutLayer::new(limits.body_timeout))
        .layer(TraceLayer::new_for_http());
    Ok(router
        .layer(option_layer(cors(&access.cors_origins)?))
        .with_state(state))
}

/// Cross-origin access for browser apps on the given origins (none: same origin only). The
/// headers are those of the REST API and of gRPC-Web.
pub fn cors(origins: &[String]) -> anyhow::Result<Option<CorsLayer>> {
    use axum::http::{header, HeaderName, HeaderValue, Method};
    if origins.is_empty() {
        return Ok(None);
    }
    let origins = origins
        .iter()
        .map(|o| HeaderValue::from_str(o).map_err(|e| anyhow::anyhow!("CORS origin {o:?}: {e}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let name = HeaderName::from_static;
    Ok(Some(
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::POST])
            .allow_headers([
                header::CONTENT_TYPE,
                header::AUTHORIZATION,
                name("x-grpc-web"),
                name("x-user-agent"),
                name("grpc-timeout"),
            ])
            .expose_headers([
                header::RETRY_AFTER,
                name("x-motionglot-seed"),
                name("grpc-status"),
                name("grpc-message"),
            ])
            .max_age(Duration::from_secs(600)),
    ))
}

/// Installs the Prometheus recorder (once per process).
pub fn install_metrics() -> anyhow::Result<PrometheusHandle> {
    let seconds = [
        0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0,
    ];
    let handle = PrometheusBuilder::new()
        .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &seconds)?
        .install_recorder()?;
    describe_metrics();
    Ok(handle)
}

fn describe_metrics() {
    use metrics::{describe_counter, describe_gauge, describe_histogram, Unit};
    describe_counter!("motionglot_requests_total", "Requests by task and outcome");
    describe_counter!("motionglot_generated_tokens_total", "Tokens generated");
    describe_gauge!("motionglot_queue_size", "Requests waiting for a batch slot");
    describe_gauge!("motionglot_batch_size", "Samples in the running batch");
    describe_gauge!(
        "motionglot_waiting_requests",
        "Requests held by the batcher until they fit"
    );
    describe_histogram!(
        "motionglot_queue_duration_seconds",
        Unit::Seconds,
        "Time from submission to admission"
    );
    describe_histogram!(
        "motionglot_time_to_first_token_seconds",
        Unit::Seconds,
        "Time from submission to the first generated token"
    );
    describe_histogram!(
        "motionglot_time_to_first_chunk_seconds",
        Unit::Seconds,
        "Time from submission to a stream's first chunk of decoded motion"
    );
    describe_histogram!(
        "motionglot_inference_duration_seconds",
        Unit::Seconds,
        "Time from admission to the last sample"
    );
    describe_histogram!(
        "motionglot_request_duration_seconds",
        Unit::Seconds,
        "End-to-end time in the engine"
    );
    describe_histogram!(
        "motionglot_batch_step_duration_seconds",
        Unit::Seconds,
        "One batched decode step"
    );
}

pub struct ServeOptions {
    pub http_addr: SocketAddr,
    /// gRPC address (None: no gRPC service).
    pub grpc_addr: Option<SocketAddr>,
    pub stream: StreamConfig,
    pub body_limit: usize,
    /// After SIGTERM, how long the server keeps answering (503 to new work, readiness failing)
    /// before it stops accepting connections, so that load balancers notice first.
    pub drain_delay: Duration,
    pub shutdown_grace: Duration,
    pub access: Access,
    pub http: HttpLimits,
    /// TLS for both listeners (None: plain TCP).
    pub tls: Option<TlsFiles>,
}

/// Serves until SIGTERM or Ctrl-C, then drains: readiness fails at once, new requests get 503;
/// after the drain delay no new connections are accepted and running requests may finish within
/// the grace period.
pub async fn serve(
    engine: Engine,
    metrics: Option<PrometheusHandle>,
    options: ServeOptions,
) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(options.http_addr).await?;
    let local = listener.local_addr()?;
    if let Some(handle) = metrics.clone() {
        tokio::spawn(metrics_upkeep(handle));
    }
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let grpc = match options.grpc_addr {
        Some(addr) => Some(
            start_grpc(
                &engine,
                addr,
                options.stream.clone(),
                &options.access,
                options.tls.as_ref(),
                stop_rx.clone(),
            )
            .await?,
        ),
        None => None,
    };
    // One line on stdout so that scripts and tests can find ephemeral ports.
    let grpc_local = grpc.as_ref().map(|(addr, _)| addr.to_string());
    println!(
        "{}",
        serde_json::json!({ "http": local.to_string(), "grpc": grpc_local })
    );
    tracing::info!(%local, grpc = ?grpc_local, bundle = %engine.bundle().config.name, "serving");
    let state = Arc::new(AppState {
        frontend: Frontend::new(engine.clone()),
        metrics,
        body_limit: options.body_limit,
        openapi: openapi_json(engine.bundle(), engine.config().max_batch_size)?,
    });
    let app = router(state, &options.access, &options.http)?;
    let tls = options.tls.as_ref().map(TlsFiles::acceptor).transpose()?;
    let server = tokio::spawn(serve_http(
        listener,
        app,
        tls,
        options.http,
        stop_rx.clone(),
    ));
    shutdown_signal().await;
    tracing::info!("shutting down: draining");
    engine.drain();
    tokio::time::sleep(options.drain_delay).await;
    let _ = stop_tx.send(true);
    let finished = async {
        server.await??;
        if let Some((_, grpc)) = grpc {
            grpc.await??;
        }
        anyhow::Ok(())
    };
    match tokio::time::timeout(options.shutdown_grace, finished).await {
        Ok(result) => result?,
        Err(_) => tracing::warn!("grace period over; closing remaining connections"),
    }
    Ok(())
}

type GrpcTask = tokio::task::JoinHandle<Result<(), tonic::transport::Error>>;

/// Starts the gRPC service (the API, grpc.health.v1 following readiness, and reflection), with
/// gRPC-Web for browser clients on the same port.
async fn start_grpc(
    engine: &Engine,
    addr: SocketAddr,
    stream: StreamConfig,
    access: &Access,
    tls: Option<&TlsFiles>,
    stop: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<(SocketAddr, GrpcTask)> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    let local = listener.local_addr()?;
    let (reporter, health) = tonic_health::server::health_reporter();
    tokio::spawn(follow_readiness(engine.clone(), reporter));
    let reflection = access
        .reflection
        .then(|| {
            tonic_reflection::server::Builder::configure()
                .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
                .build_v1()
        })
        .transpose()?;
    // Without TCP_NODELAY a small HTTP/2 frame (a stream chunk, a unary answer) waits for the
    // peer's delayed ACK: about 40 ms added to every exchange.
    let incoming = tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));
    let api = pb::motion_glot_service_server::MotionGlotServiceServer::new(MotionGlotService::new(
        Frontend::new(engine.clone()),
        stream,
    ));
    let (open_api, keyed_api) = match &access.keys {
        Some(keys) => (None, Some(Keyed::new(api, keys.clone()))),
        None => (Some(api), None),
    };
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        let (cert, key) = tls.read()?;
        builder = builder.tls_config(
            tonic::transport::ServerTlsConfig::new()
                .identity(tonic::transport::Identity::from_pem(cert, key)),
        )?;
    }
    let task = tokio::spawn(
        builder
            .accept_http1(true)
            .layer(option_layer(cors(&access.cors_origins)?))
            .layer(tonic_web::GrpcWebLayer::new())
            .add_service(health)
            .add_optional_service(reflection)
            .add_optional_service(open_api)
            .add_optional_service(keyed_api)
            .serve_with_incoming_shutdown(incoming, async move {
                let mut stop = stop;
                let _ = stop.wait_for(|s| *s).await;
            }),
    );
    Ok((local, task))
}

/// The recorder keeps histogram samples until an upkeep folds them into their buckets: without
/// one (or a scrape) they pile up for as long as no one reads /metrics.
async fn metrics_upkeep(handle: PrometheusHandle) {
    loop {
        tokio::time::sleep(Duration::from_secs(5)).await;
        handle.run_upkeep();
    }
}

/// Keeps grpc.health.v1 in step with readiness (polled: the probe must not touch the model).
async fn follow_readiness(engine: Engine, reporter: tonic_health::server::HealthReporter) {
    use tonic_health::ServingStatus;
    let mut last = None;
    loop {
        let serving = engine.status().is_ready();
        if last != Some(serving) {
            let status = if serving {
                ServingStatus::Serving
            } else {
                ServingStatus::NotServing
            };
            reporter.set_service_status("", status).await;
            reporter
                .set_service_status("motionglot.v1.MotionGlotService", status)
                .await;
            last = Some(serving);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
}
