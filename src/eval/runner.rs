//! Runs many generation requests through the engine in batches of sequences (any tasks
//! mixed), as the serving engine would: `prepare` each request, step a batch together with
//! [`run_to_completion`], then decode it with `finish_all`. A sample's tokens depend only on
//! its own seed, so the batch size changes speed, never results.

use crate::engine::generate::MAX_SAMPLES;
use crate::engine::generate::{finish_all, prepare, FinishOptions, GenerationRequest, Sample};
use crate::engine::sampling::{sample_seed, SamplingParams};
use crate::engine::stepper::{run_to_completion, Sequence, Stepper};
use crate::model::bundle::ModelBundle;
use crate::model::template::{Task, TaskInput};

/// One prompt and how many samples of it to draw.
#[derive(Debug, Clone)]
pub struct Job {
    pub task: Task,
    pub input: TaskInput,
    pub samples: usize,
    pub seed: u64,
    pub sampling: SamplingParams,
}

/// A sample, or why it could not be produced (a malformed answer, a prompt too long, ...).
pub type Outcome = Result<Sample, String>;

/// Runs every job; `result[j]` holds job `j`'s samples in order (`samples` outcomes each).
/// Jobs of more than [`MAX_SAMPLES`] samples are split into requests seeded
/// `sample_seed(seed, chunk)`.
pub fn run_jobs(
    bundle: &ModelBundle,
    jobs: &[Job],
    batch: usize,
    label: &str,
    progress: bool,
) -> Vec<Vec<Outcome>> {
    let batch = batch.max(1);
    let total: usize = jobs.iter().map(|j| j.samples).sum();
    let mut results: Vec<Vec<Outcome>> =
        jobs.iter().map(|j| Vec::with_capacity(j.samples)).collect();
    let mut pending: Vec<Sequence> = Vec::with_capacity(batch);
    let mut owners: Vec<(usize, FinishOptions)> = Vec::with_capacity(batch);
    let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
    let mut done = 0usize;
    let mut last_report = std::time::Instant::now();
    for (j, job) in jobs.iter().enumerate() {
        let options = FinishOptions {
            include_features: false,
            goal_cell: match job.input {
                TaskInput::GoalCell(cell) => Some(cell),
                _ => None,
            },
        };
        let chunks = job.samples.div_ceil(MAX_SAMPLES);
        for chunk in 0..chunks {
            let count = MAX_SAMPLES.min(job.samples - chunk * MAX_SAMPLES);
            let request = GenerationRequest {
                task: job.task,
                input: job.input.clone(),
                gait: None,
                sampling: job.sampling,
                seed: if chunks == 1 {
                    job.seed
                } else {
                    sample_seed(job.seed, chunk)
                },
                samples: count,
                max_new_tokens: None,
                min_new_tokens: None,
            };
            match prepare(bundle, &request) {
                Ok(sequences) => {
                    for sequence in sequences {
                        pending.push(sequence);
                        owners.push((j, options));
                        if pending.len() >= batch {
                            done += flush(
                                bundle,
                                &mut stepper,
                                &mut pending,
                                &mut owners,
                                &mut results,
                            );
                            report(label, done, total, progress, &mut last_report);
                        }
                    }
                }
                Err(e) => {
                    let message = e.to_string();
                    results[j].extend((0..count).map(|_| Err(message.clone())));
                    done += count;
                }
            }
        }
    }
    done += flush(
        bundle,
        &mut stepper,
        &mut pending,
        &mut owners,
        &mut results,
    );
    if progress && total > 0 {
        eprintln!("eval: {label}: {done}/{total} samples");
    }
    results
}

fn report(label: &str, done: usize, total: usize, progress: bool, last: &mut std::time::Instant) {
    if progress && last.elapsed().as_secs_f32() >= 5.0 {
        eprintln!("eval: {label}: {done}/{total} samples");
        *last = std::time::Instant::now();
    }
}

/// Runs and decodes the pending batch; returns how many samples it produced.
fn flush(
    bundle: &ModelBundle,
    stepper: &mut Stepper<'_>,
    pending: &mut Vec<Sequence>,
    owners: &mut Vec<(usize, FinishOptions)>,
    results: &mut [Vec<Outcome>],
) -> usize {
    let count = pending.len();
    if count == 0 {
        return 0;
    }
    match run_to_completion(stepper, pending) {
        Ok(()) => {
            let items: Vec<(&Sequence, FinishOptions)> = pending
                .iter()
                .zip(owners.iter())
                .map(|(s, (_, o))| (s, *o))
                .collect();
            let samples = finish_all(bundle, &items);
            for ((j, _), sample) in owners.iter().zip(samples) {
                results[*j].push(sample.map_err(|e| e.to_string()));
            }
        }
        Err(e) => {
            let message = format!("model: {e}");
            for (j, _) in owners.iter() {
                results[*j].push(Err(message.clone()));
            }
        }
    }
    pending.clear();
    owners.clear();
    count
}
