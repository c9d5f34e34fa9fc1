//! Request and response bodies of the HTTP API (documented in the OpenAPI spec), and their
//! conversions from the engine's types. Nothing else in the workspace is serialised as the REST
//! wire format, so changing the engine never changes the API by accident.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use motionglot_core::engine::batcher::Report;
use motionglot_core::engine::output;
use motionglot_core::engine::stepper;
use motionglot_core::model::synonyms::Replacement;
use motionglot_core::model::template;
use motionglot_core::motion::robot;

use super::json_rules;
use crate::frontend::{ClientOptions, Finished};

/// How tokens are drawn. Defaults: temperature 1, top_k 50, top_p 1 (MotionGlot's own settings).
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Sampling {
    /// Divides the logits.
    #[schema(minimum = 0.001, maximum = 1000.0)]
    pub temperature: Option<f32>,
    /// Keep the k most likely tokens; 0 keeps all.
    #[schema(minimum = 0)]
    #[serde(default, deserialize_with = "json_rules::count")]
    pub top_k: Option<usize>,
    /// Nucleus sampling mass.
    #[schema(minimum = 0.000001, maximum = 1.0)]
    pub top_p: Option<f32>,
    /// Always take the most likely token.
    #[serde(default)]
    pub greedy: bool,
}

/// Fields every generation request has.
#[derive(Debug, Clone, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GenerationOptions {
    /// Number of samples (decoded in one batch); default 1, at most GET /v1/models'
    /// `limits.max_samples`.
    #[schema(minimum = 1, maximum = 32)]
    #[serde(default, deserialize_with = "json_rules::option")]
    pub n: Option<usize>,
    /// Random when absent; always echoed in the response. Same request + same seed = same result.
    #[serde(default, deserialize_with = "json_rules::option")]
    pub seed: Option<u64>,
    /// Answer length limit in tokens; the default, and the cap of larger values, is the
    /// bundle's limit for the task.
    #[schema(minimum = 1)]
    #[serde(default, deserialize_with = "json_rules::count")]
    pub max_tokens: Option<usize>,
    /// Content tokens before the answer may end (motions: 0.2 s each); values past the answer
    /// length limit end the answer at that limit.
    #[schema(minimum = 0)]
    #[serde(default, deserialize_with = "json_rules::count")]
    pub min_tokens: Option<usize>,
    #[serde(default, deserialize_with = "json_rules::object")]
    pub sampling: Sampling,
    /// Text-to-robot and text-to-human requests without streaming: candidates drawn per
    /// sample, of which the one the model itself captions most likely back to the request's
    /// text is returned (at most GET /v1/models' `limits.max_samples`, like `n`; held to
    /// `max_samples` / `n`, see `stats.best_of`; usage counts every candidate). Default 1.
    #[schema(minimum = 1, maximum = 32)]
    #[serde(default, deserialize_with = "json_rules::option")]
    pub best_of: Option<usize>,
    /// Text-to-robot and text-to-human requests: a text that chains clauses with sequence
    /// words ("walk forward, then turn left", "..., after that ...", "... before ...") is
    /// answered clause by clause, each from its own prompt, and the motions joined into one
    /// (see `stats.clauses`). Default: the model's `split_clauses` (GET /v1/models). Other
    /// tasks read their input whole and refuse `true`.
    #[serde(default)]
    pub split_clauses: Option<bool>,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotMotionRequest {
    /// The command, e.g. "walk forward, then turn left" (not blank, at most 1000
    /// characters; a text longer than the prompt budget is cut at a word boundary, see
    /// `stats.prompt_truncated`).
    #[schema(min_length = 1, max_length = 1000, pattern = "\\S")]
    pub text: String,
    /// Force the gait: "trot" or "gallop" (otherwise the model picks it from the phrasing).
    #[schema(pattern = "^(trot|gallop)$")]
    pub gait: Option<String>,
    #[serde(default, deserialize_with = "json_rules::object")]
    pub options: GenerationOptions,
    /// Send server-sent events as motion is decoded.
    #[serde(default)]
    pub stream: bool,
}

