//! From a validated request to finished samples: prompt building, the sequences to decode and
//! turning their tokens into motion or text. The CLI runs it in one batch; the server's batcher
//! uses the same pieces around its own loop.

use candle_core::Tensor;
use serde::Serialize;

use super::sampling::{sample_seed, SamplingError, SamplingParams};
use super::stepper::{run_to_completion, FinishReason, Sequence, Stepper};
use crate::model::bundle::{ModelBundle, MotionTokenizer};
use crate::model::gpt2::GptError;
use crate::model::template::{Answer, Gait, OutputKind, Task, TaskInput, TemplateError};
use crate::model::vqvae::VqVaeError;
use crate::motion::human::{self, HumanMotionError, Pose};
use crate::motion::robot::{self, BodyVelocity, Pose2, RobotMotionError};

/// Most samples one request may ask for.
pub const MAX_SAMPLES: usize = 32;

#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Template(#[from] TemplateError),
    #[error(transparent)]
    Sampling(#[from] SamplingError),
    #[error("model: {0}")]
    Model(#[from] GptError),
    #[error("motion tokenizer: {0}")]
    VqVae(#[from] VqVaeError),
    #[error("human motion: {0}")]
    Human(#[from] HumanMotionError),
    #[error("robot motion: {0}")]
    Robot(#[from] RobotMotionError),
    #[error("the model's answer is malformed: {0}")]
    Output(#[from] crate::model::template::OutputError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// A motion given to a captioning task, in any of the forms clients have.
#[derive(Debug, Clone)]
pub enum MotionInput {
    HumanCodes(Vec<u32>),
    /// HumanML3D features, flat `[frames, 263]`, not normalised.
    HumanFeatures(Vec<f32>),
    HumanJoints(Vec<Pose>),
    RobotCodes(Vec<u32>),
    RobotVelocities(Vec<BodyVelocity>),
}

#[derive(Debug, Clone)]
pub struct GenerationRequest {
    pub task: Task,
    pub input: TaskInput,
    pub gait: Option<Gait>,
    pub sampling: SamplingParams,
    pub seed: u64,
    pub samples: usize,
    /// Answer length limit in tokens; the bundle's limit for the task when absent.
    pub max_new_tokens: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RobotSample {
    pub gait: Option<Gait>,
    /// Robot motion codes (VQ-VAE codebook indices).
    pub tokens: Vec<u32>,
    pub finish_reason: FinishReason,
    pub fps: f32,
    pub duration_s: f32,
    /// Per frame (v_forward m/s, v_left m/s, yaw_rate rad/s) in the body frame.
    pub velocities: Vec<[f32; 3]>,
    /// Per frame end, (x, y, heading) in the start frame (x forward, y left).
    pub path: Vec<[f32; 3]>,
    pub end_pose: Pose2,
}

#[derive(Debug, Clone, Serialize)]
pub struct HumanSample {
    /// Human motion codes (VQ-VAE codebook indices).
    pub tokens: Vec<u32>,
    pub finish_reason: FinishReason,
    pub fps: f32,
    pub duration_s: f32,
    /// [frames][22][3], metres, Y up.
    pub joints: Vec<Pose>,
    /// Raw 263-d HumanML3D features per frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub features: Option<Vec<Vec<f32>>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CaptionSample {
    pub text: String,
    pub finish_reason: FinishReason,
}

#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum Sample {
    Robot(RobotSample),
    Human(HumanSample),
    Caption(CaptionSample),
}

/// Converts a motion to the codes a captioning prompt needs.
pub fn motion_to_input(
    bundle: &ModelBundle,
    motion: MotionInput,
) -> Result<TaskInput, GenerateError> {
    Ok(match motion {
        MotionInput::HumanCodes(codes) => TaskInput::HumanCodes(codes),
        MotionInput::RobotCodes(codes) => TaskInput::RobotCodes(codes),
        MotionInput::HumanFeatures(flat) => {
            TaskInput::HumanCodes(encode_flat(&bundle.human, flat, human::FEATURE_DIM)?)
        }
        MotionInput::HumanJoints(joints) => {
            let flat = human::joints_to_features(&joints)?;
            TaskInput::HumanCodes(encode_flat(&bundle.human, flat, human::FEATURE_DIM)?)
        }
        MotionInput::RobotVelocities(velocities) => {
            if let Some(i) = velocities.iter().position(|v| !v.is_finite()) {
                return Err(GenerateError::Invalid(format!(
                    "velocity {i} is not finite"
                )));
            }
            let flat = robot::velocities_to_flat(&velocities);
            TaskInput::RobotCodes(encode_flat(&bundle.robot, flat, 3)?)
        }
    })
}

fn encode_flat(
    tokenizer: &MotionTokenizer,
    flat: Vec<f32>,
    width: usize,
) -> Result<Vec<u32>, GenerateError> {
    let fpt = tokenizer.vqvae.frames_per_token();
    let frames = flat.len() / width;
    if !flat.len().is_multiple_of(width) || frames < fpt {
        return Err(GenerateError::Invalid(format!(
            "a motion needs at least {fpt} frames of {width} values, got {} values",
            flat.len()
        )));
    }
    let usable = frames - frames % fpt;
    let features =
        Tensor::from_vec(flat, (frames, width), tokenizer.vqvae.device())?.narrow(0, 0, usable)?;
    Ok(tokenizer.encode(&features)?)
}

/// The bundle's answer length limit for a task.
pub fn default_max_tokens(bundle: &ModelBundle, task: Task) -> usize {
    let m = &bundle.config.motion;
    let content = match task.output() {
        // One extra for the gait token of text-to-robot answers.
        OutputKind::RobotMotion => m.max_robot_tokens + 1,
        OutputKind::HumanMotion => m.max_human_tokens,
        OutputKind::Text => m.max_text_tokens,
    };
    content + 1
}

/// Validates a request and builds its sequences (one per sample, each with its own seed).
pub fn prepare(
    bundle: &ModelBundle,
    request: &GenerationRequest,
) -> Result<Vec<Sequence>, GenerateError> {
    request.sampling.validate()?;
    if request.samples == 0 || request.samples > MAX_SAMPLES {
        return Err(GenerateError::Invalid(format!(
            "samples must be between 1 and {MAX_SAMPLES}, got {}",
            request.samples
        )));
    }
    let limit = default_max_tokens(bundle, request.task);
    let max_new = request.max_new_tokens.unwrap_or(limit);
    if max_new == 0 || max_new > limit {
        return Err(GenerateError::Invalid(format!(
            "max_new_tokens must be between 1 and {limit} for task {}, got {max_new}",
            request.task
        )));
    }
    let prompt =
        bundle
            .template
            .prompt(&bundle.text, request.task, &request.input, request.gait)?;
    let max_prompt = bundle.config.motion.max_prompt_tokens;
    if prompt.len() > max_prompt {
        return Err(GenerateError::Invalid(format!(
            "the prompt is {} tokens long, at most {max_prompt} are accepted",
            prompt.len()
        )));
    }
    Ok((0..request.samples)
        .map(|i| {
            Sequence::new(
                &bundle.gpt,
                request.task,
                request.gait,
                prompt.clone(),
                request.sampling,
                sample_seed(request.seed, i),
                max_new,
            )
        })
        .collect())
}

/// Turns a finished sequence into its sample (VQ-VAE decoding and motion conversion).
pub fn finish(
    bundle: &ModelBundle,
    sequence: &Sequence,
    include_features: bool,
) -> Result<Sample, GenerateError> {
    let finish_reason = sequence.finish.unwrap_or(FinishReason::Length);
    let answer = bundle
        .template
        .parse(&bundle.text, sequence.task, sequence.answer(), false)?;
    let fps = bundle.config.motion.fps;
    match answer {
        Answer::Text(text) => Ok(Sample::Caption(CaptionSample {
            text,
            finish_reason,
        })),
        Answer::Motion { gait, codes } => match sequence.task.output() {
            OutputKind::RobotMotion => {
                let flat = bundle
                    .robot
                    .decode(&codes)?
                    .flatten_all()?
                    .to_vec1::<f32>()?;
                let velocities = robot::velocities_from_flat(&flat)?;
                let path = robot::integrate(&velocities, fps, Pose2::default())?;
                Ok(Sample::Robot(RobotSample {
                    gait: gait.or(sequence.forced_gait),
                    tokens: codes,
                    finish_reason,
                    fps,
                    duration_s: velocities.len() as f32 / fps,
                    end_pose: path.last().copied().unwrap_or_default(),
                    velocities: velocities.iter().map(|v| v.to_array()).collect(),
                    path: path.iter().map(|p| [p.x, p.y, p.heading]).collect(),
                }))
            }
            _ => {
                let features = bundle.human.decode(&codes)?;
                let flat = features.flatten_all()?.to_vec1::<f32>()?;
                let joints = human::recover_from_ric(&flat)?;
                Ok(Sample::Human(HumanSample {
                    tokens: codes,
                    finish_reason,
                    fps,
                    duration_s: joints.len() as f32 / fps,
                    joints,
                    features: include_features
                        .then(|| features.to_vec2::<f32>())
                        .transpose()?,
                }))
            }
        },
    }
}

/// Runs a request to completion, all its samples in one batch.
pub fn generate(
    bundle: &ModelBundle,
    request: &GenerationRequest,
    include_features: bool,
) -> Result<Vec<Sample>, GenerateError> {
    let mut sequences = prepare(bundle, request)?;
    let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
    run_to_completion(&mut stepper, &mut sequences)?;
    sequences
        .iter()
        .map(|s| finish(bundle, s, include_features))
        .collect()
}
