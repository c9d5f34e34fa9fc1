//! The HTTP codec: JSON bodies decoded into domain requests for the task front-end, answers
//! encoded as JSON, BVH or server-sent events.

mod json_rules;
mod sse;
pub mod types;

use std::sync::Arc;

use axum::extract::{FromRequest, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use metrics_exporter_prometheus::PrometheusHandle;

use motionglot_core::engine::batcher::Delivery;
use motionglot_core::engine::output;
use motionglot_core::engine::request::{
    Goal, MotionInput, TaskRequest, MAX_SAMPLES, MAX_TEXT_CHARS,
};
use motionglot_core::model::template::{Gait, Task};
use motionglot_core::motion::human::Pose;
use motionglot_core::motion::robot::BodyVelocity;

use crate::error::{ApiError, ErrorResponses};
use crate::frontend::{ClientOptions, Finished, Frontend};
use types::*;

#[derive(Clone)]
pub struct AppState {
    pub frontend: Frontend,
    pub metrics: Option<PrometheusHandle>,
    pub body_limit: usize,
    /// This server's OpenAPI document (with the loaded bundle's limits), serialised once.
    pub openapi: bytes::Bytes,
}

/// `Json` whose rejections become [`ApiError`]s with this service's error body.
pub struct ValidJson<T>(pub T);

impl<T: serde::de::DeserializeOwned> FromRequest<Arc<AppState>> for ValidJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &Arc<AppState>) -> Result<Self, Self::Rejection> {
        match Json::<json_rules::Object<T>>::from_request(req, state).await {
            Ok(Json(json_rules::Object(value))) => Ok(ValidJson(value)),
            Err(rejection) => Err(ApiError::from_rejection(rejection, state.body_limit)),
        }
    }
}

fn invalid(message: impl Into<String>) -> ApiError {
    ApiError::Invalid(message.into())
}

fn parse_gait(gait: Option<&str>) -> Result<Option<Gait>, ApiError> {
    gait.map(|g| g.parse::<Gait>().map_err(|e| invalid(e.to_string())))
        .transpose()
}

/// Runs a request and answers with `body` as JSON, or streams it as server-sent events.
async fn respond<T: output::TaskOutput, B: serde::Serialize + 'static>(
    state: &AppState,
    request: TaskRequest<T>,
    delivery: Delivery,
    body: fn(Finished<T>) -> B,
) -> Result<Response, ApiError> {
    if delivery.stream {
        let task = request.task().name();
        let submission = state.frontend.submit(request, delivery)?;
        return Ok(sse::events(submission, task, body));
    }
    let finished = state.frontend.run(request, delivery).await?;
    Ok(Json(body(finished)).into_response())
}

fn delivery(stream: bool, include_features: bool) -> Delivery {
    Delivery {
        stream,
        limits: None,
        include_features,
    }
}

/// Text to robot motion.
#[utoipa::path(post, path = "/v1/robot/motion", request_body = RobotMotionRequest, tag = "robot",
    responses((status = 200, description = "Generated robot motions; server-sent events when stream is true", content((RobotMotionResponse = "application/json"), (StreamEvent = "text/event-stream"))), ErrorResponses))]
pub async fn robot_motion(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<RobotMotionRequest>,
) -> Result<Response, ApiError> {
    let gait = parse_gait(body.gait.as_deref())?;
    let params = ClientOptions::from(&body.options).params();
    let request = TaskRequest::robot(body.text, gait, params);
    respond(
        &state,
        request,
        delivery(body.stream, false),
        RobotMotionResponse::from,
    )
    .await
}

/// Goal-conditioned robot motion.
#[utoipa::path(post, path = "/v1/robot/goal", request_body = RobotGoalRequest, tag = "robot",
    responses((status = 200, description = "Robot motions towards the goal cell, with whether each ended in it; server-sent events when stream is true", content((RobotMotionResponse = "application/json"), (StreamEvent = "text/event-stream"))), ErrorResponses))]
