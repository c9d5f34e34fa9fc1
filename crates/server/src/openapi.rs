//! The OpenAPI document: generated from the handlers' and types' annotations, then completed
//! with what annotations cannot say — the limits that come from the loaded bundle (answer and
//! prompt lengths, codebook sizes, the goal grid), the shapes of nested arrays, value bounds and
//! the "exactly one of" rules of the captioning and goal inputs — so that generated clients and
//! fuzzers agree with the server. `openapi.yaml` at the repository root is this document for the
//! shipped default bundle; a test keeps the two equal.

use serde_json::{json, Value};
use utoipa::OpenApi;

use crate::error::{ErrorBody, ErrorDetail};
use crate::rest;
use crate::rest::types::*;
use motionglot_core::engine::request::{
    max_motion_codes, MAX_ABS_FEATURE, MAX_ABS_JOINT_M, MAX_ABS_VELOCITY, MAX_SAMPLES,
};
use motionglot_core::model::bundle::ModelBundle;
use motionglot_core::model::template::Task;
use motionglot_core::motion::human::{FEATURE_DIM, JOINT_COUNT};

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
        ModelsResponse, Limits, GoalGridInfo, GptInfo, HealthResponse, RequestStats, ReplacedWord, RobotSample,
        HumanSample, CaptionSample, GoalOutcome, FinishReason, Gait, Pose2, StreamEvent,
        StreamEventName,
    )),
    tags(
        (name = "robot", description = "Quadruped robot motion"),
        (name = "human", description = "Human motion"),
        (name = "service", description = "Health, metrics and metadata"),
    )
)]
struct ApiDoc;

/// What the document needs to know of a bundle.
#[derive(Debug, Clone, PartialEq)]
pub struct BundleLimits {
    human: MotionLimits,
    robot: MotionLimits,
    goal_half_m: f32,
    goal_cells: u32,
    /// A goal request re-aims at most every answer's worth of robot tokens.
    max_robot_tokens: usize,
    /// Samples per request: the engine's batch size caps it below `MAX_SAMPLES`.
    max_samples: usize,
}

/// A captioning input of one embodiment: codes within the codebook, at most `max_codes` of them
/// (what the prompt budget holds), `frames_per_token` frames each.
#[derive(Debug, Clone, PartialEq)]
struct MotionLimits {
    codebook: usize,
    max_codes: usize,
    frames_per_token: usize,
}

impl MotionLimits {
    fn min_frames(&self) -> usize {
        self.frames_per_token
    }

    /// Frames past the last whole token are dropped, so they do not count against the budget.
    fn max_frames(&self) -> usize {
        self.max_codes * self.frames_per_token + self.frames_per_token - 1
    }

    /// Joint positions give features between consecutive frames: one frame more.
    fn joint_frames(&self) -> (usize, usize) {
        (self.min_frames() + 1, self.max_frames() + 1)
    }
}

impl BundleLimits {
    pub fn of(bundle: &ModelBundle) -> anyhow::Result<Self> {
        let grid = &bundle.config.goal_grid;
        Ok(Self {
            human: MotionLimits {
                codebook: bundle.config.human_vqvae.nb_code,
                max_codes: max_motion_codes(bundle, Task::CaptionHuman)?,
                frames_per_token: bundle.human.vqvae.frames_per_token(),
            },
            robot: MotionLimits {
                codebook: bundle.config.robot_vqvae.nb_code,
                max_codes: max_motion_codes(bundle, Task::CaptionRobot)?,
                frames_per_token: bundle.robot.vqvae.frames_per_token(),
            },
            goal_half_m: grid.size_m() / 2.0,
            goal_cells: grid.cell_count(),
            max_robot_tokens: bundle.config.motion.max_robot_tokens,
            max_samples: MAX_SAMPLES,
        })
    }

    /// The limits of a server whose batches hold at most `max_batch_size` samples.
    pub fn with_max_batch_size(self, max_batch_size: usize) -> Self {
        Self {
            max_samples: self.max_samples.min(max_batch_size),
            ..self
        }
    }
}

