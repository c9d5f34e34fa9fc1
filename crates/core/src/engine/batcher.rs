//! The serving engine's handle: bounded admission in front of one model thread that runs
//! continuous batching ([`super::worker`]), typed per-request event channels and the counters
//! that health checks and metrics read.
//!
//! A request is checked and tokenised by the caller's thread in [`Engine::submit`], then waits
//! for a batch slot. Every request not yet admitted counts against `max_queue`, wherever it
//! waits. The async runtime never runs model code; the model thread never waits on a client.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{channel, Sender};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver, UnboundedSender};

use super::generate::GenerateError;
use super::output::{Decoded, FinishOptions, TaskOutput};
use super::request::{CheckedRequest, TaskRequest};
use super::stream::MotionChunk;
use super::worker::{Queued, Worker};
use crate::model::bundle::ModelBundle;
use crate::model::synonyms::Replacement;
use crate::model::template::{Gait, Task};
use crate::motion::robot::VelocityLimits;

/// [`EngineConfig::stream_start_priority`] unless set: starting streams may take three
/// quarters of the model's time (1 and 10 measured worse and the same: see the README).
pub const DEFAULT_STREAM_START_PRIORITY: f32 = 3.0;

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
    /// Streaming requests decode their motion every this many codes (see
    /// [`super::stream::SampleStream`]).
    pub stream_decode_interval: usize,
    /// Streams that have not sent their first chunk step on their own, ahead of the rest of
    /// the batch, for up to this multiple of the batch's last step time between two batch
    /// steps (a step of the batch's turn when it steps in turns; 3.0: they may take three
    /// quarters of the model's time; 0 turns it off). A first chunk needs every code its
    /// frames depend on (the decoder's reach, ~10-22 codes), so in a large batch it would
    /// otherwise wait that many large steps.
    pub stream_start_priority: f32,
    /// Most samples stepped in one forward call (0: the whole batch; None: the model's
    /// [`crate::model::gpt2::Gpt2::preferred_step_sequences`]). A larger batch takes turns,
    /// the requests stepped longest ago first, so that every step is short and new requests
    /// join sooner (see the README).
    pub max_step_samples: Option<usize>,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            max_batch_size: 32,
            max_queue: 64,
            max_batch_tokens: 32 * 256,
            max_queue_wait: Duration::from_secs(30),
            max_request_time: Duration::from_secs(120),
            stream_decode_interval: 8,
            stream_start_priority: DEFAULT_STREAM_START_PRIORITY,
            max_step_samples: None,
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
pub enum EngineEvent<T> {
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
    Finished(Report<T>),
    Failed(EngineError),
}

