//! The HTTP handlers: validation of the JSON bodies into engine jobs, and responses as JSON,
//! BVH or server-sent events.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::{FromRequest, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::Json;
use futures_util::StreamExt;
use metrics_exporter_prometheus::PrometheusHandle;
use serde::Serialize;
use tokio_stream::wrappers::UnboundedReceiverStream;

use super::error::{ApiError, ErrorBody, ErrorResponses};
use super::types::*;
use super::validate::*;
use crate::engine::batcher::{Engine, EngineEvent, Job, Submission};
use crate::engine::generate::{GenerationRequest, Sample, MAX_SAMPLES};
use crate::model::template::{Task, TaskInput};

#[derive(Clone)]
pub struct AppState {
    pub engine: Engine,
    pub metrics: Option<PrometheusHandle>,
    pub body_limit: usize,
}

/// `Json` whose rejections become [`ApiError`]s with this service's error body.
pub struct ValidJson<T>(pub T);

impl<T: serde::de::DeserializeOwned> FromRequest<Arc<AppState>> for ValidJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &Arc<AppState>) -> Result<Self, Self::Rejection> {
        match Json::<T>::from_request(req, state).await {
            Ok(Json(value)) => Ok(ValidJson(value)),
            Err(rejection) => Err(ApiError::from_rejection(rejection, state.body_limit)),
        }
    }
}

/// Server-sent events of a streaming request: `admitted`, `tokens`, `chunk`, then `done` with
/// the full response body or `error` with an error body.
fn sse(
    submission: Submission,
    finish: impl Fn(Finished) -> Result<serde_json::Value, ApiError> + Send + 'static,
    seed: u64,
) -> Response {
    let id = submission.id;
    let events = UnboundedReceiverStream::new(submission.events);
    let stream = events
        .map(move |event| -> (Event, bool) {
            match event {
                EngineEvent::Admitted { queue_time } => (json_event("admitted", &serde_json::json!({ "id": id, "seed": seed, "queue_ms": queue_time.as_secs_f64() * 1e3 })), false),
                EngineEvent::Tokens { sample, gait, codes } => (json_event("tokens", &serde_json::json!({ "sample": sample, "gait": gait, "tokens": codes })), false),
                EngineEvent::Chunk { sample, chunk } => (json_event("chunk", &serde_json::json!({ "sample": sample, "chunk": chunk })), false),
                EngineEvent::Finished { samples, stats } => match finish(Finished { id, seed, samples, stats }) {
                    Ok(body) => (json_event("done", &body), true),
                    Err(e) => (json_event("error", &e.body()), true),
                },
                EngineEvent::Failed(e) => (json_event("error", &ApiError::from(e).body()), true),
            }
        })
        .scan(false, |ended, (event, last)| {
            if *ended {
                return std::future::ready(None);
            }
            *ended = last;
            std::future::ready(Some(Ok::<_, Infallible>(event)))
        });
    let mut response = Sse::new(stream)
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
        .into_response();
    response
        .headers_mut()
        .insert("x-accel-buffering", HeaderValue::from_static("no"));
    response
}

fn json_event(name: &str, value: &impl Serialize) -> Event {
    Event::default()
        .event(name)
        .json_data(value)
        .unwrap_or_else(|_| Event::default().event("error").data("serialisation failed"))
}

fn robot_body(f: Finished, task: Task) -> Result<RobotMotionResponse, ApiError> {
    Ok(RobotMotionResponse {
        id: f.id,
        task: task.name().into(),
        seed: f.seed,
        samples: samples_of(f.samples, |s| match s {
            Sample::Robot(r) => Some(r),
            _ => None,
        })?,
        stats: f.stats,
    })
}

fn human_body(f: Finished, task: Task) -> Result<HumanMotionResponse, ApiError> {
    Ok(HumanMotionResponse {
        id: f.id,
        task: task.name().into(),
        seed: f.seed,
        samples: samples_of(f.samples, |s| match s {
            Sample::Human(h) => Some(h),
            _ => None,
        })?,
        stats: f.stats,
    })
}

async fn run_robot(
    state: Arc<AppState>,
    request: GenerationRequest,
    stream: bool,
) -> Result<Response, ApiError> {
    let task = request.task;
    let seed = request.seed;
    let submission = submit(
        &state.engine,
        task,
        Job {
            request,
            stream,
            include_features: false,
        },
    )?;
    if stream {
        return Ok(sse(
            submission,
            move |f| {
                serde_json::to_value(robot_body(f, task)?)
                    .map_err(|e| ApiError::Internal(e.to_string()))
            },
            seed,
        ));
    }
    Ok(Json(robot_body(wait(submission, seed).await?, task)?).into_response())
}

/// Text to robot motion.
#[utoipa::path(post, path = "/v1/robot/motion", request_body = RobotMotionRequest, tag = "robot",
    responses((status = 200, description = "Generated robot motions (or text/event-stream when stream is true)", body = RobotMotionResponse), ErrorResponses))]
