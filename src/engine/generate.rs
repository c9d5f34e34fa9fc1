//! From a validated request to finished samples: prompt building, the sequences to decode and
//! turning their tokens into motion or text. The CLI runs it in one batch; the server's batcher
//! uses the same pieces around its own loop.

use candle_core::Tensor;
use serde::Serialize;

use super::sampling::{sample_seed, SamplingError, SamplingParams};
use super::stepper::{run_to_completion, AnswerLength, FinishReason, Sequence, Stepper};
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
    /// Content tokens before the answer may end (motion codes: 0.2 s each).
    pub min_new_tokens: Option<usize>,
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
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

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct HumanSample {
    /// Human motion codes (VQ-VAE codebook indices).
    pub tokens: Vec<u32>,
    pub finish_reason: FinishReason,
    pub fps: f32,
    pub duration_s: f32,
    /// [frames][22][3], metres, Y up.
    #[schema(value_type = Vec<Vec<Vec<f32>>>)]
    pub joints: Vec<Pose>,
    /// Raw 263-d HumanML3D features per frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub features: Option<Vec<Vec<f32>>>,
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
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
    let min_new = request.min_new_tokens.unwrap_or(0);
    if min_new > max_new {
        return Err(GenerateError::Invalid(format!(
            "min_tokens {min_new} is more than max_tokens {max_new}"
        )));
    }
    let length = AnswerLength {
        min: min_new,
        max: max_new,
    };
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
                length,
            )
        })
        .collect())
}

/// What a finished sequence answered, before motion decoding.
enum Parsed {
    Text(String),
    Motion { gait: Option<Gait>, codes: Vec<u32> },
}

fn parse(bundle: &ModelBundle, sequence: &Sequence) -> Result<Parsed, GenerateError> {
    let answer = bundle
        .template
        .parse(&bundle.text, sequence.task, sequence.answer(), false)?;
    Ok(match answer {
        Answer::Text(text) => Parsed::Text(text),
        Answer::Motion { gait, codes } => Parsed::Motion {
            gait: gait.or(sequence.forced_gait),
            codes,
        },
    })
}

/// Where a goal-task sample ended relative to its goal cell.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct GoalOutcome {
    pub cell: u32,
    /// The cell of the end position (None: outside the grid).
    pub end_cell: Option<u32>,
    pub reached: bool,
}

/// How finished samples are turned into output.
#[derive(Debug, Clone, Copy, Default)]
pub struct FinishOptions {
    /// Include raw 263-d features of human motions.
    pub include_features: bool,
    /// The goal cell of a goal request (to report whether it was reached).
    pub goal_cell: Option<u32>,
}

/// Turns finished sequences into samples. Motions of one embodiment and length are decoded by
/// the VQ-VAE in one batch.
pub fn finish_all(
    bundle: &ModelBundle,
    items: &[(&Sequence, FinishOptions)],
) -> Vec<Result<Sample, GenerateError>> {
    let sequences: Vec<&Sequence> = items.iter().map(|(s, _)| *s).collect();
    let parsed: Vec<Result<Parsed, GenerateError>> =
        sequences.iter().map(|s| parse(bundle, s)).collect();
    let mut features: Vec<Option<Result<Tensor, GenerateError>>> =
        sequences.iter().map(|_| None).collect();
    for kind in [OutputKind::RobotMotion, OutputKind::HumanMotion] {
        let tokenizer = match kind {
            OutputKind::RobotMotion => &bundle.robot,
            _ => &bundle.human,
        };
        let members: Vec<(usize, &[u32])> = parsed
            .iter()
            .enumerate()
            .filter(|(i, _)| sequences[*i].task.output() == kind)
            .filter_map(|(i, p)| match p {
                Ok(Parsed::Motion { codes, .. }) => Some((i, codes.as_slice())),
                _ => None,
            })
            .collect();
        for (i, decoded) in decode_grouped(tokenizer, &members) {
            features[i] = Some(decoded);
        }
    }
    parsed
        .into_iter()
        .zip(features)
        .zip(items)
        .map(|((parsed, features), (sequence, options))| {
            let finish_reason = sequence.finish.unwrap_or(FinishReason::Length);
            match parsed? {
                Parsed::Text(text) => Ok(Sample::Caption(CaptionSample {
                    text,
                    finish_reason,
                })),
                Parsed::Motion { gait, codes } => {
                    let features = features.expect("every motion was decoded")?;
                    if sequence.task.output() == OutputKind::RobotMotion {
                        robot_sample(
                            bundle,
                            gait,
                            codes,
                            &features,
                            finish_reason,
                            options.goal_cell,
                        )
                        .map(Sample::Robot)
                    } else {
                        human_sample(
                            bundle,
                            codes,
                            &features,
                            finish_reason,
                            options.include_features,
                        )
                        .map(Sample::Human)
                    }
                }
            }
        })
        .collect()
}