/// A finished request.
#[derive(Debug, Clone)]
pub struct Report<T> {
    pub samples: Vec<T>,
    pub stats: RequestStats,
    /// The motion codes a captioning prompt was made of (empty for other tasks).
    pub input_codes: Vec<u32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RequestStats {
    pub prompt_tokens: usize,
    /// The text was cut to fit the prompt budget.
    pub prompt_truncated: bool,
    /// Words of the text the model never read, and the synonyms it read instead.
    pub replaced_words: Vec<Replacement>,
    /// Candidates drawn per returned sample (every one counted in the token figures).
    pub best_of: usize,
    /// The clauses a text was answered as, one after the other (empty: read whole).
    pub clauses: Vec<String>,
    pub generated_tokens: usize,
    pub queue_ms: f64,
    pub inference_ms: f64,
    pub total_ms: f64,
}

/// How a request wants its results.
#[derive(Debug, Clone, Copy, Default)]
pub struct Delivery {
    /// Stream tokens and motion chunks as they are generated.
    pub stream: bool,
    /// Clamp streamed robot velocities to these limits (before integrating the path).
    pub limits: Option<VelocityLimits>,
    /// Include raw 263-d features of human motions.
    pub include_features: bool,
}

/// The caller's side of a submitted request. Dropping it cancels the request.
pub struct Submission<T> {
    pub id: u64,
    pub seed: u64,
    pub events: UnboundedReceiver<EngineEvent<T>>,
}

/// Counters the service reads for health and metrics without touching the model.
#[derive(Debug, Default)]
pub(crate) struct EngineState {
    pub(crate) queued: AtomicUsize,
    pub(crate) active_requests: AtomicUsize,
    pub(crate) active_samples: AtomicUsize,
    draining: AtomicBool,
    pub(crate) stopped: AtomicBool,
    next_id: AtomicU64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EngineStatus {
    pub queued: usize,
    pub active_requests: usize,
    pub active_samples: usize,
    pub max_queue: usize,
    pub draining: bool,
    /// The model thread has stopped: after the engine is dropped, or when it could not go on.
    pub stopped: bool,
}

impl EngineStatus {
    /// Whether new work would be taken: not stopped, not draining, room in the queue.
    pub fn is_ready(&self) -> bool {
        !self.stopped && !self.draining && self.queued < self.max_queue
    }
}

/// One request's event channel as the model thread sees it, whatever its sample type.
pub(crate) trait Sink: Send {
    fn is_closed(&self) -> bool;
    fn admitted(&self, queue_time: Duration);
    fn tokens(&self, sample: usize, gait: Option<Gait>, codes: Vec<u32>);
    fn chunk(&self, sample: usize, chunk: MotionChunk);
    fn failed(&self, error: EngineError);
    /// Builds the request's samples from its decoded answers and sends them.
    fn finish(
        &self,
        bundle: &ModelBundle,
        decoded: Vec<Result<Decoded, GenerateError>>,
        options: &FinishOptions,
        stats: RequestStats,
        input_codes: Vec<u32>,
    ) -> Result<(), GenerateError>;
}

impl<T: TaskOutput> Sink for UnboundedSender<EngineEvent<T>> {
    fn is_closed(&self) -> bool {
        UnboundedSender::is_closed(self)
    }

    fn admitted(&self, queue_time: Duration) {
        let _ = self.send(EngineEvent::Admitted { queue_time });
    }

    fn tokens(&self, sample: usize, gait: Option<Gait>, codes: Vec<u32>) {
        let _ = self.send(EngineEvent::Tokens {
            sample,
            gait,
            codes,
        });
    }

    fn chunk(&self, sample: usize, chunk: MotionChunk) {
        let _ = self.send(EngineEvent::Chunk { sample, chunk });
    }

    fn failed(&self, error: EngineError) {
        let _ = self.send(EngineEvent::Failed(error));
    }

