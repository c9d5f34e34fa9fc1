//! The serving engine: a bounded queue in front of one model thread that runs continuous
//! batching.
//!
//! Requests are validated and tokenised by the caller, then queued. The model thread admits
//! queued requests into the running batch before every decode step (within the batch-size and
//! token budgets), steps all their samples together, streams what each step produced, and lets a
//! request leave as soon as all its samples end, its client goes away or its deadline passes.
//! The async runtime never runs model code; the model thread never waits on a client.

use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver, UnboundedSender};

use super::generate::{
    finish_all, prepare, FinishOptions, GenerateError, GenerationRequest, Sample,
};
use super::stepper::{Sequence, Stepper};
use super::stream::{MotionChunk, SampleStream};
use crate::model::bundle::ModelBundle;
use crate::model::template::{Gait, Task};

#[derive(Debug, Clone)]
pub struct EngineConfig {
    /// Most samples decoded together.
    pub max_batch_size: usize,
    /// Most requests waiting for a batch slot; beyond it submissions are refused.
    pub max_queue: usize,
    /// Most tokens (prompt + answer limit, summed over the batch's samples) in the batch.
    pub max_batch_tokens: usize,
    /// Longest a request may wait in the queue.
    pub max_queue_wait: Duration,
    /// Longest a request may take from submission to its last sample.
    pub max_request_time: Duration,
    /// Streaming requests decode their motion every this many codes (see [`SampleStream`]).
    pub stream_decode_interval: usize,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            max_batch_size: 32,
            max_queue: 64,
            max_batch_tokens: 32 * 256,
            max_queue_wait: Duration::from_secs(30),
            max_request_time: Duration::from_secs(120),
            stream_decode_interval: 4,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("the queue is full ({0} requests waiting); retry later")]
    QueueFull(usize),
    #[error("the service is shutting down")]
    Draining,
    #[error("the request waited in the queue for longer than {0:?}")]
    QueueTimeout(Duration),
    #[error("the request did not finish within {0:?}")]
    Timeout(Duration),
    #[error("{0}")]
    Invalid(#[from] GenerateError),
    #[error("the request needs {needed} batch slots, the engine has {max}")]
    TooManySamples { needed: usize, max: usize },
    #[error("internal error: {0}")]
    Internal(String),
}

/// What the engine reports about one request, in order: `Admitted`, then (streaming requests
/// only) `Tokens` and `Chunk`s, then exactly one of `Finished` or `Failed`.
#[derive(Debug)]
pub enum EngineEvent {
    Admitted {
        queue_time: Duration,
    },
    Tokens {
        sample: usize,
        gait: Option<Gait>,
        codes: Vec<u32>,
    },
    Chunk {
        sample: usize,
        chunk: MotionChunk,
    },
    Finished {
        samples: Vec<Sample>,
        stats: RequestStats,
    },
    Failed(EngineError),
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RequestStats {
    pub prompt_tokens: usize,
    pub generated_tokens: usize,
    pub queue_ms: f64,
    pub inference_ms: f64,
    pub total_ms: f64,
}

/// A request for the engine: what to generate and how to report it.
#[derive(Debug, Clone)]
pub struct Job {
    pub request: GenerationRequest,
    pub stream: bool,
    pub include_features: bool,
}

/// The caller's side of a submitted request. Dropping it cancels the request.
pub struct Submission {
    pub id: u64,
    pub events: UnboundedReceiver<EngineEvent>,
}

/// Counters the service reads for health and metrics without touching the model.
#[derive(Debug, Default)]
pub struct EngineState {
    queued: AtomicUsize,
    active_requests: AtomicUsize,
    active_samples: AtomicUsize,
    draining: AtomicBool,
    stopped: AtomicBool,
    next_id: AtomicU64,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct EngineStatus {
    pub queued: usize,
    pub active_requests: usize,
    pub active_samples: usize,
    pub max_queue: usize,
    pub draining: bool,
    /// The model thread has stopped (it only stops after the engine is dropped or on a fatal
    /// error).
    pub stopped: bool,
}

struct Queued {
    task: Task,
    sequences: Vec<Sequence>,
    options: FinishOptions,
    stream: bool,
    events: UnboundedSender<EngineEvent>,
    submitted: Instant,
    span: tracing::Span,
}

#[derive(Clone)]
pub struct Engine {
    queue: SyncSender<Queued>,
    state: Arc<EngineState>,
    config: EngineConfig,
    bundle: Arc<ModelBundle>,
}

impl Engine {
    /// Starts the model thread.
    pub fn start(bundle: Arc<ModelBundle>, config: EngineConfig) -> Self {
        let (queue, receiver) = sync_channel(config.max_queue);
        let state = Arc::new(EngineState::default());
        let worker = Worker {
            bundle: bundle.clone(),
            config: config.clone(),
            state: state.clone(),
            receiver,
        };
        std::thread::Builder::new()
            .name("motionglot-model".into())
            .spawn(move || worker.run())
            .expect("spawning the model thread");
        Self {
            queue,
            state,
            config,
            bundle,
        }
    }

