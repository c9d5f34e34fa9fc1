//! Validation and engine calls shared by the REST and gRPC front ends: both turn their bodies
//! into the same engine jobs, with the same limits and the same error messages.

use super::error::ApiError;
use super::types::{GenerationOptions, GoalPoint};
use crate::engine::batcher::{record_outcome, Engine, EngineEvent, Job, RequestStats, Submission};
use crate::engine::generate::{
    motion_to_input, GenerationRequest, MotionInput, Sample, MAX_SAMPLES,
};
use crate::engine::sampling::SamplingParams;
use crate::model::template::{Gait, Task, TaskInput};
use crate::motion::human::Pose;
use crate::motion::robot::{BodyVelocity, GoalGrid};

/// Longest text (characters) accepted in a prompt.
pub const MAX_TEXT_CHARS: usize = 1000;

pub fn invalid(message: impl Into<String>) -> ApiError {
    ApiError::Invalid(message.into())
}

pub fn check_text(field: &str, text: &str) -> Result<String, ApiError> {
    let trimmed = text.trim();
    if trimmed.is_empty() {
        return Err(invalid(format!("{field} must not be empty")));
    }
    let chars = trimmed.chars().count();
    if chars > MAX_TEXT_CHARS {
        return Err(invalid(format!(
            "{field} has {chars} characters, at most {MAX_TEXT_CHARS} are accepted"
        )));
    }
    Ok(trimmed.to_string())
}

pub fn check_finite(field: &str, values: impl IntoIterator<Item = f32>) -> Result<(), ApiError> {
    match values.into_iter().position(|v| !v.is_finite()) {
        Some(i) => Err(invalid(format!(
            "{field}: value {i} is not a finite number"
        ))),
        None => Ok(()),
    }
}

pub fn sampling(options: &GenerationOptions) -> Result<SamplingParams, ApiError> {
    let d = SamplingParams::default();
    let s = &options.sampling;
    let params = SamplingParams {
        temperature: s.temperature.unwrap_or(d.temperature),
        top_k: match s.top_k {
            Some(0) => None,
            Some(k) => Some(k),
            None => d.top_k,
        },
        top_p: s.top_p.unwrap_or(d.top_p),
        greedy: s.greedy,
    };
    params.validate().map_err(|e| invalid(e.to_string()))?;
    Ok(params)
}

pub fn request(
    task: Task,
    input: TaskInput,
    gait: Option<Gait>,
    options: &GenerationOptions,
) -> Result<GenerationRequest, ApiError> {
    let samples = options.n.unwrap_or(1);
    if samples == 0 || samples > MAX_SAMPLES {
        return Err(invalid(format!(
            "n must be between 1 and {MAX_SAMPLES}, got {samples}"
        )));
    }
    Ok(GenerationRequest {
        task,
        input,
        gait,
        sampling: sampling(options)?,
        seed: options.seed.unwrap_or_else(rand::random),
        samples,
        max_new_tokens: options.max_tokens,
        min_new_tokens: options.min_tokens,
    })
}

pub fn parse_gait(gait: &Option<String>) -> Result<Option<Gait>, ApiError> {
    gait.as_deref()
        .map(|g| g.parse::<Gait>().map_err(|e| invalid(e.to_string())))
        .transpose()
}

/// What a finished request answers with.
pub struct Finished {
    pub id: u64,
    pub seed: u64,
    pub samples: Vec<Sample>,
    pub stats: RequestStats,
}

/// Waits for the engine's verdict. Dropping this future (the client went away) drops the
/// submission, which cancels the request at the next decode step.
pub async fn wait(mut submission: Submission, seed: u64) -> Result<Finished, ApiError> {
    while let Some(event) = submission.events.recv().await {
        match event {
            EngineEvent::Finished { samples, stats } => {
                return Ok(Finished {
                    id: submission.id,
                    seed,
                    samples,
                    stats,
                });
            }
            EngineEvent::Failed(e) => return Err(e.into()),
            _ => {}
        }
    }
    Err(ApiError::Internal("the engine dropped the request".into()))
}

pub fn submit(engine: &Engine, task: Task, job: Job) -> Result<Submission, ApiError> {
    engine.submit(job).map_err(|e| {
        let error = ApiError::from(e);
        record_outcome(task, error.code());
        error
    })
}

