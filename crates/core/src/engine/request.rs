//! Generation requests as the domain sees them, and every check on them. The REST and gRPC
//! front-ends and the CLI only decode their own formats into a [`TaskRequest`]; whether it can
//! run is decided here, once, with the same messages for every caller.

use std::marker::PhantomData;

use super::generate::GenerateError;
use super::output::{CaptionSample, HumanSample, RobotSample};
use super::sampling::{sample_seed, SamplingParams};
use super::stepper::{AnswerLength, Sequence};
use crate::model::bundle::{ModelBundle, MotionTokenizer};
use crate::model::template::{Gait, OutputKind, Task, TaskInput};
use crate::motion::human::{self, Pose};
use crate::motion::robot::{self, BodyVelocity};

/// Most samples one request may ask for.
pub const MAX_SAMPLES: usize = 32;
/// Longest text (characters) accepted in a prompt.
pub const MAX_TEXT_CHARS: usize = 1000;

/// Where a goal request points: a position in metres in the start frame, or a grid cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    Point { x: f32, y: f32 },
    Cell(u32),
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

impl MotionInput {
    fn task(&self) -> Task {
        match self {
            MotionInput::HumanCodes(_)
            | MotionInput::HumanFeatures(_)
            | MotionInput::HumanJoints(_) => Task::CaptionHuman,
            MotionInput::RobotCodes(_) | MotionInput::RobotVelocities(_) => Task::CaptionRobot,
        }
    }
}

#[derive(Debug, Clone)]
enum Prompt {
    Text(String),
    Goal(Goal),
    Motion(MotionInput),
}

/// How to sample, how many samples and how long; checked by [`TaskRequest::check`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenerationParams {
    pub sampling: SamplingParams,
    /// Same request + same seed = same result.
    pub seed: u64,
    pub samples: usize,
    /// Answer length limit in tokens; the bundle's limit for the task when absent.
    pub max_new_tokens: Option<usize>,
    /// Content tokens before the answer may end (motion codes: 0.2 s each).
    pub min_new_tokens: Option<usize>,
}

impl GenerationParams {
    /// One sample with MotionGlot's sampling defaults.
    pub fn seeded(seed: u64) -> Self {
        Self {
            sampling: SamplingParams::default(),
            seed,
            samples: 1,
            max_new_tokens: None,
            min_new_tokens: None,
        }
    }
}

/// A request whose samples are of type `T`. Only the constructors pair a task with its output
/// type, so a result never has to be narrowed back.
#[derive(Debug, Clone)]
pub struct TaskRequest<T> {
    task: Task,
    prompt: Prompt,
    gait: Option<Gait>,
    pub params: GenerationParams,
    output: PhantomData<fn() -> T>,
}

impl<T> TaskRequest<T> {
    fn new(task: Task, prompt: Prompt, gait: Option<Gait>, params: GenerationParams) -> Self {
        Self {
            task,
            prompt,
            gait,
            params,
            output: PhantomData,
        }
    }

    pub fn task(&self) -> Task {
        self.task
    }

    pub fn seed(&self) -> u64 {
        self.params.seed
    }
}

impl TaskRequest<RobotSample> {
    /// Text to robot motion; `gait` forces the gait instead of letting the model choose.
    pub fn robot(text: impl Into<String>, gait: Option<Gait>, params: GenerationParams) -> Self {
        Self::new(Task::Robot, Prompt::Text(text.into()), gait, params)
    }

    /// Goal-conditioned robot motion.
    pub fn goal(goal: Goal, params: GenerationParams) -> Self {
        Self::new(Task::Goal, Prompt::Goal(goal), None, params)
    }
}

impl TaskRequest<HumanSample> {
    /// Text to human motion.
    pub fn human(text: impl Into<String>, params: GenerationParams) -> Self {
        Self::new(Task::Human, Prompt::Text(text.into()), None, params)
    }

    /// A situational question answered with human motion.
    pub fn answer(question: impl Into<String>, params: GenerationParams) -> Self {
        Self::new(Task::Answer, Prompt::Text(question.into()), None, params)
    }
}

impl TaskRequest<CaptionSample> {
    /// Captioning of a human or robot motion (the task follows the motion's embodiment).
    pub fn caption(motion: MotionInput, params: GenerationParams) -> Self {
        Self::new(motion.task(), Prompt::Motion(motion), None, params)
    }
}

/// A request that passed every check. Motions still to be encoded are encoded by
/// [`CheckedRequest::sequences`], on the model thread.
#[derive(Debug)]
pub struct CheckedRequest {
    pub task: Task,
    pub gait: Option<Gait>,
    pub params: GenerationParams,
    length: AnswerLength,
    prompt: CheckedPrompt,
    /// Prompt plus answer limit of every sample, known before any encoding.
    token_budget: usize,
    /// The goal cell of a goal request.
    pub goal_cell: Option<u32>,
}