    pub fn bundle(&self) -> &Arc<ModelBundle> {
        &self.bundle
    }

    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    /// Validates, tokenises and queues a request.
    pub fn submit(&self, job: Job) -> Result<Submission, EngineError> {
        if self.state.draining.load(Ordering::SeqCst) {
            return Err(EngineError::Draining);
        }
        let sequences = prepare(&self.bundle, &job.request)?;
        if sequences.len() > self.config.max_batch_size {
            return Err(EngineError::TooManySamples {
                needed: sequences.len(),
                max: self.config.max_batch_size,
            });
        }
        let id = self.state.next_id.fetch_add(1, Ordering::Relaxed);
        let (events, receiver) = unbounded_channel();
        let queued = Queued {
            task: job.request.task,
            options: FinishOptions {
                include_features: job.include_features,
                goal_cell: job.request.goal_cell(),
            },
            sequences,
            stream: job.stream,
            events,
            submitted: Instant::now(),
            span: tracing::info_span!("request", id, task = %job.request.task, seed = job.request.seed),
        };
        self.state.queued.fetch_add(1, Ordering::SeqCst);
        match self.queue.try_send(queued) {
            Ok(()) => {
                metrics::gauge!("motionglot_queue_size").increment(1.0);
                Ok(Submission {
                    id,
                    events: receiver,
                })
            }
            Err(e) => {
                self.state.queued.fetch_sub(1, Ordering::SeqCst);
                Err(match e {
                    TrySendError::Full(_) => EngineError::QueueFull(self.config.max_queue),
                    TrySendError::Disconnected(_) => {
                        EngineError::Internal("the model thread stopped".into())
                    }
                })
            }
        }
    }

    pub fn status(&self) -> EngineStatus {
        let s = &self.state;
        EngineStatus {
            queued: s.queued.load(Ordering::SeqCst),
            active_requests: s.active_requests.load(Ordering::SeqCst),
            active_samples: s.active_samples.load(Ordering::SeqCst),
            max_queue: self.config.max_queue,
            draining: s.draining.load(Ordering::SeqCst),
            stopped: s.stopped.load(Ordering::SeqCst),
        }
    }