pub async fn robot_goal(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<RobotGoalRequest>,
) -> Result<Response, ApiError> {
    let goal = match (body.goal, body.cell) {
        (Some(GoalPoint { x, y }), None) => Goal::Point { x, y },
        (None, Some(cell)) => Goal::Cell(cell),
        _ => return Err(invalid("give exactly one of goal or cell")),
    };
    let request = TaskRequest::goal(goal, ClientOptions::from(&body.options).params())
        .replanning_every(body.replan_tokens.map(|n| n as usize));
    respond(
        &state,
        request,
        delivery(body.stream, false),
        RobotMotionResponse::from,
    )
    .await
}

/// Answers a human-motion request as JSON, SSE or a BVH file of its first sample.
async fn respond_human(
    state: &AppState,
    request: TaskRequest<output::HumanSample>,
    stream: bool,
    include_features: bool,
    format: HumanFormat,
) -> Result<Response, ApiError> {
    if format == HumanFormat::Json {
        return respond(
            state,
            request,
            delivery(stream, include_features),
            HumanMotionResponse::from,
        )
        .await;
    }
    if stream {
        return Err(invalid("format bvh cannot be streamed"));
    }
    let finished = state.frontend.run(request, delivery(false, false)).await?;
    let seed = finished.seed;
    let first = finished
        .report
        .samples
        .first()
        .ok_or_else(|| ApiError::Internal("no sample".into()))?;
    let bvh = motionglot_core::motion::bvh::to_bvh(&first.joints, first.fps)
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
    Ok(response)
}

/// Text to human motion.
#[utoipa::path(post, path = "/v1/human/motion", request_body = HumanMotionRequest, tag = "human",
    responses((status = 200, description = "Generated human motions as joints (JSON), a BVH file (format bvh) or server-sent events (stream true)", content((HumanMotionResponse = "application/json"), (String = "application/x-bvh"), (StreamEvent = "text/event-stream"))), ErrorResponses))]
pub async fn human_motion(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<HumanMotionRequest>,
) -> Result<Response, ApiError> {
    let request = TaskRequest::human(body.text, ClientOptions::from(&body.options).params());
    respond_human(
        &state,
        request,
        body.stream,
        body.include_features,
        body.format,
    )
    .await
}

/// A situational question answered with human motion.
#[utoipa::path(post, path = "/v1/human/answer", request_body = HumanAnswerRequest, tag = "human",
    responses((status = 200, description = "Human motions answering the question, as joints (JSON), a BVH file (format bvh) or server-sent events (stream true)", content((HumanMotionResponse = "application/json"), (String = "application/x-bvh"), (StreamEvent = "text/event-stream"))), ErrorResponses))]
pub async fn human_answer(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<HumanAnswerRequest>,
) -> Result<Response, ApiError> {
    let request = TaskRequest::answer(body.question, ClientOptions::from(&body.options).params());
    respond_human(
        &state,
        request,
        body.stream,
        body.include_features,
        body.format,
    )
    .await
}

/// Human motion captioning.
#[utoipa::path(post, path = "/v1/human/caption", request_body = HumanCaptionRequest, tag = "human",
    responses((status = 200, description = "Captions of the motion", body = CaptionResponse), ErrorResponses))]
pub async fn human_caption(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<HumanCaptionRequest>,
) -> Result<Response, ApiError> {
    let motion = match (body.joints, body.features, body.tokens) {
        (Some(joints), None, None) => MotionInput::HumanJoints(poses(joints)?),
        (None, Some(features), None) => MotionInput::HumanFeatures(feature_rows(features)?),
        (None, None, Some(tokens)) => MotionInput::HumanCodes(tokens),
        _ => return Err(invalid("give exactly one of joints, features or tokens")),
    };
    let request = TaskRequest::caption(motion, ClientOptions::from(&body.options).params());
    respond(&state, request, Delivery::default(), CaptionResponse::from).await
}

/// Robot motion captioning.
#[utoipa::path(post, path = "/v1/robot/caption", request_body = RobotCaptionRequest, tag = "robot",
    responses((status = 200, description = "Captions of the motion", body = CaptionResponse), ErrorResponses))]