#[derive(Debug)]
enum CheckedPrompt {
    Tokens(Vec<u32>),
    /// A motion whose codes make the prompt.
    Encode(MotionInput),
}

impl<T> TaskRequest<T> {
    /// Checks everything that can be checked without model work: texts, the goal, the motion's
    /// shape and length (before anything proportional to it is allocated), sampling, sample
    /// count and lengths. Text and code prompts are tokenised here.
    pub fn check(self, bundle: &ModelBundle) -> Result<CheckedRequest, GenerateError> {
        let (params, length) = check_params(bundle, self.task, &self.params)?;
        let max_prompt = bundle.config.motion.max_prompt_tokens;
        let mut goal_cell = None;
        let (prompt, prompt_len) = match self.prompt {
            Prompt::Text(text) => {
                let text = check_text(self.task, &text)?;
                let tokens = bundle.template.prompt(
                    &bundle.text,
                    self.task,
                    &TaskInput::Text(text),
                    self.gait,
                )?;
                let len = tokens.len();
                (CheckedPrompt::Tokens(tokens), len)
            }
            Prompt::Goal(goal) => {
                let cell = cell_of_goal(bundle, goal)?;
                goal_cell = Some(cell);
                let tokens = bundle.template.prompt(
                    &bundle.text,
                    self.task,
                    &TaskInput::GoalCell(cell),
                    None,
                )?;
                let len = tokens.len();
                (CheckedPrompt::Tokens(tokens), len)
            }
            Prompt::Motion(motion) => {
                let codes = code_count(bundle, &motion)?;
                // The template around the codes, measured on a one-code motion.
                let one_code = match self.task {
                    Task::CaptionHuman => TaskInput::HumanCodes(vec![0]),
                    _ => TaskInput::RobotCodes(vec![0]),
                };
                let overhead = bundle
                    .template
                    .prompt(&bundle.text, self.task, &one_code, None)?
                    .len()
                    - 1;
                let len = overhead + codes;
                if len > max_prompt {
                    return Err(GenerateError::Invalid(format!(
                        "the motion makes a prompt of {len} tokens ({codes} motion tokens), at most {max_prompt} are accepted"
                    )));
                }
                let prompt = match motion {
                    MotionInput::HumanCodes(codes) => {
                        CheckedPrompt::Tokens(bundle.template.prompt(
                            &bundle.text,
                            self.task,
                            &TaskInput::HumanCodes(codes),
                            None,
                        )?)
                    }
                    MotionInput::RobotCodes(codes) => {
                        CheckedPrompt::Tokens(bundle.template.prompt(
                            &bundle.text,
                            self.task,
                            &TaskInput::RobotCodes(codes),
                            None,
                        )?)
                    }
                    other => CheckedPrompt::Encode(other),
                };
                (prompt, len)
            }
        };
        if prompt_len > max_prompt {
            return Err(GenerateError::Invalid(format!(
                "the prompt is {prompt_len} tokens long, at most {max_prompt} are accepted"
            )));
        }
        Ok(CheckedRequest {
            task: self.task,
            gait: self.gait,
            token_budget: params.samples * (prompt_len + length.max),
            params,
            length,
            prompt,
            goal_cell,
        })
    }
}

impl CheckedRequest {
    pub fn samples(&self) -> usize {
        self.params.samples
    }

    /// Prompt plus answer limit, summed over the samples.
    pub fn token_budget(&self) -> usize {
        self.token_budget
    }

    /// The sequences to decode (one per sample, each with its own seed) and the motion codes
    /// of a captioning prompt. Encodes the motion of a captioning request (model work).
    pub fn sequences(
        &self,
        bundle: &ModelBundle,
    ) -> Result<(Vec<Sequence>, Vec<u32>), GenerateError> {
        let prompt = match &self.prompt {
            CheckedPrompt::Tokens(tokens) => tokens.clone(),
            CheckedPrompt::Encode(motion) => {
                let input = encode(bundle, motion)?;
                bundle
                    .template
                    .prompt(&bundle.text, self.task, &input, None)?
            }
        };
        let input_codes = match self.task.output() {
            OutputKind::Text => {
                let range = match self.task {
                    Task::CaptionHuman => &bundle.template.layout.human_motion,
                    _ => &bundle.template.layout.robot_motion,
                };
                prompt.iter().filter_map(|&id| range.code(id)).collect()
            }
            _ => Vec::new(),
        };
        let sequences = (0..self.params.samples)
            .map(|i| {
                Sequence::new(
                    &bundle.gpt,
                    self.task,
                    self.gait,
                    prompt.clone(),
                    self.params.sampling,
                    sample_seed(self.params.seed, i),
                    self.length,
                )
            })
            .collect();
        Ok((sequences, input_codes))
    }
}

