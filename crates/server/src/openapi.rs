//! The OpenAPI document, generated from the handlers' and types' annotations. `openapi.yaml` at
//! the repository root is this document as committed; a test keeps the two equal.

use utoipa::OpenApi;

use crate::error::{ErrorBody, ErrorDetail};
use crate::rest;
use crate::rest::types::*;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "MotionGlot Server",
        description = "Batched inference for MotionGlot: text to robot and human motion, goal-conditioned robot motion, situational Q&A with human motion, and motion captioning. Generation endpoints accept \"stream\": true for server-sent events (admitted, tokens, chunk, then done or error).",
        license(name = "Apache-2.0")
    ),
    paths(
        rest::robot_motion,
        rest::robot_goal,
        rest::robot_caption,
        rest::human_motion,
        rest::human_answer,
        rest::human_caption,
        rest::models,
        rest::live,
        rest::ready,
        rest::metrics,
        rest::openapi,
    ),
    components(schemas(
        ErrorBody, ErrorDetail, Sampling, GenerationOptions, RobotMotionRequest, GoalPoint,
        RobotGoalRequest, HumanFormat, HumanMotionRequest, HumanAnswerRequest, HumanCaptionRequest,
        RobotCaptionRequest, RobotMotionResponse, HumanMotionResponse, CaptionResponse,
        ModelsResponse, Limits, GoalGridInfo, GptInfo, HealthResponse, RequestStats, RobotSample,
        HumanSample, CaptionSample, GoalOutcome, FinishReason, Gait, Pose2,
    )),
    tags(
        (name = "robot", description = "Quadruped robot motion"),
        (name = "human", description = "Human motion"),
        (name = "service", description = "Health, metrics and metadata"),
    )
)]
pub struct ApiDoc;

pub fn spec() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}

pub fn yaml() -> Result<String, String> {
    spec().to_yaml().map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    #[test]
    fn committed_openapi_yaml_is_up_to_date() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../openapi.yaml");
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        let generated = super::yaml().unwrap();
        assert!(
            committed == generated,
            "openapi.yaml differs from the generated spec; run `cargo run -- openapi > openapi.yaml`"
        );
    }
}