    /// Stops admitting new requests; running and queued ones go on.
    pub fn drain(&self) {
        self.state.draining.store(true, Ordering::SeqCst);
    }
}

/// A request in the running batch.
struct Running {
    queued: Queued,
    admitted: Instant,
    first_token: Option<Instant>,
    streams: Vec<Option<SampleStream>>,
    /// Failed and already told so; leaves the batch at the next retirement.
    failed: bool,
}

impl Running {
    fn is_done(&self) -> bool {
        self.queued.sequences.iter().all(Sequence::is_finished)
    }
}

struct Worker {
    bundle: Arc<ModelBundle>,
    config: EngineConfig,
    state: Arc<EngineState>,
    receiver: Receiver<Queued>,
}

impl Worker {
    fn run(self) {
        let bundle = self.bundle.clone();
        let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
        let mut waiting: VecDeque<Queued> = VecDeque::new();
        let mut running: Vec<Running> = Vec::new();
        loop {
            if running.is_empty() && waiting.is_empty() {
                match self.receiver.recv_timeout(Duration::from_millis(200)) {
                    Ok(q) => waiting.push_back(q),
                    Err(RecvTimeoutError::Timeout) => continue,
                    Err(RecvTimeoutError::Disconnected) => break,
                }
            }
            while let Ok(q) = self.receiver.try_recv() {
                waiting.push_back(q);
            }
            self.admit(&mut waiting, &mut running);
            self.publish_gauges(&waiting, &running);
            if running.is_empty() {
                continue;
            }
            self.step(&mut stepper, &mut running);
            self.retire(&mut running);
            self.publish_gauges(&waiting, &running);
        }
        self.state.stopped.store(true, Ordering::SeqCst);
    }

    /// Moves queued requests into the batch, first come first served, while they fit.
    fn admit(&self, waiting: &mut VecDeque<Queued>, running: &mut Vec<Running>) {
        let now = Instant::now();
        // Requests whose client left or whose queue wait ran out leave the queue at once.
        waiting.retain(|q| {
            let keep = if q.events.is_closed() {
                record_outcome(q.task, "cancelled");
                false
            } else if now.duration_since(q.submitted) > self.config.max_queue_wait {
                let _ = q.events.send(EngineEvent::Failed(EngineError::QueueTimeout(
                    self.config.max_queue_wait,
                )));
                record_outcome(q.task, "queue_timeout");
                false
            } else {
                true
            };
            if !keep {
                self.leave_queue();
            }
            keep
        });
        let mut samples: usize = running.iter().map(|r| r.queued.sequences.len()).sum();
        let mut tokens: usize = running.iter().map(|r| budget_of(&r.queued)).sum();
        while let Some(next) = waiting.front() {
            let fits = samples + next.sequences.len() <= self.config.max_batch_size
                && (running.is_empty() || tokens + budget_of(next) <= self.config.max_batch_tokens);
            if !fits {
                break;
            }
            let q = waiting.pop_front().expect("front exists");
            self.leave_queue();
            samples += q.sequences.len();
            tokens += budget_of(&q);
            let queue_time = now.duration_since(q.submitted);
            metrics::histogram!("motionglot_queue_duration_seconds")
                .record(queue_time.as_secs_f64());
            let _ = q.events.send(EngineEvent::Admitted { queue_time });
            let streams = q
                .sequences
                .iter()
                .map(|s| {
                    if q.stream {
                        SampleStream::new(
                            &self.bundle,
                            s.task.output(),
                            self.config.stream_decode_interval,
                        )
                    } else {
                        None
                    }
                })
                .collect();
            running.push(Running {
                queued: q,
                admitted: now,
                first_token: None,
                streams,
                failed: false,
            });
        }
    }

    fn leave_queue(&self) {
        self.state.queued.fetch_sub(1, Ordering::SeqCst);
        metrics::gauge!("motionglot_queue_size").decrement(1.0);
    }

    fn publish_gauges(&self, waiting: &VecDeque<Queued>, running: &[Running]) {
        let samples: usize = running
            .iter()
            .map(|r| {
                r.queued
                    .sequences
                    .iter()
                    .filter(|s| !s.is_finished())
                    .count()
            })
            .sum();
        self.state
            .active_requests
            .store(running.len(), Ordering::SeqCst);
        self.state.active_samples.store(samples, Ordering::SeqCst);
        metrics::gauge!("motionglot_batch_size").set(samples as f64);
        metrics::gauge!("motionglot_waiting_requests").set(waiting.len() as f64);
    }