fn invalid(message: String) -> GenerateError {
    GenerateError::Invalid(message)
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

fn check_params(
    bundle: &ModelBundle,
    task: Task,
    params: &GenerationParams,
) -> Result<(GenerationParams, AnswerLength), GenerateError> {
    params.sampling.validate()?;
    if params.samples == 0 || params.samples > MAX_SAMPLES {
        return Err(invalid(format!(
            "n must be between 1 and {MAX_SAMPLES}, got {}",
            params.samples
        )));
    }
    let limit = default_max_tokens(bundle, task);
    let max = params.max_new_tokens.unwrap_or(limit);
    if max == 0 || max > limit {
        return Err(invalid(format!(
            "max_tokens must be between 1 and {limit} for task {task}, got {max}"
        )));
    }
    let min = params.min_new_tokens.unwrap_or(0);
    if min > max {
        return Err(invalid(format!(
            "min_tokens {min} is more than max_tokens {max}"
        )));
    }
    Ok((*params, AnswerLength { min, max }))
}

fn check_text(task: Task, text: &str) -> Result<String, GenerateError> {
    let field = if task == Task::Answer {
        "question"
    } else {
        "text"
    };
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

fn cell_of_goal(bundle: &ModelBundle, goal: Goal) -> Result<u32, GenerateError> {
    let grid = &bundle.config.goal_grid;
    match goal {
        Goal::Point { x, y } => {
            if !(x.is_finite() && y.is_finite()) {
                return Err(invalid(format!("goal ({x}, {y}) is not a finite position")));
            }
            grid.cell_of(x, y).ok_or_else(|| {
                let half = grid.size_m() / 2.0;
                invalid(format!(
                    "goal ({x}, {y}) is outside the goal grid: x and y must lie in [-{half}, {half})"
                ))
            })
        }
        Goal::Cell(cell) if cell < grid.cell_count() => Ok(cell),
        Goal::Cell(cell) => Err(invalid(format!(
            "cell {cell} is outside the grid of {} cells",
            grid.cell_count()
        ))),
    }
}

/// The motion tokens a motion makes, from its shape alone; rejects motions that are too short,
/// misshapen or not finite.
fn code_count(bundle: &ModelBundle, motion: &MotionInput) -> Result<usize, GenerateError> {
    let (frames, fpt) = match motion {
        MotionInput::HumanCodes(codes) | MotionInput::RobotCodes(codes) => return Ok(codes.len()),
        MotionInput::HumanFeatures(flat) => {
            let width = human::FEATURE_DIM;
            if !flat.len().is_multiple_of(width) {
                return Err(invalid(format!(
                    "features has {} values, not a multiple of {width}",
                    flat.len()
                )));
            }
            check_finite("features", flat.iter().copied())?;
            (flat.len() / width, bundle.human.vqvae.frames_per_token())
        }
        MotionInput::HumanJoints(poses) => {
            check_finite("joints", poses.iter().flatten().flatten().copied())?;
            (poses.len(), bundle.human.vqvae.frames_per_token())
        }
        MotionInput::RobotVelocities(velocities) => {
            check_finite("velocities", velocities.iter().flat_map(|v| v.to_array()))?;
            (velocities.len(), bundle.robot.vqvae.frames_per_token())
        }
    };
    if frames < fpt {
        return Err(invalid(format!(
            "a motion needs at least {fpt} frames, got {frames}"
        )));
    }
    Ok(frames / fpt)
}

fn check_finite(field: &str, values: impl IntoIterator<Item = f32>) -> Result<(), GenerateError> {
    match values.into_iter().position(|v| !v.is_finite()) {
        Some(i) => Err(invalid(format!(
            "{field}: value {i} is not a finite number"
        ))),
        None => Ok(()),
    }
}

/// Converts a motion to the prompt input of its captioning task, running the VQ-VAE encoder.
pub fn encode(bundle: &ModelBundle, motion: &MotionInput) -> Result<TaskInput, GenerateError> {
    Ok(match motion {
        MotionInput::HumanCodes(codes) => TaskInput::HumanCodes(codes.clone()),
        MotionInput::RobotCodes(codes) => TaskInput::RobotCodes(codes.clone()),
        MotionInput::HumanFeatures(flat) => TaskInput::HumanCodes(encode_flat(
            &bundle.human,
            flat.clone(),
            human::FEATURE_DIM,
        )?),
        MotionInput::HumanJoints(joints) => {
            let flat = human::joints_to_features(joints)?;
            TaskInput::HumanCodes(encode_flat(&bundle.human, flat, human::FEATURE_DIM)?)
        }
        MotionInput::RobotVelocities(velocities) => {
            let flat = robot::velocities_to_flat(velocities);
            TaskInput::RobotCodes(encode_flat(&bundle.robot, flat, robot::VELOCITY_DIM)?)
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
        return Err(invalid(format!(
            "a motion needs at least {fpt} frames of {width} values, got {} values",
            flat.len()
        )));
    }
    let usable = frames - frames % fpt;
    let features = candle_core::Tensor::from_vec(flat, (frames, width), tokenizer.vqvae.device())?
        .narrow(0, 0, usable)?;
    Ok(tokenizer.encode(&features)?)
}
