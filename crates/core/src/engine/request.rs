//! Generation requests as the domain sees them, and every check on them. The REST and gRPC
//! front-ends and the CLI only decode their own formats into a [`TaskRequest`]; whether it can
//! run is decided here, once, with the same messages for every caller.

use std::marker::PhantomData;

use super::clause_plan::{split_clauses, ClausePlan};
use super::generate::GenerateError;
use super::goal_plan::GoalPlan;
use super::output::{CaptionSample, HumanSample, RobotSample};
use super::rerank::Rerank;
use super::sampling::{sample_seed, SamplingParams};
use super::stepper::{AnswerLength, Sequence};
use crate::model::bundle::{ModelBundle, MotionTokenizer};
use crate::model::synonyms::Replacement;
use crate::model::template::{Gait, OutputKind, Task, TaskInput, TemplateError};
use crate::motion::human::{self, Pose};
use crate::motion::robot::{self, BodyVelocity};

/// Most samples one request may ask for.
pub const MAX_SAMPLES: usize = 32;
/// Longest text (characters) accepted in a prompt.
pub const MAX_TEXT_CHARS: usize = 1000;
/// Bounds on the values of captioning inputs, far beyond any real motion; they keep every
/// accepted value finite through feature extraction and the VQ-VAE encoder.
pub const MAX_ABS_JOINT_M: f32 = 1e3;
pub const MAX_ABS_FEATURE: f32 = 1e4;
/// Metres per second and radians per second.
pub const MAX_ABS_VELOCITY: f32 = 100.0;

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
    /// Candidates drawn per returned sample; the one the model captions most likely back to
    /// the request's text is kept (see [`super::rerank`]). 1: no ranking. At most
    /// [`MAX_SAMPLES`], like `samples`; `samples` x `best_of` is held to [`MAX_SAMPLES`] (and
    /// to the engine's batch) by drawing fewer candidates, as lengths are held to the task's
    /// limit.
    pub best_of: usize,
    /// Whether a text-to-robot or text-to-human text that chains clauses ("walk forward, then
    /// turn left") is answered clause by clause (None: the bundle's `split_clauses`); other
    /// tasks read their input whole (and refuse `Some(true)`). See [`super::clause_plan`].
    pub split_clauses: Option<bool>,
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
            best_of: 1,
            split_clauses: None,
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
    /// Goal requests: re-aim every this many codes (0: open loop; None: the bundle's choice).
    replan_tokens: Option<usize>,
    pub params: GenerationParams,
    output: PhantomData<fn() -> T>,
}