pub async fn robot_motion(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<RobotMotionRequest>,
) -> Result<Response, ApiError> {
    let text = check_text("text", &body.text)?;
    let gait = parse_gait(&body.gait)?;
    let request = request(Task::Robot, TaskInput::Text(text), gait, &body.options)?;
    run_robot(state, request, body.stream).await
}

/// Goal-conditioned robot motion.
#[utoipa::path(post, path = "/v1/robot/goal", request_body = RobotGoalRequest, tag = "robot",
    responses((status = 200, description = "Robot motions towards the goal cell, with whether each ended in it", body = RobotMotionResponse), ErrorResponses))]
pub async fn robot_goal(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<RobotGoalRequest>,
) -> Result<Response, ApiError> {
    let cell = goal_cell(
        &state.engine.bundle().config.goal_grid,
        body.goal,
        body.cell,
    )?;
    let request = request(Task::Goal, TaskInput::GoalCell(cell), None, &body.options)?;
    run_robot(state, request, body.stream).await
}

async fn run_human(
    state: Arc<AppState>,
    request: GenerationRequest,
    stream: bool,
    include_features: bool,
    format: HumanFormat,
) -> Result<Response, ApiError> {
    let task = request.task;
    let seed = request.seed;
    if stream && format == HumanFormat::Bvh {
        return Err(invalid("format bvh cannot be streamed"));
    }
    let submission = submit(
        &state.engine,
        task,
        Job {
            request,
            stream,
            include_features,
        },
    )?;
    if stream {
        return Ok(sse(
            submission,
            move |f| {
                serde_json::to_value(human_body(f, task)?)
                    .map_err(|e| ApiError::Internal(e.to_string()))
            },
            seed,
        ));
    }
    let body = human_body(wait(submission, seed).await?, task)?;
    if format == HumanFormat::Bvh {
        let first = body
            .samples
            .first()
            .ok_or_else(|| ApiError::Internal("no sample".into()))?;
        let bvh = crate::motion::bvh::to_bvh(&first.joints, first.fps)
            .map_err(|e| ApiError::Internal(format!("BVH export: {e}")))?;
        let mut response = (StatusCode::OK, bvh).into_response();
        let headers = response.headers_mut();
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/x-bvh"),
        );
        headers.insert(
            header::CONTENT_DISPOSITION,
            HeaderValue::from_static("attachment; filename=\"motion.bvh\""),
        );
        headers.insert("x-motionglot-seed", HeaderValue::from(seed));
        return Ok(response);
    }
    Ok(Json(body).into_response())
}

/// Text to human motion.
#[utoipa::path(post, path = "/v1/human/motion", request_body = HumanMotionRequest, tag = "human",
    responses((status = 200, description = "Generated human motions as joints (JSON), a BVH file (format bvh) or text/event-stream", body = HumanMotionResponse), ErrorResponses))]
pub async fn human_motion(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<HumanMotionRequest>,
) -> Result<Response, ApiError> {
    let text = check_text("text", &body.text)?;
    let request = request(Task::Human, TaskInput::Text(text), None, &body.options)?;
    run_human(
        state,
        request,
        body.stream,
        body.include_features,
        body.format,
    )
    .await
}

/// A situational question answered with human motion.
#[utoipa::path(post, path = "/v1/human/answer", request_body = HumanAnswerRequest, tag = "human",
    responses((status = 200, description = "Human motions answering the question", body = HumanMotionResponse), ErrorResponses))]
pub async fn human_answer(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<HumanAnswerRequest>,
) -> Result<Response, ApiError> {
    let question = check_text("question", &body.question)?;
    let request = request(Task::Answer, TaskInput::Text(question), None, &body.options)?;
    run_human(
        state,
        request,
        body.stream,
        body.include_features,
        body.format,
    )
    .await
}

async fn run_caption(
    state: Arc<AppState>,
    task: Task,
    input: TaskInput,
    options: &GenerationOptions,
) -> Result<Response, ApiError> {
    let input_tokens = match &input {
        TaskInput::HumanCodes(c) | TaskInput::RobotCodes(c) => c.clone(),
        _ => Vec::new(),
    };
    let request = request(task, input, None, options)?;
    let seed = request.seed;
    let submission = submit(
        &state.engine,
        task,
        Job {
            request,
            stream: false,
            include_features: false,
        },
    )?;
    let f = wait(submission, seed).await?;
    Ok(Json(CaptionResponse {
        id: f.id,
        task: task.name().into(),
        seed: f.seed,
        input_tokens,
        samples: samples_of(f.samples, |s| match s {
            Sample::Caption(c) => Some(c),
            _ => None,
        })?,
        stats: f.stats,
    })
    .into_response())
}

/// Human motion captioning.
#[utoipa::path(post, path = "/v1/human/caption", request_body = HumanCaptionRequest, tag = "human",
    responses((status = 200, description = "Captions of the motion", body = CaptionResponse), ErrorResponses))]