pub async fn robot_caption(
    State(state): State<Arc<AppState>>,
    ValidJson(body): ValidJson<RobotCaptionRequest>,
) -> Result<Response, ApiError> {
    let motion = match (body.velocities, body.tokens) {
        (Some(v), None) => MotionInput::RobotVelocities(
            v.into_iter()
                .map(|[f, l, y]| BodyVelocity::new(f, l, y))
                .collect(),
        ),
        (None, Some(tokens)) => MotionInput::RobotCodes(tokens),
        _ => return Err(invalid("give exactly one of velocities or tokens")),
    };
    let request = TaskRequest::caption(motion, ClientOptions::from(&body.options).params());
    respond(&state, request, Delivery::default(), CaptionResponse::from).await
}

/// Joint frames of exactly 22 joints each.
fn poses(joints: Vec<Vec<[f32; 3]>>) -> Result<Vec<Pose>, ApiError> {
    joints
        .into_iter()
        .enumerate()
        .map(|(i, frame)| {
            frame.try_into().map_err(|f: Vec<[f32; 3]>| {
                invalid(format!("joints[{i}] has {} joints, expected 22", f.len()))
            })
        })
        .collect()
}

/// Feature frames of exactly 263 values each, flattened.
fn feature_rows(features: Vec<Vec<f32>>) -> Result<Vec<f32>, ApiError> {
    let width = motionglot_core::motion::human::FEATURE_DIM;
    if let Some((i, f)) = features.iter().enumerate().find(|(_, f)| f.len() != width) {
        return Err(invalid(format!(
            "features[{i}] has {} values, expected {width}",
            f.len()
        )));
    }
    Ok(features.into_iter().flatten().collect())
}

/// The loaded model, its vocabulary and the service's limits.
#[utoipa::path(get, path = "/v1/models", tag = "service", responses((status = 200, body = ModelsResponse)))]
pub async fn models(State(state): State<Arc<AppState>>) -> Json<ModelsResponse> {
    let bundle = state.frontend.bundle();
    let engine = state.frontend.engine().config();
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
            max_samples: MAX_SAMPLES.min(engine.max_batch_size),
            max_text_chars: MAX_TEXT_CHARS,
            max_prompt_tokens: c.motion.max_prompt_tokens,
            max_human_tokens: c.motion.max_human_tokens,
            max_robot_tokens: c.motion.max_robot_tokens,
            max_caption_tokens: c.motion.max_text_tokens,
            max_batch_size: engine.max_batch_size,
            max_queue: engine.max_queue,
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
            replan_tokens: c.motion.goal_replan_tokens,
        },
        gpt: GptInfo { n_layer: c.gpt.n_layer, n_head: c.gpt.n_head, n_embd: c.gpt.n_embd, n_positions: c.gpt.n_positions },
        synonyms: bundle.synonyms.len(),
        known_words: bundle.synonyms.known_word_count(),
        split_clauses: c.motion.split_clauses,
    })
}

fn health(state: &AppState, ready: bool) -> (StatusCode, Json<HealthResponse>) {
    let s = state.frontend.status();
    let status = if s.stopped {
        "stopped"
    } else if !ready {
        "ok"
    } else if s.draining {
        "draining"
    } else if !s.is_ready() {
        "saturated"
    } else {
        "ready"
    };
    let code = if status == "ok" || status == "ready" {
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

/// Liveness: the model thread is running (503 once it stopped: restart the process).
#[utoipa::path(get, path = "/health/live", tag = "service",
    responses((status = 200, body = HealthResponse), (status = 503, description = "The model thread stopped", body = HealthResponse)))]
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
#[utoipa::path(get, path = "/openapi.json", tag = "service", responses((status = 200, description = "OpenAPI 3.1 document", content_type = "application/json")))]
pub async fn openapi(State(state): State<Arc<AppState>>) -> Response {
    (
        [(header::CONTENT_TYPE, "application/json")],
        state.openapi.clone(),
    )
        .into_response()
}

/// Unknown routes get the service's error body too.
pub async fn not_found() -> ApiError {
    ApiError::NotFound("no such endpoint".into())
}