    fn finish(
        &self,
        bundle: &ModelBundle,
        decoded: Vec<Result<Decoded, GenerateError>>,
        options: &FinishOptions,
        stats: RequestStats,
        input_codes: Vec<u32>,
    ) -> Result<(), GenerateError> {
        let samples = decoded
            .into_iter()
            .map(|d| T::build(bundle, d?, options))
            .collect::<Result<Vec<T>, GenerateError>>()?;
        let _ = self.send(EngineEvent::Finished(Report {
            samples,
            stats,
            input_codes,
        }));
        Ok(())
    }
}

#[derive(Clone)]
pub struct Engine {
    queue: Sender<Queued>,
    state: Arc<EngineState>,
    config: EngineConfig,
    bundle: Arc<ModelBundle>,
}

impl Engine {
    /// Starts the model thread.
    pub fn start(bundle: Arc<ModelBundle>, config: EngineConfig) -> Self {
        super::fault::from_environment();
        let (queue, receiver) = channel();
        let state = Arc::new(EngineState::default());
        let worker = Worker::new(bundle.clone(), config.clone(), state.clone(), receiver);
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

    /// Checks, tokenises and queues a request; refuses it when `max_queue` requests already
    /// wait for a batch slot.
    pub fn submit<T: TaskOutput>(
        &self,
        request: TaskRequest<T>,
        delivery: Delivery,
    ) -> Result<Submission<T>, EngineError> {
        let task = request.task();
        let result = self.enqueue(request, delivery);
        if let Err(e) = &result {
            record_outcome(task, e.outcome());
        }
        result
    }

    fn enqueue<T: TaskOutput>(
        &self,
        request: TaskRequest<T>,
        delivery: Delivery,
    ) -> Result<Submission<T>, EngineError> {
        if self.state.draining.load(Ordering::SeqCst) {
            return Err(EngineError::Draining);
        }
        if self.state.stopped.load(Ordering::SeqCst) {
            return Err(EngineError::Internal("the model thread stopped".into()));
        }
        // Asked of the request as sent: holding best_of to the batch must not let a stream in.
        if delivery.stream && request.params.best_of > 1 {
            return Err(EngineError::Invalid(GenerateError::Invalid(
                "best_of cannot be streamed: which candidate is kept is known only once all are done".into(),
            )));
        }
        let best_of_asked = request.params.best_of;
        let mut checked: CheckedRequest = request.check(&self.bundle)?;
        // Also as sent: `check` holds best_of to 32 / n, which would let n > 1 slip past.
        if best_of_asked > self.config.max_batch_size {
            return Err(EngineError::TooManySamples {
                needed: best_of_asked,
                max: self.config.max_batch_size,
            });
        }
        checked.hold_candidates(self.config.max_batch_size);
        if checked.sequence_count() > self.config.max_batch_size {
            return Err(EngineError::TooManySamples {
                needed: checked.sequence_count(),
                max: self.config.max_batch_size,
            });
        }
        if self.state.queued.fetch_add(1, Ordering::SeqCst) >= self.config.max_queue {
            self.state.queued.fetch_sub(1, Ordering::SeqCst);
            return Err(EngineError::QueueFull(self.config.max_queue));
        }
        let id = self.state.next_id.fetch_add(1, Ordering::Relaxed);
        let seed = checked.params.seed;
        let (events, receiver) = unbounded_channel::<EngineEvent<T>>();
        let queued = Queued::new(id, checked, delivery, Box::new(events));
        if self.queue.send(queued).is_err() {
            self.state.queued.fetch_sub(1, Ordering::SeqCst);
            return Err(EngineError::Internal("the model thread stopped".into()));
        }
        metrics::gauge!("motionglot_queue_size").increment(1.0);
        Ok(Submission {
            id,
            seed,
            events: receiver,
        })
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

impl<T> Submission<T> {
    /// Waits for the verdict, skipping progress events (blocking: not for async code).
    pub fn wait_blocking(mut self) -> Result<Report<T>, EngineError> {
        while let Some(event) = self.events.blocking_recv() {
            match event {
                EngineEvent::Finished(report) => return Ok(report),
                EngineEvent::Failed(e) => return Err(e),
                _ => {}
            }
        }
        Err(EngineError::Internal(
            "the engine dropped the request".into(),
        ))
    }

    /// Waits for the verdict, skipping progress events. Dropping the future (the client went
    /// away) drops the submission, which cancels the request at the next decode step.
    pub async fn wait(mut self) -> Result<Report<T>, EngineError> {
        while let Some(event) = self.events.recv().await {
            match event {
                EngineEvent::Finished(report) => return Ok(report),
                EngineEvent::Failed(e) => return Err(e),
                _ => {}
            }
        }
        Err(EngineError::Internal(
            "the engine dropped the request".into(),
        ))
    }
}

impl EngineError {
    /// The `outcome` label of `motionglot_requests_total`.
    pub fn outcome(&self) -> &'static str {
        match self {
            EngineError::QueueFull(_) => "overloaded",
            EngineError::Draining => "unavailable",
            EngineError::QueueTimeout(_) => "queue_timeout",
            EngineError::Timeout(_) => "timeout",
            EngineError::Invalid(_) | EngineError::TooManySamples { .. } => "invalid_request",
            EngineError::Internal(_) => "error",
        }
    }
}

pub fn record_outcome(task: Task, outcome: &'static str) {
    metrics::counter!("motionglot_requests_total", "task" => task.name(), "outcome" => outcome)
        .increment(1);
}

pub(crate) fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