/// Encodes an uploaded motion on a blocking thread (the VQ-VAE encoder is model work).
pub async fn encode_motion(engine: &Engine, motion: MotionInput) -> Result<TaskInput, ApiError> {
    let bundle = engine.bundle().clone();
    tokio::task::spawn_blocking(move || motion_to_input(&bundle, motion))
        .await
        .map_err(|e| ApiError::Internal(format!("encoding task: {e}")))?
        .map_err(|e| invalid(e.to_string()))
}

/// The goal cell of a goal request given as a position or as a cell.
pub fn goal_cell(
    grid: &GoalGrid,
    goal: Option<GoalPoint>,
    cell: Option<u32>,
) -> Result<u32, ApiError> {
    match (goal, cell) {
        (Some(GoalPoint { x, y }), None) => {
            check_finite("goal", [x, y])?;
            grid.cell_of(x, y).ok_or_else(|| {
                let half = grid.size_m() / 2.0;
                invalid(format!("goal ({x}, {y}) is outside the goal grid: x and y must lie in [-{half}, {half})"))
            })
        }
        (None, Some(cell)) if cell < grid.cell_count() => Ok(cell),
        (None, Some(cell)) => Err(invalid(format!(
            "cell {cell} is outside the grid of {} cells",
            grid.cell_count()
        ))),
        _ => Err(invalid("give exactly one of goal or cell")),
    }
}

/// A human motion given as joints, features or tokens (exactly one).
pub fn human_motion_input(
    joints: Option<Vec<Vec<[f32; 3]>>>,
    features: Option<Vec<Vec<f32>>>,
    tokens: Option<Vec<u32>>,
) -> Result<MotionInput, ApiError> {
    Ok(match (joints, features, tokens) {
        (Some(joints), None, None) => {
            let poses = joints
                .into_iter()
                .enumerate()
                .map(|(i, frame)| {
                    let pose: Pose = frame.try_into().map_err(|f: Vec<[f32; 3]>| {
                        invalid(format!("joints[{i}] has {} joints, expected 22", f.len()))
                    })?;
                    check_finite("joints", pose.iter().flatten().copied())?;
                    Ok(pose)
                })
                .collect::<Result<Vec<Pose>, ApiError>>()?;
            MotionInput::HumanJoints(poses)
        }
        (None, Some(features), None) => {
            if let Some((i, f)) = features
                .iter()
                .enumerate()
                .find(|(_, f)| f.len() != crate::motion::human::FEATURE_DIM)
            {
                return Err(invalid(format!(
                    "features[{i}] has {} values, expected 263",
                    f.len()
                )));
            }
            let flat: Vec<f32> = features.into_iter().flatten().collect();
            check_finite("features", flat.iter().copied())?;
            MotionInput::HumanFeatures(flat)
        }
        (None, None, Some(tokens)) => MotionInput::HumanCodes(tokens),
        _ => return Err(invalid("give exactly one of joints, features or tokens")),
    })
}

/// A robot motion given as velocities or tokens (exactly one).
pub fn robot_motion_input(
    velocities: Option<Vec<[f32; 3]>>,
    tokens: Option<Vec<u32>>,
) -> Result<MotionInput, ApiError> {
    Ok(match (velocities, tokens) {
        (Some(v), None) => {
            check_finite("velocities", v.iter().flatten().copied())?;
            MotionInput::RobotVelocities(
                v.into_iter()
                    .map(|[f, l, y]| BodyVelocity::new(f, l, y))
                    .collect(),
            )
        }
        (None, Some(tokens)) => MotionInput::RobotCodes(tokens),
        _ => return Err(invalid("give exactly one of velocities or tokens")),
    })
}

/// Samples of one kind, or an internal error if the engine answered another kind.
pub fn samples_of<T>(
    samples: Vec<Sample>,
    pick: impl Fn(Sample) -> Option<T>,
) -> Result<Vec<T>, ApiError> {
    samples
        .into_iter()
        .map(|s| pick(s).ok_or_else(|| ApiError::Internal("unexpected sample kind".into())))
        .collect()
}