impl<T> TaskRequest<T> {
    fn new(task: Task, prompt: Prompt, gait: Option<Gait>, params: GenerationParams) -> Self {
        Self {
            task,
            prompt,
            gait,
            replan_tokens: None,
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

    /// Goal-conditioned robot motion, in receding horizon as the bundle configures it.
    pub fn goal(goal: Goal, params: GenerationParams) -> Self {
        Self::new(Task::Goal, Prompt::Goal(goal), None, params)
    }

    /// A goal request that re-aims every `tokens` motion codes (0: the whole path open loop;
    /// None: the bundle's `goal_replan_tokens`). See [`super::goal_plan`].
    pub fn replanning_every(mut self, tokens: Option<usize>) -> Self {
        self.replan_tokens = tokens;
        self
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
    /// Prompt plus answer limit of one sequence, known before any encoding.
    sequence_budget: usize,
    /// The goal cell of a goal request.
    pub goal_cell: Option<u32>,
    /// A goal request in receding horizon.
    plan: Option<GoalPlan>,
    /// A text answered clause by clause.
    clause_plan: Option<ClausePlan>,
    /// The clauses a text was answered as, in order (empty: read whole).
    pub clauses: Vec<String>,
    /// The text was cut to fit the prompt budget.
    pub prompt_truncated: bool,
    /// Words of the text the model never read, replaced by the bundle's synonyms.
    pub replaced_words: Vec<Replacement>,
    /// With `best_of` above 1: the text (as the model read it) its candidates are ranked by.
    pub rerank: Option<Rerank>,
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
        let (params, length) = check_params(bundle, self.task, self.gait.is_some(), &self.params)?;
        let max_prompt = bundle.config.motion.max_prompt_tokens;
        let mut goal_cell = None;
        let mut plan = None;
        let mut prompt_truncated = false;
        let mut replaced_words = Vec::new();
        let mut rerank = None;
        let (mut clause_plan, mut clauses) = (None, Vec::new());
        let split = matches!(self.task, Task::Robot | Task::Human)
            && params
                .split_clauses
                .unwrap_or(bundle.config.motion.split_clauses);
        let (prompt, prompt_len) = match self.prompt {
            Prompt::Text(text) => {
                let rewritten = bundle.synonyms.rewrite(&check_text(self.task, &text)?);
                replaced_words = rewritten.replacements;
                let text = rewritten.text;
                let (tokens, read) = text_prompt(bundle, self.task, self.gait, &text)?;
                prompt_truncated = read < text.len();
                if params.best_of > 1 {
                    rerank = Some(Rerank::new(bundle, self.task, &text[..read])?);
                }
                let len = tokens.len();
                let chain = if split {
                    plan_clauses(bundle, self.task, self.gait, &text[..read])?
                } else {
                    None
                };
                let tokens = match chain {
                    Some(chain) => {
                        (clause_plan, clauses) = (Some(chain.plan), chain.clauses);
                        chain.start.unwrap_or(tokens)
                    }
                    None => tokens,
                };
                (CheckedPrompt::Tokens(tokens), len)
            }
            Prompt::Goal(goal) => {
                let cell = cell_of_goal(bundle, goal)?;
                goal_cell = Some(cell);
                let most = bundle.config.motion.max_robot_tokens;
                if let Some(every) = self.replan_tokens.filter(|&n| n > most) {
                    return Err(invalid(format!(
                        "replan_tokens is {every}; at most {most} (the longest robot motion) is accepted, 0 for open loop"
                    )));
                }
                let every = self
                    .replan_tokens
                    .unwrap_or(bundle.config.motion.goal_replan_tokens);
                if every > 0 {
                    plan = Some(GoalPlan::new(cell, aim_of_goal(bundle, goal)?, every));
                }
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
                let overhead = motion_prompt_overhead(bundle, self.task)?;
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
        let mut checked = CheckedRequest {
            task: self.task,
            gait: self.gait,
            sequence_budget: prompt_len + length.max,
            params,
            length,
            prompt,
            goal_cell,
            plan,
            clause_plan,
            clauses,
            prompt_truncated,
            replaced_words,
            rerank,
        };
        checked.hold_candidates(MAX_SAMPLES);
        Ok(checked)
    }
}

/// A text-to-motion text answered clause by clause (see [`super::clause_plan`]).
struct ChainOfClauses {
    clauses: Vec<String>,
    plan: ClausePlan,
    /// The prompt the sequence starts from: the first clause's, or None for the whole text's
    /// (where the model chooses the gait on it).
    start: Option<Vec<u32>>,
}

/// The clauses of a text that chains them; None for a single clause.
fn plan_clauses(
    bundle: &ModelBundle,
    task: Task,
    gait: Option<Gait>,
    text: &str,
) -> Result<Option<ChainOfClauses>, GenerateError> {
    let clauses = split_clauses(text);
    if clauses.len() < 2 {
        return Ok(None);
    }
    let mut prompts = clauses
        .iter()
        .map(|clause| {
            let input = TaskInput::Text(clause.clone());
            bundle.template.prompt(&bundle.text, task, &input, gait)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let choose_gait = task == Task::Robot && gait.is_none();
    let start = (!choose_gait).then(|| prompts.remove(0));
    Ok(Some(ChainOfClauses {
        clauses,
        plan: ClausePlan::new(prompts, choose_gait),
        start,
    }))
}

/// The prompt of a text task. A text whose prompt would exceed the bundle's prompt budget is cut
/// to its longest run of whole words that fits (as CLIP-style text encoders truncate), or, when
/// not even its first word fits, to its longest fitting run of characters. Returns the prompt and
/// how many bytes of `text` it holds (fewer than all: responses report the cut).
fn text_prompt(
    bundle: &ModelBundle,
    task: Task,
    gait: Option<Gait>,
    text: &str,
) -> Result<(Vec<u32>, usize), GenerateError> {
    let max_prompt = bundle.config.motion.max_prompt_tokens;
    let prompt_of = |end: usize| {
        bundle.template.prompt(
            &bundle.text,
            task,
            &TaskInput::Text(text[..end].to_string()),
            gait,
        )
    };
    let full = prompt_of(text.len())?;
    if full.len() <= max_prompt {
        return Ok((full, text.len()));
    }
    let word_ends: Vec<usize> = text
        .char_indices()
        .zip(text.chars().skip(1).map(Some).chain([None]))
        .filter(|((_, c), next)| !c.is_whitespace() && next.is_none_or(char::is_whitespace))
        .map(|((i, c), _)| i + c.len_utf8())
        .collect();
    let char_ends: Vec<usize> = text.char_indices().map(|(i, c)| i + c.len_utf8()).collect();
    for ends in [word_ends, char_ends] {
        if let Some(fit) = longest_fitting(&ends, max_prompt, prompt_of)? {
            return Ok(fit);
        }
    }
    Err(invalid(format!(
        "the prompt template alone is longer than the {max_prompt} tokens the bundle accepts"
    )))
}

/// The prompt of the longest prefix, among those ending at `ends` (the last one being the whole
/// text, known not to fit), whose prompt fits in `max_prompt` tokens, and the prefix's end.
/// Tokens grow with the prefix (the pre-tokeniser splits at word boundaries), so bisection
/// finds it.
fn longest_fitting(
    ends: &[usize],
    max_prompt: usize,
    prompt_of: impl Fn(usize) -> Result<Vec<u32>, TemplateError>,
) -> Result<Option<(Vec<u32>, usize)>, GenerateError> {
    let (mut fits, mut too_long) = (0, ends.len());
    let mut best = None;
    while too_long - fits > 1 {
        let mid = (fits + too_long) / 2;
        let tokens = prompt_of(ends[mid - 1])?;
        if tokens.len() <= max_prompt {
            fits = mid;
            best = Some((tokens, ends[mid - 1]));
        } else {
            too_long = mid;
        }
    }
    Ok(best)
}

impl CheckedRequest {
    /// Sequences decoded for this request: every candidate of every sample.
    pub fn sequence_count(&self) -> usize {
        self.params.samples * self.params.best_of
    }

    /// Prompt plus answer limit, summed over the sequences.
    pub fn token_budget(&self) -> usize {
        self.sequence_count() * self.sequence_budget
    }

    /// Draws fewer candidates per sample where `samples` x `best_of` would pass `capacity`
    /// sequences (at least one each), as lengths are held to the task's limit.
    pub fn hold_candidates(&mut self, capacity: usize) {
        let params = &mut self.params;
        params.best_of = params.best_of.min((capacity / params.samples).max(1));
        if params.best_of == 1 {
            self.rerank = None;
        }
    }

    /// The sequences to decode (`best_of` candidates per sample, each with its own seed, a
    /// sample's candidates side by side) and the motion codes of a captioning prompt. Encodes
    /// the motion of a captioning request (model work).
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
        let sequences = (0..self.sequence_count())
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
                .with_plan(self.plan.clone())
                .with_clauses(self.clause_plan.clone())
            })
            .collect();
        Ok((sequences, input_codes))
    }
}

/// Prompt tokens of a captioning task besides the motion codes.
fn motion_prompt_overhead(bundle: &ModelBundle, task: Task) -> Result<usize, GenerateError> {
    let one_code = match task {
        Task::CaptionHuman => TaskInput::HumanCodes(vec![0]),
        _ => TaskInput::RobotCodes(vec![0]),
    };
    Ok(bundle
        .template
        .prompt(&bundle.text, task, &one_code, None)?
        .len()
        - 1)
}

/// The most motion codes a captioning prompt (`Task::CaptionHuman` or `Task::CaptionRobot`)
/// takes within the bundle's prompt budget.
pub fn max_motion_codes(bundle: &ModelBundle, task: Task) -> Result<usize, GenerateError> {
    let overhead = motion_prompt_overhead(bundle, task)?;
    Ok(bundle
        .config
        .motion
        .max_prompt_tokens
        .saturating_sub(overhead))
}

fn invalid(message: String) -> GenerateError {
    GenerateError::Invalid(message)
}

/// The bundle's answer length limit for a task: the most tokens an answer may hold. A
/// text-to-robot answer starts with its gait token unless the request forces the gait. The end
/// token needs no slot of its own (an answer that reaches the limit stops there, finish reason
/// `length`), so no answer holds more motion codes or text tokens than the bundle's
/// `max_robot_tokens`, `max_human_tokens` and `max_text_tokens`.
pub fn default_max_tokens(bundle: &ModelBundle, task: Task, gait_forced: bool) -> usize {
    let m = &bundle.config.motion;
    match task.output() {
        OutputKind::RobotMotion => {
            m.max_robot_tokens + usize::from(task == Task::Robot && !gait_forced)
        }
        OutputKind::HumanMotion => m.max_human_tokens,
        OutputKind::Text => m.max_text_tokens,
    }
}

fn check_params(
    bundle: &ModelBundle,
    task: Task,
    gait_forced: bool,
    params: &GenerationParams,
) -> Result<(GenerationParams, AnswerLength), GenerateError> {
    params.sampling.validate()?;
    if params.samples == 0 || params.samples > MAX_SAMPLES {
        return Err(invalid(format!(
            "n must be between 1 and {MAX_SAMPLES}, got {}",
            params.samples
        )));
    }
    if params.best_of == 0 || params.best_of > MAX_SAMPLES {
        return Err(invalid(format!(
            "best_of must be between 1 and {MAX_SAMPLES}, got {}",
            params.best_of
        )));
    }
    if params.best_of > 1 && !matches!(task, Task::Robot | Task::Human) {
        return Err(invalid(format!(
            "best_of applies to text-to-robot and text-to-human requests (candidates are ranked by how the model captions them), not to {task}"
        )));
    }
    if params.split_clauses == Some(true) && !matches!(task, Task::Robot | Task::Human) {
        return Err(invalid(format!(
            "split_clauses applies to text-to-robot and text-to-human requests, not to {task}"
        )));
    }
    // Both lengths are bounds on the answer, so values past the bundle's limit are honoured by
    // the limit itself: a longer answer than the task allows cannot be asked for.
    let limit = default_max_tokens(bundle, task, gait_forced);
    let max = params.max_new_tokens.unwrap_or(limit).min(limit);
    if max == 0 {
        return Err(invalid("max_tokens must be at least 1".into()));
    }
    let min = params.min_new_tokens.unwrap_or(0).min(max);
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

/// The point a goal plan aims at: the requested point, or the centre of the requested cell.
fn aim_of_goal(bundle: &ModelBundle, goal: Goal) -> Result<(f32, f32), GenerateError> {
    match goal {
        Goal::Point { x, y } => Ok((x, y)),
        Goal::Cell(cell) => Ok(bundle.config.goal_grid.cell_center(cell)?),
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
            check_bounded("features", flat.iter().copied(), MAX_ABS_FEATURE)?;
            (flat.len() / width, bundle.human.vqvae.frames_per_token())
        }
        MotionInput::HumanJoints(poses) => {
            check_bounded(
                "joints",
                poses.iter().flatten().flatten().copied(),
                MAX_ABS_JOINT_M,
            )?;
            let fpt = bundle.human.vqvae.frames_per_token();
            // Features are velocities between poses: one frame fewer than the joints.
            if poses.len() <= fpt {
                return Err(invalid(format!(
                    "joints needs at least {} frames (features are taken between frames), got {}",
                    fpt + 1,
                    poses.len()
                )));
            }
            (poses.len() - 1, fpt)
        }
        MotionInput::RobotVelocities(velocities) => {
            check_bounded(
                "velocities",
                velocities.iter().flat_map(|v| v.to_array()),
                MAX_ABS_VELOCITY,
            )?;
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

fn check_bounded(
    field: &str,
    values: impl IntoIterator<Item = f32>,
    bound: f32,
) -> Result<(), GenerateError> {
    match values
        .into_iter()
        .enumerate()
        .find(|(_, v)| !v.is_finite() || v.abs() > bound)
    {
        Some((i, v)) => Err(invalid(format!(
            "{field}: value {i} is {v}; values must be finite and within ±{bound}"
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
            let flat =
                human::joints_to_features(joints).map_err(|e| invalid(format!("joints: {e}")))?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::output::RobotSample;

    fn bundle() -> (tempfile::TempDir, ModelBundle) {
        crate::test_support::random_tiny_bundle(3)
    }

    fn robot(text: &str, params: GenerationParams) -> TaskRequest<RobotSample> {
        TaskRequest::robot(text, None, params)
    }

    #[test]
    fn a_text_over_the_prompt_budget_is_cut_at_a_word_boundary() {
        let (_dir, bundle) = bundle();
        let max_prompt = bundle.config.motion.max_prompt_tokens;
        // Under the 1000-character limit, over the 128-token budget.
        let words: Vec<String> = (0..160).map(|i| format!("go{i}")).collect();
        let checked = robot(&words.join(" "), GenerationParams::seeded(1))
            .check(&bundle)
            .unwrap();
        assert!(checked.prompt_truncated);
        let CheckedPrompt::Tokens(tokens) = &checked.prompt else {
            panic!("a text prompt is tokenised at once")
        };
        assert!(tokens.len() <= max_prompt);
        let prompt_of = |k: usize| {
            let text = TaskInput::Text(words[..k].join(" "));
            bundle
                .template
                .prompt(&bundle.text, Task::Robot, &text, None)
                .unwrap()
        };
        let kept = (1..words.len())
            .find(|&k| &prompt_of(k) == tokens)
            .expect("the prompt is the one of a whole-word prefix");
        assert!(
            prompt_of(kept + 1).len() > max_prompt,
            "the longest prefix is kept"
        );
    }

    #[test]
    fn a_single_word_over_the_budget_is_cut_by_characters() {
        let (_dir, bundle) = bundle();
        let max_prompt = bundle.config.motion.max_prompt_tokens;
        // Four bytes, so several byte-level tokens, per character.
        let checked = robot(&"😀".repeat(500), GenerationParams::seeded(1))
            .check(&bundle)
            .unwrap();
        assert!(checked.prompt_truncated);
        let CheckedPrompt::Tokens(tokens) = &checked.prompt else {
            panic!("a text prompt is tokenised at once")
        };
        assert!(
            tokens.len() <= max_prompt && tokens.len() + 4 >= max_prompt,
            "{}",
            tokens.len()
        );
    }

    #[test]
    fn a_chain_of_clauses_is_planned_clause_by_clause_when_asked() {
        let (_dir, mut bundle) = bundle();
        let text = "walk forward, then turn left";
        let split = |split_clauses| GenerationParams {
            split_clauses,
            ..GenerationParams::seeded(1)
        };
        let prompt_of = |task, text: &str, gait| {
            let input = TaskInput::Text(text.to_owned());
            bundle
                .template
                .prompt(&bundle.text, task, &input, gait)
                .unwrap()
        };
        let tokens = |checked: &CheckedRequest| match &checked.prompt {
            CheckedPrompt::Tokens(tokens) => tokens.clone(),
            CheckedPrompt::Encode(_) => panic!("a text prompt is tokenised at once"),
        };
        // The model chooses the gait on the whole text, then the clauses take over.
        let chosen = robot(text, split(Some(true))).check(&bundle).unwrap();
        assert_eq!(chosen.clauses, ["walk forward", "turn left"]);
        assert_eq!(tokens(&chosen), prompt_of(Task::Robot, text, None));
        let plan = chosen.clause_plan.as_ref().unwrap();
        assert!(plan.choosing_gait(&[0]));
        // A forced gait, and a human text, start on the first clause.
        let forced = TaskRequest::robot(text, Some(Gait::Gallop), split(Some(true)))
            .check(&bundle)
            .unwrap();
        let first = prompt_of(Task::Robot, "walk forward", Some(Gait::Gallop));
        assert_eq!(tokens(&forced), first);
        let human = TaskRequest::human("a person jumps, then sits", split(Some(true)))
            .check(&bundle)
            .unwrap();
        assert_eq!(human.clauses, ["a person jumps", "a person sits"]);
        assert_eq!(
            tokens(&human),
            prompt_of(Task::Human, "a person jumps", None)
        );
        // Whole on request, or when the bundle does not say.
        let whole = robot(text, split(Some(false))).check(&bundle).unwrap();
        assert!(whole.clauses.is_empty() && whole.clause_plan.is_none());
        bundle.config.motion.split_clauses = false;
        let default = robot(text, split(None)).check(&bundle).unwrap();
        assert!(default.clauses.is_empty());
        bundle.config.motion.split_clauses = true;
        assert_eq!(
            robot(text, split(None))
                .check(&bundle)
                .unwrap()
                .clauses
                .len(),
            2
        );
        // A single clause has no plan.
        let single = robot("walk forward", split(Some(true)))
            .check(&bundle)
            .unwrap();
        assert!(single.clauses.is_empty() && single.clause_plan.is_none());
        // Other tasks read their input whole, and say so when asked otherwise.
        let question = TaskRequest::answer("what do you do, then?", split(Some(true)));
        let err = question.check(&bundle).unwrap_err().to_string();
        assert!(err.contains("split_clauses applies to"), "{err}");
    }

    #[test]
    fn a_text_within_the_budget_is_kept_whole() {
        let (_dir, bundle) = bundle();
        let checked = robot("walk forward", GenerationParams::seeded(1))
            .check(&bundle)
            .unwrap();
        assert!(!checked.prompt_truncated);
    }

    #[test]
    fn answer_limits_leave_no_slot_for_an_extra_code() {
        let (_dir, bundle) = bundle();
        let m = &bundle.config.motion;
        let limit = |task, forced| default_max_tokens(&bundle, task, forced);
        assert_eq!(
            limit(Task::Robot, false),
            m.max_robot_tokens + 1,
            "gait + codes"
        );
        assert_eq!(limit(Task::Robot, true), m.max_robot_tokens);
        assert_eq!(limit(Task::Goal, false), m.max_robot_tokens);
        assert_eq!(limit(Task::Human, false), m.max_human_tokens);
        assert_eq!(limit(Task::CaptionRobot, false), m.max_text_tokens);
        let forced = GenerationParams {
            max_new_tokens: Some(usize::MAX),
            ..GenerationParams::seeded(1)
        };
        let checked = TaskRequest::robot("walk", Some(Gait::Gallop), forced)
            .check(&bundle)
            .unwrap();
        assert_eq!(checked.length.max, m.max_robot_tokens);
    }

    #[test]
    fn lengths_past_the_task_limit_are_held_to_it() {
        let (_dir, bundle) = bundle();
        let limit = default_max_tokens(&bundle, Task::Robot, false);
        let params = GenerationParams {
            max_new_tokens: Some(limit * 50),
            min_new_tokens: Some(limit * 60),
            ..GenerationParams::seeded(1)
        };
        let checked = robot("walk", params).check(&bundle).unwrap();
        assert_eq!((checked.length.min, checked.length.max), (limit, limit));
        let params = GenerationParams {
            max_new_tokens: Some(5),
            min_new_tokens: Some(9),
            ..GenerationParams::seeded(1)
        };
        let checked = robot("walk", params).check(&bundle).unwrap();
        assert_eq!((checked.length.min, checked.length.max), (5, 5));
        let zero = GenerationParams {
            max_new_tokens: Some(0),
            ..GenerationParams::seeded(1)
        };
        let err = robot("walk", zero).check(&bundle).unwrap_err();
        assert!(err.to_string().contains("max_tokens"), "{err}");
    }

    #[test]
    fn best_of_draws_its_candidates_for_text_to_motion_only() {
        let (_dir, bundle) = bundle();
        let params = |samples, best_of| GenerationParams {
            samples,
            best_of,
            ..GenerationParams::seeded(1)
        };
        let checked = robot("walk forward", params(2, 3)).check(&bundle).unwrap();
        assert_eq!(checked.sequence_count(), 6);
        assert!(checked.rerank.is_some());
        let plain = robot("walk forward", params(6, 1)).check(&bundle).unwrap();
        assert_eq!(checked.token_budget(), plain.token_budget());
        assert!(plain.rerank.is_none());
        let (sequences, _) = checked.sequences(&bundle).unwrap();
        assert_eq!(sequences.len(), 6);
        let err = robot("walk", params(1, 0)).check(&bundle).unwrap_err();
        assert!(err.to_string().contains("best_of must be"), "{err}");
        let mut held = robot("walk", params(8, 5)).check(&bundle).unwrap();
        assert_eq!((held.params.best_of, held.sequence_count()), (4, 32));
        held.hold_candidates(12);
        assert_eq!((held.params.best_of, held.sequence_count()), (1, 8));
        assert!(held.rerank.is_none(), "one candidate is not ranked");
        let ranked = params(1, 2);
        let refused = [
            TaskRequest::goal(Goal::Cell(3), ranked)
                .check(&bundle)
                .map(drop),
            TaskRequest::answer("what now?", ranked)
                .check(&bundle)
                .map(drop),
            TaskRequest::caption(MotionInput::RobotCodes(vec![1, 2]), ranked)
                .check(&bundle)
                .map(drop),
        ];
        for result in refused {
            let err = result.unwrap_err();
            assert!(
                err.to_string().contains("text-to-robot and text-to-human"),
                "{err}"
            );
        }
        let human = TaskRequest::human("a person waves", ranked)
            .check(&bundle)
            .unwrap();
        assert!(human.rerank.is_some());
    }
}
