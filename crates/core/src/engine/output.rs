//! What each task answers, per sample, and how finished sequences become it: answers parsed,
//! motions of all finished requests decoded by the VQ-VAE in shared batches, then converted per
//! embodiment into the request's own sample type.

use std::collections::BTreeMap;

use candle_core::{DType, Tensor};

use super::generate::GenerateError;
use super::stepper::{FinishReason, Sequence};
use crate::model::bundle::{ModelBundle, MotionTokenizer};
use crate::model::template::{Answer, Gait, OutputError, OutputKind};
use crate::motion::human::{self, Pose};
use crate::motion::robot::{self, BodyVelocity, Pose2};

/// A generated robot motion.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSample {
    pub gait: Option<Gait>,
    /// Robot motion codes (VQ-VAE codebook indices).
    pub tokens: Vec<u32>,
    pub finish_reason: FinishReason,
    pub fps: f32,
    pub duration_s: f32,
    /// Per frame, in the body frame.
    pub velocities: Vec<BodyVelocity>,
    /// Per frame end, in the start frame.
    pub path: Vec<Pose2>,
    pub end_pose: Pose2,
    /// Goal requests only.
    pub goal: Option<GoalOutcome>,
}

/// Where a goal-task sample ended relative to its goal cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GoalOutcome {
    pub cell: u32,
    /// The cell of the end position (None: outside the grid).
    pub end_cell: Option<u32>,
    pub reached: bool,
}

/// A generated human motion.
#[derive(Debug, Clone, PartialEq)]
pub struct HumanSample {
    /// Human motion codes (VQ-VAE codebook indices).
    pub tokens: Vec<u32>,
    pub finish_reason: FinishReason,
    pub fps: f32,
    pub duration_s: f32,
    /// Joint positions per frame, metres, Y up.
    pub joints: Vec<Pose>,
    /// Raw 263-d HumanML3D features per frame, when asked for.
    pub features: Option<Vec<Vec<f32>>>,
}

/// A generated caption.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CaptionSample {
    pub text: String,
    pub finish_reason: FinishReason,
}

/// How finished samples are turned into output.
#[derive(Debug, Clone, Copy, Default)]
pub struct FinishOptions {
    /// Include raw 263-d features of human motions.
    pub include_features: bool,
    /// The goal cell of a goal request (to report whether it was reached).
    pub goal_cell: Option<u32>,
}

/// A finished sequence's answer, parsed, with its motion decoded to raw features.
#[derive(Debug)]
pub struct Decoded {
    pub finish_reason: FinishReason,
    pub answer: DecodedAnswer,
}

#[derive(Debug)]
pub enum DecodedAnswer {
    Text(String),
    Motion {
        gait: Option<Gait>,
        codes: Vec<u32>,
        /// Raw (denormalised) features `[frames, width]`.
        features: Tensor,
    },
}

/// The sample type of a family of tasks, built from a decoded answer.
pub trait TaskOutput: Sized + Send + 'static {
    fn build(
        bundle: &ModelBundle,
        decoded: Decoded,
        options: &FinishOptions,
    ) -> Result<Self, GenerateError>;
}

fn not_motion() -> GenerateError {
    GenerateError::Invalid("the model answered text where a motion was asked for".into())
}

impl TaskOutput for RobotSample {
    fn build(
        bundle: &ModelBundle,
        decoded: Decoded,
        options: &FinishOptions,
    ) -> Result<Self, GenerateError> {
        let DecodedAnswer::Motion {
            gait,
            codes,
            features,
        } = decoded.answer
        else {
            return Err(not_motion());
        };
        let fps = bundle.config.motion.fps;
        let flat = features.flatten_all()?.to_vec1::<f32>()?;
        let velocities = robot::velocities_from_flat(&flat)?;
        let path = robot::integrate(&velocities, fps, Pose2::default())?;
        let end_pose = path.last().copied().unwrap_or_default();
        let grid = &bundle.config.goal_grid;
        let goal = options.goal_cell.map(|cell| GoalOutcome {
            cell,
            end_cell: grid.cell_of(end_pose.x, end_pose.y),
            reached: grid.contains(cell, end_pose.x, end_pose.y),
        });
        Ok(RobotSample {
            gait,
            tokens: codes,
            finish_reason: decoded.finish_reason,
            fps,
            duration_s: velocities.len() as f32 / fps,
            velocities,
            path,
            end_pose,
            goal,
        })
    }
}

impl TaskOutput for HumanSample {
    fn build(
        bundle: &ModelBundle,
        decoded: Decoded,
        options: &FinishOptions,
    ) -> Result<Self, GenerateError> {
        let DecodedAnswer::Motion {
            codes, features, ..
        } = decoded.answer
        else {
            return Err(not_motion());
        };
        let fps = bundle.config.motion.fps;
        let flat = features.flatten_all()?.to_vec1::<f32>()?;
        let joints = human::recover_from_ric(&flat)?;
        Ok(HumanSample {
            tokens: codes,
            finish_reason: decoded.finish_reason,
            fps,
            duration_s: joints.len() as f32 / fps,
            joints,
            features: options
                .include_features
                .then(|| features.to_vec2::<f32>())
                .transpose()?,
        })
    }
}