pub async fn human_caption(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<HumanCaptionRequest>,
) -> Result<Response, ApiError> {
    let motion = human_motion_input(body.joints, body.features, body.tokens)?;
    let input = encode_motion(&state.engine, motion).await?;
    run_caption(state, Task::CaptionHuman, input, &body.options).await
}

/// Robot motion captioning.
#[utoipa::path(post, path = "/v1/robot/caption", request_body = RobotCaptionRequest, tag = "robot",
    responses((status = 200, description = "Captions of the motion", body = CaptionResponse), ErrorResponses))]
pub async fn robot_caption(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<RobotCaptionRequest>,
) -> Result<Response, ApiError> {
    let motion = robot_motion_input(body.velocities, body.tokens)?;
    let input = encode_motion(&state.engine, motion).await?;
    run_caption(state, Task::CaptionRobot, input, &body.options).await
}

/// The loaded model, its vocabulary and the service's limits.
#[utoipa::path(get, path = "/v1/models", tag = "service", responses((status = 200, body = ModelsResponse)))]
pub async fn models(State(state): State<Arc<AppState>>) -> Json<ModelsResponse> {
    let bundle = state.engine.bundle();
    let c = &bundle.config;
    let grid = c.goal_grid;
    Json(ModelsResponse {
        name: c.name.clone(),
        description: c.description.clone(),
        text_vocabulary: serde_json::to_value(c.text_vocabulary).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
        vocab_size: c.vocabulary.size,
        tasks: Task::ALL.iter().map(|t| t.name().to_string()).collect(),
        gaits: vec!["trot".into(), "gallop".into()],
        fps: c.motion.fps,
        frames_per_token: c.motion.frames_per_token,
        limits: Limits {
            max_samples: MAX_SAMPLES.min(state.engine.config().max_batch_size),
            max_text_chars: MAX_TEXT_CHARS,
            max_prompt_tokens: c.motion.max_prompt_tokens,
            max_human_tokens: c.motion.max_human_tokens,
            max_robot_tokens: c.motion.max_robot_tokens,
            max_caption_tokens: c.motion.max_text_tokens,
            max_batch_size: state.engine.config().max_batch_size,
            max_queue: state.engine.config().max_queue,
            max_body_bytes: state.body_limit,
        },
        goal_grid: GoalGridInfo {
            size_m: grid.size_m(),
            cell_m: grid.cell_m(),
            cells: grid.cell_count(),
            order: format!(
                "cell = row * {side} + col; col counts {cell} m cells along x (forward) from -{half} m, row along y (left) from -{half} m",
                side = grid.side(),
                cell = grid.cell_m(),
                half = grid.size_m() / 2.0
            ),
        },
        gpt: GptInfo { n_layer: c.gpt.n_layer, n_head: c.gpt.n_head, n_embd: c.gpt.n_embd, n_positions: c.gpt.n_positions },
    })
}

fn health(state: &AppState, ready: bool) -> (StatusCode, Json<HealthResponse>) {
    let s = state.engine.status();
    let status = if !ready {
        "ok"
    } else if s.stopped {
        "stopped"
    } else if s.draining {
        "draining"
    } else if s.queued >= s.max_queue {
        "saturated"
    } else {
        "ready"
    };
    let code = if !ready || status == "ready" {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    let body = HealthResponse {
        status: status.into(),
        queued: s.queued,
        active_requests: s.active_requests,
        active_samples: s.active_samples,
        max_queue: s.max_queue,
        draining: s.draining,
    };
    (code, Json(body))
}

/// Liveness: the process is up.
#[utoipa::path(get, path = "/health/live", tag = "service", responses((status = 200, body = HealthResponse)))]
pub async fn live(State(state): State<Arc<AppState>>) -> impl IntoResponse {
    health(&state, false)
}

/// Readiness: the model is loaded, the service is not draining and the queue is not full. No
/// model work is done here.
#[utoipa::path(get, path = "/health/ready", tag = "service",
    responses((status = 200, body = HealthResponse), (status = 503, description = "Draining, saturated or stopped", body = HealthResponse)))]
pub async fn ready(State(state): State<Arc<AppState>>) -> impl IntoResponse {
    health(&state, true)
}

/// Prometheus metrics.
#[utoipa::path(get, path = "/metrics", tag = "service", responses((status = 200, description = "Prometheus text format", content_type = "text/plain")))]
pub async fn metrics(State(state): State<Arc<AppState>>) -> Response {
    match &state.metrics {
        Some(handle) => (
            [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
            handle.render(),
        )
            .into_response(),
        None => ApiError::Unavailable("metrics are not enabled".into()).into_response(),
    }
}

/// This API's OpenAPI document.
#[utoipa::path(get, path = "/openapi.json", tag = "service", responses((status = 200, description = "OpenAPI 3.1 document")))]
pub async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    Json(super::openapi::spec())
}

/// Unknown routes get the service's error body too.
pub async fn not_found() -> impl IntoResponse {
    (
        StatusCode::NOT_FOUND,
        Json(ErrorBody {
            error: super::error::ErrorDetail {
                code: "not_found",
                message: "no such endpoint".into(),
            },
        }),
    )
}
