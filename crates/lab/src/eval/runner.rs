//! Runs many generation requests through the serving engine (any tasks mixed, continuously
//! batched on its model thread) and collects their samples in order. A sample's tokens depend
//! only on its own seed, so the batch size changes speed, never results.

use std::sync::Arc;
use std::time::{Duration, Instant};

use motionglot_core::engine::batcher::{Delivery, Engine, EngineConfig, EngineError, Submission};
use motionglot_core::engine::output::{CaptionSample, HumanSample, RobotSample, TaskOutput};
use motionglot_core::engine::request::{
    GenerationParams, Goal, MotionInput, TaskRequest, MAX_SAMPLES,
};
use motionglot_core::engine::sampling::{sample_seed, SamplingParams};
use motionglot_core::model::bundle::ModelBundle;
use motionglot_core::model::template::Task;

/// What a job's prompt is made of.
#[derive(Debug, Clone)]
pub enum Prompt {
    Text(String),
    /// A goal cell, re-aimed every so many codes (0: open loop; None: the bundle's choice).
    GoalCell {
        cell: u32,
        replan_tokens: Option<usize>,
    },
    Motion(MotionInput),
}

/// One prompt and how many samples of it to draw.
#[derive(Debug, Clone)]
pub struct Job {
    pub task: Task,
    pub input: Prompt,
    pub samples: usize,
    pub seed: u64,
    pub sampling: SamplingParams,
    /// Candidates drawn per sample, the best kept (text-to-robot and text-to-human only).
    pub best_of: usize,
}

/// A sample of any task.
#[derive(Debug, Clone)]
pub enum Sample {
    Robot(RobotSample),
    Human(HumanSample),
    Caption(CaptionSample),
}

/// A sample, or why it could not be produced (a malformed answer, a prompt too long, ...).
pub type Outcome = Result<Sample, String>;

/// A submitted request, typed by its task family.
enum Pending {
    Robot(Submission<RobotSample>),
    Human(Submission<HumanSample>),
    Caption(Submission<CaptionSample>),
}

/// The engine the evaluation runs on: `batch` samples decoded together, nothing refused.
pub fn engine(bundle: Arc<ModelBundle>, batch: usize) -> Engine {
    let long = Duration::from_secs(30 * 24 * 3600);
    Engine::start(
        bundle,
        EngineConfig {
            max_batch_size: batch.max(1),
            max_queue: usize::MAX / 2,
            max_batch_tokens: usize::MAX / 2,
            max_queue_wait: long,
            max_request_time: long,
            ..EngineConfig::default()
        },
    )
}

/// Runs every job; `result[j]` holds job `j`'s samples in order (`samples` outcomes each).
/// Jobs of more samples than one request may hold are split into requests seeded
/// `sample_seed(seed, chunk)`.
pub fn run_jobs(engine: &Engine, jobs: &[Job], label: &str, progress: bool) -> Vec<Vec<Outcome>> {
    let total: usize = jobs.iter().map(|j| j.samples).sum();
    let mut submitted: Vec<Vec<(usize, Result<Pending, String>)>> = Vec::with_capacity(jobs.len());
    for job in jobs {
        let per_request =
            (MAX_SAMPLES.min(engine.config().max_batch_size) / job.best_of.max(1)).max(1);
        let chunks = job.samples.div_ceil(per_request);
        submitted.push(
            (0..chunks)
                .map(|chunk| {
                    let count = per_request.min(job.samples - chunk * per_request);
                    let params = GenerationParams {
                        sampling: job.sampling,
                        seed: if chunks == 1 {
                            job.seed
                        } else {
                            sample_seed(job.seed, chunk)
                        },
                        samples: count,
                        max_new_tokens: None,
                        min_new_tokens: None,
                        best_of: job.best_of,
                        split_clauses: None,
                    };
                    (count, submit(engine, job, params))
                })
                .collect(),
        );
    }
    let mut done = 0usize;
    let mut last_report = Instant::now();
    let results = submitted
        .into_iter()
        .map(|requests| {
            let mut outcomes = Vec::new();
            for (count, pending) in requests {
                match pending.and_then(wait) {
                    Ok(samples) => outcomes.extend(samples.into_iter().map(Ok)),
                    Err(e) => outcomes.extend((0..count).map(|_| Err(e.clone()))),
                }
                done += count;
                if progress && last_report.elapsed().as_secs_f32() >= 5.0 {
                    eprintln!("eval: {label}: {done}/{total} samples");
                    last_report = Instant::now();
                }
            }
            outcomes
        })
        .collect();
    if progress && total > 0 {
        eprintln!("eval: {label}: {done}/{total} samples");
    }
    results
}

fn submit(engine: &Engine, job: &Job, params: GenerationParams) -> Result<Pending, String> {
    fn go<T: TaskOutput>(
        engine: &Engine,
        request: TaskRequest<T>,
    ) -> Result<Submission<T>, String> {
        engine
            .submit(request, Delivery::default())
            .map_err(|e| e.to_string())
    }
    Ok(match (job.task, job.input.clone()) {
        (Task::Robot, Prompt::Text(text)) => {
            Pending::Robot(go(engine, TaskRequest::robot(text, None, params))?)
        }
        (
            Task::Goal,
            Prompt::GoalCell {
                cell,
                replan_tokens,
            },
        ) => Pending::Robot(go(
            engine,
            TaskRequest::goal(Goal::Cell(cell), params).replanning_every(replan_tokens),
        )?),
        (Task::Human, Prompt::Text(text)) => {
            Pending::Human(go(engine, TaskRequest::human(text, params))?)
        }
        (Task::Answer, Prompt::Text(text)) => {
            Pending::Human(go(engine, TaskRequest::answer(text, params))?)
        }
        (Task::CaptionHuman | Task::CaptionRobot, Prompt::Motion(motion)) => {
            Pending::Caption(go(engine, TaskRequest::caption(motion, params))?)
        }
        (task, input) => return Err(format!("task {task} cannot take the prompt {input:?}")),
    })
}

fn wait(pending: Pending) -> Result<Vec<Sample>, String> {
    fn samples<T>(submission: Submission<T>, wrap: fn(T) -> Sample) -> Result<Vec<Sample>, String> {
        submission
            .wait_blocking()
            .map(|report| report.samples.into_iter().map(wrap).collect())
            .map_err(|e: EngineError| e.to_string())
    }
    match pending {
        Pending::Robot(s) => samples(s, Sample::Robot),
        Pending::Human(s) => samples(s, Sample::Human),
        Pending::Caption(s) => samples(s, Sample::Caption),
    }
}