/// The document for a bundle.
pub fn document(limits: &BundleLimits) -> Value {
    let mut doc = serde_json::to_value(ApiDoc::openapi()).expect("the document is JSON");
    let schemas = doc
        .pointer_mut("/components/schemas")
        .and_then(Value::as_object_mut)
        .expect("the document has component schemas");
    let mut edit = |name: &str, f: &dyn Fn(&mut Value)| {
        f(schemas.get_mut(name).expect("the schema exists"));
    };
    edit("GenerationOptions", &|s| {
        s["properties"]["n"]["maximum"] = json!(limits.max_samples);
        s["properties"]["best_of"]["maximum"] = json!(limits.max_samples);
        // Seeds are unsigned 64-bit: all of int64's range and the half above it.
        let seed = s["properties"]["seed"]
            .as_object_mut()
            .expect("seed is a field");
        seed.remove("format");
        seed.insert("maximum".into(), json!(u64::MAX));
    });
    edit("HumanCaptionRequest", &|s| human_caption(s, &limits.human));
    edit("RobotCaptionRequest", &|s| robot_caption(s, &limits.robot));
    edit("RobotGoalRequest", &|s| {
        s["properties"]["cell"]["maximum"] = json!(limits.goal_cells - 1);
        s["properties"]["replan_tokens"]["maximum"] = json!(limits.max_robot_tokens);
        exactly_one_of(s, &[("goal", "object"), ("cell", "integer")]);
    });
    edit("GoalPoint", &|s| {
        for axis in ["x", "y"] {
            s["properties"][axis]["minimum"] = json!(-limits.goal_half_m);
            s["properties"][axis]["exclusiveMaximum"] = json!(limits.goal_half_m);
        }
    });
    // A BVH file is one document; it cannot be streamed as events.
    let bvh_stream = json!({
        "required": ["format", "stream"],
        "properties": {"format": {"const": "bvh"}, "stream": {"const": true}},
    });
    // Which of best_of's candidates is kept is known only once all are done.
    let ranked_stream = json!({
        "required": ["options", "stream"],
        "properties": {"options": ranked(), "stream": {"const": true}},
    });
    let ranked_options = json!({"required": ["options"], "properties": {"options": ranked()}});
    // Only text-to-motion texts are split into clauses.
    let split_options = json!({
        "required": ["options"],
        "properties": {"options": {
            "required": ["split_clauses"],
            "properties": {"split_clauses": {"const": true}},
        }},
    });
    edit("RobotMotionRequest", &|s| s["not"] = ranked_stream.clone());
    edit("HumanMotionRequest", &|s| {
        s["allOf"] = json!([{"not": bvh_stream}, {"not": ranked_stream}]);
    });
    edit("HumanAnswerRequest", &|s| {
        s["allOf"] = json!([{"not": bvh_stream}, {"not": ranked_options}, {"not": split_options}]);
    });
    for name in [
        "RobotGoalRequest",
        "HumanCaptionRequest",
        "RobotCaptionRequest",
    ] {
        edit(name, &|s| {
            s["allOf"] = json!([{"not": ranked_options}, {"not": split_options}]);
        });
    }
    doc
}

/// Generation options that rank candidates: only text-to-motion requests, unstreamed, do.
fn ranked() -> Value {
    json!({
        "required": ["best_of"],
        "properties": {"best_of": {"type": "integer", "minimum": 2}},
    })
}

fn human_caption(s: &mut Value, limits: &MotionLimits) {
    let props = &mut s["properties"];
    let (min_joints, max_joints) = limits.joint_frames();
    props["joints"]["items"] = fixed(JOINT_COUNT, fixed(3, bounded(MAX_ABS_JOINT_M)));
    props["joints"]["minItems"] = json!(min_joints);
    props["joints"]["maxItems"] = json!(max_joints);
    frames(
        &mut props["features"],
        fixed(FEATURE_DIM, bounded(MAX_ABS_FEATURE)),
        limits,
    );
    codes(&mut props["tokens"], limits);
    exactly_one_of(
        s,
        &[
            ("joints", "array"),
            ("features", "array"),
            ("tokens", "array"),
        ],
    );
}