/// A goal position in metres in the start frame (x forward, y left).
#[derive(Debug, Clone, Copy, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GoalPoint {
    /// Metres forward, inside the 14 m goal grid centred on the start.
    #[schema(minimum = -7.0, exclusive_maximum = 7.0)]
    pub x: f32,
    /// Metres to the left, inside the goal grid.
    #[schema(minimum = -7.0, exclusive_maximum = 7.0)]
    pub y: f32,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotGoalRequest {
    /// The goal as a position; give this or `cell`.
    #[serde(default, deserialize_with = "json_rules::option_object")]
    pub goal: Option<GoalPoint>,
    /// The goal as a grid cell (row * 28 + col; see GET /v1/models).
    #[schema(minimum = 0, maximum = 783)]
    #[serde(default, deserialize_with = "json_rules::option")]
    pub cell: Option<u32>,
    /// Look where the robot stands and re-aim the model at the goal every this many motion
    /// tokens (0.2 s each); 0 samples the whole path open loop, as the paper does. Default:
    /// `goal_grid.replan_tokens` of GET /v1/models.
    #[schema(minimum = 0)]
    #[serde(default, deserialize_with = "json_rules::option")]
    pub replan_tokens: Option<u32>,
    #[serde(default, deserialize_with = "json_rules::object")]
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
    /// A description of the motion, e.g. "a person waves with their right hand" (not blank, at
    /// most 1000 characters; a text longer than the prompt budget is cut at a word boundary,
    /// see `stats.prompt_truncated`).
    #[schema(min_length = 1, max_length = 1000, pattern = "\\S")]
    pub text: String,
    /// Include the raw 263-d HumanML3D features of each frame.
    #[serde(default)]
    pub include_features: bool,
    #[serde(default)]
    pub format: HumanFormat,
    #[serde(default, deserialize_with = "json_rules::object")]
    pub options: GenerationOptions,
    #[serde(default)]
    pub stream: bool,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HumanAnswerRequest {
    /// A situational question, e.g. "How would someone greet a friend across the street?" (not
    /// blank, at most 1000 characters; a question longer than the prompt budget is cut at a
    /// word boundary, see `stats.prompt_truncated`).
    #[schema(min_length = 1, max_length = 1000, pattern = "\\S")]
    pub question: String,
    #[serde(default)]
    pub include_features: bool,
    #[serde(default)]
    pub format: HumanFormat,
    #[serde(default, deserialize_with = "json_rules::object")]
    pub options: GenerationOptions,
    #[serde(default)]
    pub stream: bool,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct HumanCaptionRequest {
    /// Joint positions [frames][22][3] (metres, Y up), at least 5 frames (features, one token
    /// per 4 of them, are taken between frames); give exactly one of joints, features, tokens.
    #[schema(min_items = 5)]
    pub joints: Option<Vec<Vec<[f32; 3]>>>,
    /// HumanML3D features [frames][263] (not normalised), at least 4 frames.
    #[schema(min_items = 4)]
    pub features: Option<Vec<Vec<f32>>>,
    /// Human motion codes (codebook indices, see GET /v1/models).
    #[schema(min_items = 1)]
    #[serde(default, deserialize_with = "json_rules::option_vec")]
    pub tokens: Option<Vec<u32>>,
    #[serde(default, deserialize_with = "json_rules::object")]
    pub options: GenerationOptions,
}

#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotCaptionRequest {
    /// Body velocities [frames][3] = (v_forward, v_left, yaw_rate) at 20 fps, at least 4 frames;
    /// or give tokens.
    #[schema(min_items = 4)]
    pub velocities: Option<Vec<[f32; 3]>>,
    /// Robot motion codes (codebook indices).
    #[schema(min_items = 1)]
    #[serde(default, deserialize_with = "json_rules::option_vec")]
    pub tokens: Option<Vec<u32>>,
    #[serde(default, deserialize_with = "json_rules::object")]
    pub options: GenerationOptions,
}

impl From<&GenerationOptions> for ClientOptions {
    fn from(o: &GenerationOptions) -> Self {
        ClientOptions {
            n: o.n,
            seed: o.seed,
            max_tokens: o.max_tokens,
            min_tokens: o.min_tokens,
            temperature: o.sampling.temperature,
            top_k: o.sampling.top_k,
            top_p: o.sampling.top_p,
            greedy: o.sampling.greedy,
            best_of: o.best_of,
            split_clauses: o.split_clauses,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Gait {
    Trot,
    Gallop,
}

impl From<template::Gait> for Gait {
    fn from(g: template::Gait) -> Self {
        match g {
            template::Gait::Trot => Gait::Trot,
            template::Gait::Gallop => Gait::Gallop,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FinishReason {
    /// The model emitted the task's end token.
    EndToken,
    /// The answer reached its length limit.
    Length,
}

impl From<stepper::FinishReason> for FinishReason {
    fn from(f: stepper::FinishReason) -> Self {
        match f {
            stepper::FinishReason::EndToken => FinishReason::EndToken,
            stepper::FinishReason::Length => FinishReason::Length,
        }
    }
}

/// A planar pose in the start frame (x forward, y left, metres). The heading is not wrapped:
/// it is the total turn in radians (counter-clockwise positive), so two full turns read 4 pi.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, ToSchema)]
pub struct Pose2 {
    pub x: f32,
    pub y: f32,
    pub heading: f32,
}

impl From<robot::Pose2> for Pose2 {
    fn from(p: robot::Pose2) -> Self {
        Pose2 {
            x: p.x,
            y: p.y,
            heading: p.heading,
        }
    }
}

/// Where a goal-task sample ended relative to its goal cell.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct GoalOutcome {
    pub cell: u32,
    /// The cell of the end position (None: outside the grid).
    pub end_cell: Option<u32>,
    pub reached: bool,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct RobotSample {
    pub gait: Option<Gait>,
    /// Robot motion codes (VQ-VAE codebook indices).
    pub tokens: Vec<u32>,
    pub finish_reason: FinishReason,
    pub fps: f32,
    pub duration_s: f32,
    /// Per frame (v_forward m/s, v_left m/s, yaw_rate rad/s) in the body frame.
    #[schema(value_type = Vec<Vec<f32>>)]
    pub velocities: Vec<[f32; 3]>,
    /// Per frame end, (x, y, heading) in the start frame (x forward, y left).
    #[schema(value_type = Vec<Vec<f32>>)]
    pub path: Vec<[f32; 3]>,
    pub end_pose: Pose2,
    /// Goal requests only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal: Option<GoalOutcome>,
}

impl From<output::RobotSample> for RobotSample {
    fn from(s: output::RobotSample) -> Self {
        RobotSample {
            gait: s.gait.map(Gait::from),
            tokens: s.tokens,
            finish_reason: s.finish_reason.into(),
            fps: s.fps,
            duration_s: s.duration_s,
            velocities: s.velocities.iter().map(|v| v.to_array()).collect(),
            path: s.path.iter().map(|p| [p.x, p.y, p.heading]).collect(),
            end_pose: s.end_pose.into(),
            goal: s.goal.map(|g| GoalOutcome {
                cell: g.cell,
                end_cell: g.end_cell,
                reached: g.reached,
            }),
        }
    }
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct HumanSample {
    /// Human motion codes (VQ-VAE codebook indices).
    pub tokens: Vec<u32>,
    pub finish_reason: FinishReason,
    pub fps: f32,
    pub duration_s: f32,
    /// [frames][22][3], metres, Y up.
    #[schema(value_type = Vec<Vec<Vec<f32>>>)]
    pub joints: Vec<[[f32; 3]; 22]>,
    /// Raw 263-d HumanML3D features per frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub features: Option<Vec<Vec<f32>>>,
}

impl From<output::HumanSample> for HumanSample {
    fn from(s: output::HumanSample) -> Self {
        HumanSample {
            tokens: s.tokens,
            finish_reason: s.finish_reason.into(),
            fps: s.fps,
            duration_s: s.duration_s,
            joints: s.joints,
            features: s.features,
        }
    }
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct CaptionSample {
    pub text: String,
    pub finish_reason: FinishReason,
}

impl From<output::CaptionSample> for CaptionSample {
    fn from(s: output::CaptionSample) -> Self {
        CaptionSample {
            text: s.text,
            finish_reason: s.finish_reason.into(),
        }
    }
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ReplacedWord {
    /// As written in the request.
    pub word: String,
    /// What the model read instead; empty when the word was left out (one the model never
    /// read, with no synonym).
    pub read_as: String,
}

impl From<&Replacement> for ReplacedWord {
    fn from(r: &Replacement) -> Self {
        ReplacedWord {
            word: r.word.clone(),
            read_as: r.read_as.clone(),
        }
    }
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct RequestStats {
    pub prompt_tokens: usize,
    /// The text was cut to its longest prefix (at a word boundary) that fits the bundle's
    /// prompt budget (GET /v1/models' `limits.max_prompt_tokens`).
    pub prompt_truncated: bool,
    /// Words of the text that the model never read in training, each replaced by a synonym
    /// that it did read (the bundle's `synonyms.tsv`) or, without one, left out (`read_as`
    /// empty; the bundle's `known_words.txt`), in the order they occur.
    pub replaced_words: Vec<ReplacedWord>,
    /// Candidates drawn per returned sample (`options.best_of`, held to 32 / `n` and to the
    /// server's batch); the token counts include every candidate.
    #[schema(minimum = 1)]
    pub best_of: usize,
    /// The clauses a text-to-robot or text-to-human text was answered as, one after the other,
    /// each as the model read it (`options.split_clauses`); empty when it was read whole.
    pub clauses: Vec<String>,
    pub generated_tokens: usize,
    pub queue_ms: f64,
    pub inference_ms: f64,
    pub total_ms: f64,
}

impl<T> From<&Report<T>> for RequestStats {
    fn from(r: &Report<T>) -> Self {
        let s = &r.stats;
        RequestStats {
            prompt_tokens: s.prompt_tokens,
            prompt_truncated: s.prompt_truncated,
            replaced_words: s.replaced_words.iter().map(ReplacedWord::from).collect(),
            clauses: s.clauses.clone(),
            best_of: s.best_of,
            generated_tokens: s.generated_tokens,
            queue_ms: s.queue_ms,
            inference_ms: s.inference_ms,
            total_ms: s.total_ms,
        }
    }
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

/// The response body of a motion task: the request's identity, its stats and its samples.
macro_rules! motion_response {
    ($($sample:ty => $response:ident),+) => {$(
        impl From<Finished<$sample>> for $response {
            fn from(f: Finished<$sample>) -> Self {
                $response {
                    id: f.id,
                    task: f.task.into(),
                    seed: f.seed,
                    stats: (&f.report).into(),
                    samples: f.report.samples.into_iter().map(Into::into).collect(),
                }
            }
        }
    )+};
}

motion_response!(output::RobotSample => RobotMotionResponse, output::HumanSample => HumanMotionResponse);

impl From<Finished<output::CaptionSample>> for CaptionResponse {
    fn from(f: Finished<output::CaptionSample>) -> Self {
        CaptionResponse {
            id: f.id,
            task: f.task.into(),
            seed: f.seed,
            stats: (&f.report).into(),
            input_tokens: f.report.input_codes,
            samples: f.report.samples.into_iter().map(Into::into).collect(),
        }
    }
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
    /// Words and phrases outside the model's training texts that text prompts replace with a
    /// synonym it read (the bundle's `synonyms.tsv`; responses list the replacements in
    /// `stats.replaced_words`).
    pub synonyms: usize,
    /// Words of the model's training texts (the bundle's `known_words.txt`); a word of a text
    /// prompt that is none of them, nor a form of one, and has no synonym is left out (0: no
    /// list, every word is read).
    pub known_words: usize,
    /// Text-to-robot and text-to-human texts that chain clauses are answered clause by clause
    /// unless a request's `options.split_clauses` says otherwise.
    pub split_clauses: bool,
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
    /// Goal requests re-aim the model every this many motion tokens unless they say
    /// otherwise (0: open loop).
    pub replan_tokens: usize,
}

#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct GptInfo {
    pub n_layer: usize,
    pub n_head: usize,
    pub n_embd: usize,
    pub n_positions: usize,
}

/// One server-sent event of a streamed generation (`"stream": true`), as an SSE client reads it.
#[derive(Debug, Clone, ToSchema)]
pub struct StreamEvent {
    pub event: StreamEventName,
    /// The event's JSON: `admitted` {id, seed, queue_ms}; `tokens` {sample, gait, tokens} (codes
    /// as they are drawn); `chunk` {sample, chunk} (frames that can no longer change); `done`
    /// the body the same request answers with unstreamed; `error` an error body.
    pub data: String,
}

#[derive(Debug, Clone, Copy, ToSchema)]
#[schema(rename_all = "lowercase")]
pub enum StreamEventName {
    Admitted,
    Tokens,
    Chunk,
    Done,
    Error,
}

impl StreamEventName {
    pub fn name(self) -> &'static str {
        match self {
            StreamEventName::Admitted => "admitted",
            StreamEventName::Tokens => "tokens",
            StreamEventName::Chunk => "chunk",
            StreamEventName::Done => "done",
            StreamEventName::Error => "error",
        }
    }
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