/// Decodes code sequences, batching those of equal length (a batch must not mix lengths: the
/// decoder's zero padding at the ends would differ).
fn decode_grouped(
    tokenizer: &MotionTokenizer,
    members: &[(usize, &[u32])],
) -> Vec<(usize, Result<Tensor, GenerateError>)> {
    let mut by_length: std::collections::BTreeMap<usize, Vec<(usize, &[u32])>> = Default::default();
    for &(i, codes) in members {
        by_length.entry(codes.len()).or_default().push((i, codes));
    }
    let mut out = Vec::with_capacity(members.len());
    for group in by_length.values() {
        let codes: Vec<&[u32]> = group.iter().map(|(_, c)| *c).collect();
        match tokenizer.decode_batch(&codes) {
            Ok(decoded) => out.extend(
                group
                    .iter()
                    .map(|(i, _)| *i)
                    .zip(decoded.into_iter().map(Ok)),
            ),
            Err(e) => {
                let message = e.to_string();
                out.extend(
                    group
                        .iter()
                        .map(|(i, _)| (*i, Err(GenerateError::Invalid(message.clone())))),
                );
            }
        }
    }
    out
}

fn robot_sample(
    bundle: &ModelBundle,
    gait: Option<Gait>,
    codes: Vec<u32>,
    features: &Tensor,
    finish_reason: FinishReason,
    goal_cell: Option<u32>,
) -> Result<RobotSample, GenerateError> {
    let fps = bundle.config.motion.fps;
    let flat = features.flatten_all()?.to_vec1::<f32>()?;
    let velocities = robot::velocities_from_flat(&flat)?;
    let path = robot::integrate(&velocities, fps, Pose2::default())?;
    let end_pose = path.last().copied().unwrap_or_default();
    let grid = &bundle.config.goal_grid;
    let goal = goal_cell.map(|cell| GoalOutcome {
        cell,
        end_cell: grid.cell_of(end_pose.x, end_pose.y),
        reached: grid.contains(cell, end_pose.x, end_pose.y),
    });
    Ok(RobotSample {
        gait,
        tokens: codes,
        finish_reason,
        fps,
        duration_s: velocities.len() as f32 / fps,
        end_pose,
        velocities: velocities.iter().map(|v| v.to_array()).collect(),
        path: path.iter().map(|p| [p.x, p.y, p.heading]).collect(),
        goal,
    })
}

fn human_sample(
    bundle: &ModelBundle,
    codes: Vec<u32>,
    features: &Tensor,
    finish_reason: FinishReason,
    include_features: bool,
) -> Result<HumanSample, GenerateError> {
    let fps = bundle.config.motion.fps;
    let flat = features.flatten_all()?.to_vec1::<f32>()?;
    let joints = human::recover_from_ric(&flat)?;
    Ok(HumanSample {
        tokens: codes,
        finish_reason,
        fps,
        duration_s: joints.len() as f32 / fps,
        joints,
        features: include_features
            .then(|| features.to_vec2::<f32>())
            .transpose()?,
    })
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
    let options = FinishOptions {
        include_features,
        goal_cell: request.goal_cell(),
    };
    let items: Vec<(&Sequence, FinishOptions)> = sequences.iter().map(|s| (s, options)).collect();
    finish_all(bundle, &items).into_iter().collect()
}

impl GenerationRequest {
    pub fn goal_cell(&self) -> Option<u32> {
        match self.input {
            TaskInput::GoalCell(cell) => Some(cell),
            _ => None,
        }
    }
}