fn robot_caption(s: &mut Value, limits: &MotionLimits) {
    let props = &mut s["properties"];
    frames(
        &mut props["velocities"],
        fixed(3, bounded(MAX_ABS_VELOCITY)),
        limits,
    );
    codes(&mut props["tokens"], limits);
    exactly_one_of(s, &[("velocities", "array"), ("tokens", "array")]);
}

fn frames(field: &mut Value, frame: Value, limits: &MotionLimits) {
    field["items"] = frame;
    field["minItems"] = json!(limits.min_frames());
    field["maxItems"] = json!(limits.max_frames());
}

fn codes(field: &mut Value, limits: &MotionLimits) {
    field["items"]["maximum"] = json!(limits.codebook - 1);
    field["maxItems"] = json!(limits.max_codes);
}

fn fixed(len: usize, items: Value) -> Value {
    json!({"type": "array", "items": items, "minItems": len, "maxItems": len})
}

fn bounded(bound: f32) -> Value {
    json!({"type": "number", "format": "float", "minimum": -bound, "maximum": bound})
}

/// Exactly one of the fields is given (present and not null).
fn exactly_one_of(s: &mut Value, fields: &[(&str, &str)]) {
    let alternatives: Vec<Value> = fields
        .iter()
        .map(|(field, ty)| json!({"required": [field], "properties": {*field: {"type": ty}}}))
        .collect();
    s["oneOf"] = Value::Array(alternatives);
}

pub fn yaml(limits: &BundleLimits) -> Result<String, String> {
    yaml_serde::to_string(&document(limits)).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped_limits() -> BundleLimits {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(motionglot_core::model::bundle::DEFAULT_BUNDLE);
        let bundle = ModelBundle::load(&dir, &candle_core::Device::Cpu).unwrap();
        BundleLimits::of(&bundle).unwrap()
    }

    #[test]
    fn committed_openapi_yaml_is_up_to_date() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../openapi.yaml");
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        let generated = yaml(&shipped_limits()).unwrap();
        assert!(
            committed == generated,
            "openapi.yaml differs from the generated spec; run `cargo run -- openapi > openapi.yaml`"
        );
    }

    #[test]
    fn bundle_limits_reach_the_schemas() {
        let limits = shipped_limits();
        let doc = document(&limits);
        let schema = |name: &str| &doc["components"]["schemas"][name];
        let joints = &schema("HumanCaptionRequest")["properties"]["joints"];
        assert_eq!(joints["maxItems"], json!(limits.human.max_frames() + 1));
        assert_eq!(joints["items"]["minItems"], json!(22));
        assert_eq!(joints["items"]["items"]["maxItems"], json!(3));
        let tokens = &schema("RobotCaptionRequest")["properties"]["tokens"];
        assert_eq!(tokens["items"]["maximum"], json!(limits.robot.codebook - 1));
        assert_eq!(
            schema("RobotGoalRequest")["oneOf"]
                .as_array()
                .unwrap()
                .len(),
            2
        );
        assert_eq!(
            schema("HumanMotionRequest")["allOf"]
                .as_array()
                .unwrap()
                .len(),
            2
        );
        assert!(schema("RobotMotionRequest")["not"].is_object());
        // Ranking and clause splitting are refused by the tasks without a text to motion.
        for (name, rules) in [
            ("RobotGoalRequest", 2),
            ("RobotCaptionRequest", 2),
            ("HumanCaptionRequest", 2),
            ("HumanAnswerRequest", 3),
        ] {
            let all = schema(name)["allOf"].as_array().unwrap().clone();
            assert_eq!(all.len(), rules, "{name}");
            assert!(all.iter().all(|rule| rule["not"].is_object()), "{name}");
        }
        assert_eq!(
            schema("GenerationOptions")["properties"]["best_of"]["maximum"],
            json!(limits.max_samples)
        );
    }
}