    /// One decode step for the whole batch. A failure (error or panic) is retried request by
    /// request so that only the request that causes it fails.
    fn step(&self, stepper: &mut Stepper<'_>, running: &mut [Running]) {
        let started = Instant::now();
        let result = {
            let mut batch: Vec<&mut Sequence> = running
                .iter_mut()
                .filter(|r| !r.failed)
                .flat_map(|r| r.queued.sequences.iter_mut())
                .collect();
            catch_unwind(AssertUnwindSafe(|| stepper.step(&mut batch)))
        };
        metrics::histogram!("motionglot_batch_step_duration_seconds")
            .record(started.elapsed().as_secs_f64());
        match result {
            Ok(Ok(advanced)) => self.report_step(running, &advanced),
            _ => {
                for r in running.iter_mut() {
                    let mut batch: Vec<&mut Sequence> = r.queued.sequences.iter_mut().collect();
                    match catch_unwind(AssertUnwindSafe(|| stepper.step(&mut batch))) {
                        Ok(Ok(advanced)) => self.report_step(std::slice::from_mut(r), &advanced),
                        Ok(Err(e)) => fail(r, EngineError::Internal(format!("model: {e}"))),
                        Err(_) => fail(
                            r,
                            EngineError::Internal("the model panicked on this request".into()),
                        ),
                    }
                }
            }
        }
    }

    /// Streams the tokens of one step. `advanced` indexes the concatenated sequences of `running`.
    fn report_step(&self, running: &mut [Running], advanced: &[(usize, u32)]) {
        let now = Instant::now();
        let mut offset = 0;
        let mut advanced = advanced.iter().peekable();
        for r in running.iter_mut() {
            let count = r.queued.sequences.len();
            while let Some(&&(i, id)) = advanced.peek() {
                if i >= offset + count {
                    break;
                }
                advanced.next();
                if r.first_token.is_none() {
                    r.first_token = Some(now);
                    metrics::histogram!("motionglot_time_to_first_token_seconds")
                        .record(now.duration_since(r.queued.submitted).as_secs_f64());
                }
                if r.queued.stream {
                    self.stream_token(r, i - offset, id);
                }
            }
            offset += count;
        }
    }

    fn stream_token(&self, r: &mut Running, sample: usize, id: u32) {
        let template = &self.bundle.template;
        let seq = &r.queued.sequences[sample];
        let task = seq.task;
        let layout = &template.layout;
        let ended = seq.is_finished();
        let gait = template.gait_of(id);
        let code = [&layout.robot_motion, &layout.human_motion]
            .into_iter()
            .find_map(|range| range.code(id));
        if gait.is_some() || code.is_some() {
            let _ = r.queued.events.send(EngineEvent::Tokens {
                sample,
                gait,
                codes: code.into_iter().collect(),
            });
        }
        let Some(stream) = r.streams[sample].as_mut() else {
            return;
        };
        let chunk = match code {
            Some(code) if !ended => stream.push(&self.bundle, code),
            Some(code) => stream.push(&self.bundle, code).and_then(|c| {
                // A last code and the end of the motion in one step: emit both parts.
                let rest = stream.finish(&self.bundle)?;
                Ok(merge(c, rest))
            }),
            None if ended => stream.finish(&self.bundle),
            None => Ok(None),
        };
        match chunk {
            Ok(Some(chunk)) => {
                let _ = r.queued.events.send(EngineEvent::Chunk { sample, chunk });
            }
            Ok(None) => {}
            Err(e) => {
                tracing::warn!(parent: &r.queued.span, task = %task, "streaming decode failed: {e}")
            }
        }
    }

    /// Finishes, cancels and times out requests.
    fn retire(&self, running: &mut Vec<Running>) {
        let now = Instant::now();
        let mut finished = Vec::new();
        let mut index = 0;
        while index < running.len() {
            let r = &running[index];
            let leave = if r.failed {
                true
            } else if r.queued.events.is_closed() {
                record_outcome(r.queued.task, "cancelled");
                true
            } else if now.duration_since(r.queued.submitted) > self.config.max_request_time {
                let _ = r
                    .queued
                    .events
                    .send(EngineEvent::Failed(EngineError::Timeout(
                        self.config.max_request_time,
                    )));
                record_outcome(r.queued.task, "timeout");
                true
            } else if r.is_done() {
                finished.push(running.swap_remove(index));
                continue;
            } else {
                false
            };
            if leave {
                running.swap_remove(index);
            } else {
                index += 1;
            }
        }
        if !finished.is_empty() {
            self.deliver(finished);
        }
    }

