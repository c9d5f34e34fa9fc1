//! Request and response bodies of the HTTP API (documented in the OpenAPI spec).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::engine::batcher::RequestStats;
use crate::engine::generate::{CaptionSample, HumanSample, RobotSample};

/// How tokens are drawn. Defaults: temperature 1, top_k 50, top_p 1 (MotionGlot's own settings).
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Sampling {
    /// > 0; divides the logits.
    pub temperature: Option<f32>,
    /// Keep the k most likely tokens; 0 keeps all.
    pub top_k: Option<usize>,
    /// Nucleus sampling mass in (0, 1].
    pub top_p: Option<f32>,
    /// Always take the most likely token.
    #[serde(default)]
    pub greedy: bool,
}

/// Fields every generation request has.
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GenerationOptions {
    /// Number of samples (decoded in one batch); default 1.
    pub n: Option<usize>,
    /// Random when absent; always echoed in the response. Same request + same seed = same result.
    pub seed: Option<u64>,
    /// Answer length limit in tokens (default and maximum: the bundle's limit for the task).
    pub max_tokens: Option<usize>,
    /// Content tokens before the answer may end (motions: 0.2 s each), at most max_tokens.
    pub min_tokens: Option<usize>,
    #[serde(default)]
    pub sampling: Sampling,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotMotionRequest {
    /// The command, e.g. "walk forward, then turn left".
    pub text: String,
    /// Force the gait: "trot" or "gallop" (otherwise the model picks it from the phrasing).
    pub gait: Option<String>,
    #[serde(default)]
    pub options: GenerationOptions,
    /// Send server-sent events as motion is decoded.
    #[serde(default)]
    pub stream: bool,
}

/// A goal position in metres in the start frame (x forward, y left).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GoalPoint {
    pub x: f32,
    pub y: f32,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotGoalRequest {
    /// The goal as a position; give this or `cell`.
    pub goal: Option<GoalPoint>,
    /// The goal as a grid cell (row * 28 + col; see GET /v1/models).
    pub cell: Option<u32>,
    #[serde(default)]
    pub options: GenerationOptions,
    #[serde(default)]
    pub stream: bool,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum HumanFormat {
    /// JSON with joint positions.
    #[default]
    Json,
    /// A BVH file of the first sample (Blender, Maya, MotionBuilder, Unity).
    Bvh,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HumanMotionRequest {
    /// A description of the motion, e.g. "a person waves with their right hand".
    pub text: String,
    /// Include the raw 263-d HumanML3D features of each frame.
    #[serde(default)]
    pub include_features: bool,
    #[serde(default)]
    pub format: HumanFormat,
    #[serde(default)]
    pub options: GenerationOptions,
    #[serde(default)]
    pub stream: bool,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HumanAnswerRequest {
    /// A situational question, e.g. "How would someone greet a friend across the street?".
    pub question: String,
    #[serde(default)]
    pub include_features: bool,
    #[serde(default)]
    pub format: HumanFormat,
    #[serde(default)]
    pub options: GenerationOptions,
    #[serde(default)]
    pub stream: bool,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HumanCaptionRequest {
    /// Joint positions [frames][22][3] (metres, Y up); give exactly one of joints, features, tokens.
    pub joints: Option<Vec<Vec<[f32; 3]>>>,
    /// HumanML3D features [frames][263] (not normalised).
    pub features: Option<Vec<Vec<f32>>>,
    /// Human motion codes.
    pub tokens: Option<Vec<u32>>,
    #[serde(default)]
    pub options: GenerationOptions,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotCaptionRequest {
    /// Body velocities [frames][3] = (v_forward, v_left, yaw_rate) at 20 fps; or give tokens.
    pub velocities: Option<Vec<[f32; 3]>>,
    /// Robot motion codes.
    pub tokens: Option<Vec<u32>>,
    #[serde(default)]
    pub options: GenerationOptions,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct RobotMotionResponse {
    pub id: u64,
    pub task: String,
    pub seed: u64,
    pub samples: Vec<RobotSample>,
    pub stats: RequestStats,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct HumanMotionResponse {
    pub id: u64,
    pub task: String,
    pub seed: u64,
    pub samples: Vec<HumanSample>,
    pub stats: RequestStats,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct CaptionResponse {
    pub id: u64,
    pub task: String,
    pub seed: u64,
    /// The motion codes the caption was generated from.
    pub input_tokens: Vec<u32>,
    pub samples: Vec<CaptionSample>,
    pub stats: RequestStats,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ModelsResponse {
    pub name: String,
    pub description: String,
    pub text_vocabulary: String,
    pub vocab_size: u32,
    pub tasks: Vec<String>,
    pub gaits: Vec<String>,
    pub fps: f32,
    pub frames_per_token: usize,
    pub limits: Limits,
    pub goal_grid: GoalGridInfo,
    pub gpt: GptInfo,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Limits {
    pub max_samples: usize,
    pub max_text_chars: usize,
    pub max_prompt_tokens: usize,
    pub max_human_tokens: usize,
    pub max_robot_tokens: usize,
    pub max_caption_tokens: usize,
    pub max_batch_size: usize,
    pub max_queue: usize,
    pub max_body_bytes: usize,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct GoalGridInfo {
    pub size_m: f32,
    pub cell_m: f32,
    pub cells: u32,
    /// How cells are numbered.
    pub order: String,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct GptInfo {
    pub n_layer: usize,
    pub n_head: usize,
    pub n_embd: usize,
    pub n_positions: usize,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct HealthResponse {
    pub status: String,
    pub queued: usize,
    pub active_requests: usize,
    pub active_samples: usize,
    pub max_queue: usize,
    pub draining: bool,
}