impl TaskOutput for CaptionSample {
    fn build(
        _bundle: &ModelBundle,
        decoded: Decoded,
        _options: &FinishOptions,
    ) -> Result<Self, GenerateError> {
        match decoded.answer {
            DecodedAnswer::Text(text) => Ok(CaptionSample {
                text,
                finish_reason: decoded.finish_reason,
            }),
            DecodedAnswer::Motion { .. } => Err(GenerateError::Invalid(
                "the model answered a motion where a caption was asked for".into(),
            )),
        }
    }
}

/// What a finished sequence answered, before motion decoding.
enum Parsed {
    Text(String),
    Motion { gait: Option<Gait>, codes: Vec<u32> },
}

fn parse(bundle: &ModelBundle, sequence: &Sequence) -> Result<Parsed, GenerateError> {
    let answer = match bundle
        .template
        .parse(&bundle.text, sequence.task, sequence.answer(), false)
    {
        // Ended or cut off (a max_tokens too small for one content token) before any content:
        // an empty result, which is what was asked for, not a failure.
        Err(OutputError::Empty) => {
            return Ok(match sequence.task.output() {
                OutputKind::Text => Parsed::Text(String::new()),
                _ => Parsed::Motion {
                    gait: sequence.forced_gait,
                    codes: Vec::new(),
                },
            })
        }
        answer => answer?,
    };
    Ok(match answer {
        Answer::Text(text) => Parsed::Text(text),
        Answer::Motion { gait, codes } => Parsed::Motion {
            gait: gait.or(sequence.forced_gait),
            codes,
        },
    })
}

/// Parses finished sequences and decodes their motions. Motions of one embodiment and length
/// are decoded in one VQ-VAE batch, whichever requests they belong to. A motion whose features
/// were already decoded (`streamed[i]`, from its stream: `[frames, width]` raw features) is
/// not decoded again when they cover all its codes; `streamed` may be shorter than
/// `sequences` (missing entries count as None).
pub fn decode_finished(
    bundle: &ModelBundle,
    sequences: &[&Sequence],
    streamed: &[Option<Tensor>],
) -> Vec<Result<Decoded, GenerateError>> {
    let parsed: Vec<Result<Parsed, GenerateError>> =
        sequences.iter().map(|s| parse(bundle, s)).collect();
    let mut features: Vec<Option<Result<Tensor, GenerateError>>> =
        sequences.iter().map(|_| None).collect();
    for (kind, tokenizer) in [
        (OutputKind::RobotMotion, &bundle.robot),
        (OutputKind::HumanMotion, &bundle.human),
    ] {
        let frames_per_token = tokenizer.vqvae.frames_per_token();
        let members: Vec<(usize, &[u32])> = parsed
            .iter()
            .enumerate()
            .filter(|(i, _)| sequences[*i].task.output() == kind)
            .filter_map(|(i, p)| match p {
                Ok(Parsed::Motion { codes, .. }) => Some((i, codes.as_slice())),
                _ => None,
            })
            .filter(|&(i, codes)| {
                let released = streamed.get(i).and_then(Option::as_ref).filter(|t| {
                    t.dim(0)
                        .is_ok_and(|frames| frames == codes.len() * frames_per_token)
                });
                if let Some(released) = released {
                    features[i] = Some(Ok(released.clone()));
                }
                released.is_none()
            })
            .collect();
        let (empty, members): (Vec<_>, Vec<_>) =
            members.into_iter().partition(|(_, codes)| codes.is_empty());
        for (i, _) in empty {
            let width = tokenizer.vqvae.config().input_dim;
            features[i] = Some(
                Tensor::zeros((0, width), DType::F32, tokenizer.vqvae.device()).map_err(Into::into),
            );
        }
        for (i, decoded) in decode_grouped(tokenizer, &members) {
            features[i] = Some(decoded);
        }
    }
    parsed
        .into_iter()
        .zip(features)
        .zip(sequences)
        .map(|((parsed, features), sequence)| {
            let finish_reason = sequence.finish.unwrap_or(FinishReason::Length);
            let answer = match parsed? {
                Parsed::Text(text) => DecodedAnswer::Text(text),
                Parsed::Motion { gait, codes } => DecodedAnswer::Motion {
                    gait,
                    codes,
                    features: features.unwrap_or_else(|| Err(not_motion()))?,
                },
            };
            Ok(Decoded {
                finish_reason,
                answer,
            })
        })
        .collect()
}

/// Decodes code sequences, batching those of equal length (a batch must not mix lengths: the
/// decoder's zero padding at the ends would differ).
fn decode_grouped(
    tokenizer: &MotionTokenizer,
    members: &[(usize, &[u32])],
) -> Vec<(usize, Result<Tensor, GenerateError>)> {
    let mut by_length: BTreeMap<usize, Vec<(usize, &[u32])>> = BTreeMap::new();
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