    /// Decodes the motions of all requests that finished this step in shared VQ-VAE batches.
    fn deliver(&self, finished: Vec<Running>) {
        let items: Vec<(&Sequence, FinishOptions)> = finished
            .iter()
            .flat_map(|r| r.queued.sequences.iter().map(|s| (s, r.queued.options)))
            .collect();
        let results = catch_unwind(AssertUnwindSafe(|| finish_all(&self.bundle, &items)));
        let mut results = match results {
            Ok(results) => results.into_iter(),
            Err(_) => {
                for r in &finished {
                    let _ = r
                        .queued
                        .events
                        .send(EngineEvent::Failed(EngineError::Internal(
                            "decoding the motion panicked".into(),
                        )));
                    record_outcome(r.queued.task, "error");
                }
                return;
            }
        };
        let now = Instant::now();
        for r in finished {
            let samples: Result<Vec<Sample>, GenerateError> =
                results.by_ref().take(r.queued.sequences.len()).collect();
            let q = &r.queued;
            match samples {
                Ok(samples) => {
                    let stats = RequestStats {
                        prompt_tokens: q.sequences.iter().map(Sequence::prompt_len).sum(),
                        generated_tokens: q.sequences.iter().map(|s| s.generated.len()).sum(),
                        queue_ms: ms(r.admitted.duration_since(q.submitted)),
                        inference_ms: ms(now.duration_since(r.admitted)),
                        total_ms: ms(now.duration_since(q.submitted)),
                    };
                    metrics::histogram!("motionglot_inference_duration_seconds")
                        .record(now.duration_since(r.admitted).as_secs_f64());
                    metrics::histogram!("motionglot_request_duration_seconds")
                        .record(now.duration_since(q.submitted).as_secs_f64());
                    metrics::counter!("motionglot_generated_tokens_total")
                        .increment(stats.generated_tokens as u64);
                    tracing::info!(parent: &q.span, total_ms = stats.total_ms, generated = stats.generated_tokens, "finished");
                    let _ = q.events.send(EngineEvent::Finished { samples, stats });
                    record_outcome(q.task, "success");
                }
                Err(e) => {
                    let _ = q
                        .events
                        .send(EngineEvent::Failed(EngineError::Internal(e.to_string())));
                    record_outcome(q.task, "error");
                }
            }
        }
    }
}

fn merge(first: Option<MotionChunk>, second: Option<MotionChunk>) -> Option<MotionChunk> {
    match (first, second) {
        (
            Some(MotionChunk::Robot {
                start_frame,
                mut velocities,
                mut path,
            }),
            Some(MotionChunk::Robot {
                velocities: v2,
                path: p2,
                ..
            }),
        ) => {
            velocities.extend(v2);
            path.extend(p2);
            Some(MotionChunk::Robot {
                start_frame,
                velocities,
                path,
            })
        }
        (
            Some(MotionChunk::Human {
                start_frame,
                mut joints,
            }),
            Some(MotionChunk::Human { joints: j2, .. }),
        ) => {
            joints.extend(j2);
            Some(MotionChunk::Human {
                start_frame,
                joints,
            })
        }
        (a, b) => a.or(b),
    }
}

fn fail(r: &mut Running, error: EngineError) {
    tracing::error!(parent: &r.queued.span, "{error}");
    let _ = r.queued.events.send(EngineEvent::Failed(error));
    record_outcome(r.queued.task, "error");
    r.failed = true;
}

/// The tokens a request may occupy: its prompts plus its answer limits.
fn budget_of(q: &Queued) -> usize {
    q.sequences.iter().map(Sequence::token_budget).sum()
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub fn record_outcome(task: Task, outcome: &'static str) {
    metrics::counter!("motionglot_requests_total", "task" => task.name(), "outcome" => outcome)
        .increment(1);
}
