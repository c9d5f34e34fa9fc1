//! The model thread: continuous batching over the requests the [`super::batcher::Engine`]
//! queues.
//!
//! Before every decode step it admits waiting requests into the running batch (within the
//! batch-size and token budgets), then steps all their samples together, streams what the step
//! produced, and lets a request leave as soon as its samples end, its client goes away or its
//! deadline passes. Faults stay with the request that caused them: each phase runs per request
//! under `catch_unwind`, and a failed batched step is rolled back and retried request by
//! request. If the thread itself cannot go on, it fails every request and marks the engine
//! stopped, which fails liveness.

use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use candle_core::Tensor;

use super::batcher::{
    ms, record_outcome, Delivery, EngineConfig, EngineError, EngineState, RequestStats, Sink,
};
use super::fault::{self, Phase};
use super::generate::GenerateError;
use super::goal_plan;
use super::output::{decode_finished, FinishOptions};
use super::request::CheckedRequest;
use super::rerank::{choose_together, keep, Ranking};
use super::stepper::{Checkpoint, Sequence, Stepper};
use super::stream::{decode_due, DueDecode, SampleStream};
use crate::model::bundle::ModelBundle;
use crate::model::template::Task;

/// A request waiting for a batch slot.
pub(crate) struct Queued {
    task: Task,
    checked: CheckedRequest,
    delivery: Delivery,
    sink: Box<dyn Sink>,
    submitted: Instant,
    span: tracing::Span,
}

impl Queued {
    pub(crate) fn new(
        id: u64,
        checked: CheckedRequest,
        delivery: Delivery,
        sink: Box<dyn Sink>,
    ) -> Self {
        let task = checked.task;
        let span = tracing::info_span!("request", id, task = %task, seed = checked.params.seed);
        Self {
            task,
            checked,
            delivery,
            sink,
            submitted: Instant::now(),
            span,
        }
    }
}

/// A request in the running batch.
struct Running {
    queued: Queued,
    sequences: Vec<Sequence>,
    input_codes: Vec<u32>,
    options: FinishOptions,
    admitted: Instant,
    first_token: Option<Instant>,
    /// When a stream of it sent its first chunk of motion.
    first_chunk: Option<Instant>,
    streams: Vec<Option<SampleStream>>,
    /// Failed and already told so; leaves the batch at the next retirement.
    failed: bool,
    /// The turn (see [`Turns`]) in which it last stepped with the batch.
    last_turn: u64,
    /// Set once a best-of ranking dropped candidates: the tokens all of them took, which the
    /// request's usage reports.
    usage_of_all_candidates: Option<TokenUsage>,
}

#[derive(Debug, Clone, Copy)]
struct TokenUsage {
    prompt_tokens: usize,
    generated_tokens: usize,
}

impl TokenUsage {
    fn of(sequences: &[Sequence]) -> Self {
        Self {
            prompt_tokens: sequences.iter().map(Sequence::prompt_len).sum(),
            generated_tokens: sequences.iter().map(|s| s.generated.len()).sum(),
        }
    }
}

impl Running {
    fn seed(&self) -> u64 {
        self.queued.checked.params.seed
    }

    fn is_done(&self) -> bool {
        self.sequences.iter().all(Sequence::is_finished)
    }

    /// Per sample, the features its stream has already released for the whole motion.
    fn released_features(&self, bundle: &ModelBundle) -> Vec<Option<Tensor>> {
        self.streams
            .iter()
            .map(|stream| stream.as_ref()?.released_features(bundle))
            .collect()
    }

    /// Streamed, and a stream of it has not sent its first chunk.
    fn awaits_first_chunk(&self) -> bool {
        !self.failed
            && self
                .streams
                .iter()
                .flatten()
                .any(SampleStream::awaits_first_chunk)
    }

    fn fail(&mut self, error: EngineError) {
        tracing::error!(parent: &self.queued.span, "{error}");
        self.queued.sink.failed(error);
        record_outcome(self.queued.task, "error");
        self.failed = true;
    }
}

/// The model time given to streams before their first chunk (stepped without the rest of the
/// batch) since the batch (or its turn, see [`Turns`]) last stepped, and how long that step
/// took.
#[derive(Debug, Default)]
struct StartLane {
    since_batch_step: Duration,
    batch_step: Duration,
}

impl StartLane {
    /// Whether the streams still starting may step alone now: some are starting, some are
    /// not (else the whole batch is theirs), and their share of time is not spent.
    fn is_due(&self, priority: f32, starting: usize, live: usize) -> bool {
        priority > 0.0
            && starting > 0
            && starting < live
            // In f64 seconds: an infinite priority (no cap) must not overflow a Duration.
            && self.since_batch_step.as_secs_f64() < self.batch_step.as_secs_f64() * f64::from(priority)
    }

    fn record(&mut self, starters_only: bool, took: Duration) {
        if starters_only {
            self.since_batch_step += took;
        } else {
            self.since_batch_step = Duration::ZERO;
            self.batch_step = took;
        }
    }
}

/// Steps of a batch larger than [`EngineConfig::max_step_samples`] in turns: each step takes
/// the requests that stepped longest ago, as many as fit.
#[derive(Debug, Default)]
struct Turns {
    last: u64,
}

/// What [`Turns`] needs of a request.
trait TakesTurns {
    /// Samples that still step.
    fn live_samples(&self) -> usize;
    /// The turn in which it last stepped (0: never).
    fn last_turn(&self) -> u64;
    fn set_last_turn(&mut self, turn: u64);
}

impl TakesTurns for &mut Running {
    fn live_samples(&self) -> usize {
        self.sequences.iter().filter(|s| !s.is_finished()).count()
    }

    fn last_turn(&self) -> u64 {
        self.last_turn
    }

    fn set_last_turn(&mut self, turn: u64) {
        self.last_turn = turn;
    }
}

impl Turns {
    /// The requests of the next step among `ready`: those that stepped longest ago, at most
    /// `max_samples` live samples (0: all of them), and at least one request.
    fn take<T: TakesTurns>(&mut self, mut ready: Vec<T>, max_samples: usize) -> Vec<T> {
        if max_samples == 0 {
            return ready;
        }
        // Stable: among requests that last stepped together, the earlier admitted goes first.
        ready.sort_by_key(T::last_turn);
        self.last += 1;
        let mut samples = 0;
        let mut turn = Vec::new();
        for mut r in ready {
            let own = r.live_samples();
            if !turn.is_empty() && samples + own > max_samples {
                break;
            }
            samples += own;
            r.set_last_turn(self.last);
            turn.push(r);
        }
        turn
    }
}

pub(crate) struct Worker {
    bundle: Arc<ModelBundle>,
    config: EngineConfig,
    state: Arc<EngineState>,
    receiver: Receiver<Queued>,
}

/// Runs `f`, turning a panic into an error that names what panicked.
fn guarded<R>(what: &str, f: impl FnOnce() -> Result<R, GenerateError>) -> Result<R, EngineError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(value)) => Ok(value),
        // Found in the request itself (a motion that cannot be encoded): the client's error.
        Ok(Err(e @ GenerateError::Invalid(_))) => Err(EngineError::Invalid(e)),
        Ok(Err(e)) => Err(EngineError::Internal(format!("{what}: {e}"))),
        Err(_) => Err(EngineError::Internal(format!(
            "{what} panicked on this request"
        ))),
    }
}

impl Worker {
    pub(crate) fn new(
        bundle: Arc<ModelBundle>,
        config: EngineConfig,
        state: Arc<EngineState>,
        receiver: Receiver<Queued>,
    ) -> Self {
        Self {
            bundle,
            config,
            state,
            receiver,
        }
    }

    pub(crate) fn run(self) {
        let bundle = self.bundle.clone();
        let mut stepper = Stepper::new(&bundle.gpt, &bundle.template);
        let mut waiting: VecDeque<Queued> = VecDeque::new();
        let mut running: Vec<Running> = Vec::new();
        let mut lane = StartLane::default();
        let mut turns = Turns::default();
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
            let iteration = catch_unwind(AssertUnwindSafe(|| {
                self.iterate(
                    &mut stepper,
                    &mut waiting,
                    &mut running,
                    &mut lane,
                    &mut turns,
                )
            }));
            if iteration.is_err() {
                tracing::error!("the model thread cannot go on; failing every request");
                break;
            }
        }
        self.state.stopped.store(true, Ordering::SeqCst);
        self.fail_all(waiting, running);
    }

    fn iterate(
        &self,
        stepper: &mut Stepper<'_>,
        waiting: &mut VecDeque<Queued>,
        running: &mut Vec<Running>,
        lane: &mut StartLane,
        turns: &mut Turns,
    ) {
        self.admit(waiting, running);
        fault::trip(Phase::Loop, running.iter().map(Running::seed));
        self.publish_gauges(waiting, running);
        if running.is_empty() {
            return;
        }
        let starting: Vec<bool> = running.iter().map(Running::awaits_first_chunk).collect();
        let live = running.iter().filter(|r| !r.failed).count();
        let count = starting.iter().filter(|&&s| s).count();
        let starters_only = lane.is_due(self.config.stream_start_priority, count, live);
        let ready: Vec<&mut Running> = running
            .iter_mut()
            .zip(&starting)
            .filter(|(r, &starting)| !r.failed && (!starters_only || starting))
            .map(|(r, _)| r)
            .collect();
        let batch = if starters_only {
            ready
        } else {
            turns.take(ready, self.max_step_samples())
        };
        let started = Instant::now();
        self.step(stepper, batch);
        lane.record(starters_only, started.elapsed());
        self.retire(stepper, running);
        self.publish_gauges(waiting, running);
    }

    fn max_step_samples(&self) -> usize {
        self.config
            .max_step_samples
            .unwrap_or_else(|| self.bundle.gpt.preferred_step_sequences())
    }

    /// Tells every request still held, and every one still arriving, that the engine stopped.
    fn fail_all(&self, waiting: VecDeque<Queued>, running: Vec<Running>) {
        let stopped = || EngineError::Internal("the model thread stopped".into());
        for q in waiting.into_iter().chain(self.receiver.try_iter()) {
            self.leave_queue();
            q.sink.failed(stopped());
            record_outcome(q.task, "error");
        }
        for r in running {
            if !r.failed {
                r.queued.sink.failed(stopped());
                record_outcome(r.queued.task, "error");
            }
        }
        self.state.active_requests.store(0, Ordering::SeqCst);
        self.state.active_samples.store(0, Ordering::SeqCst);
    }

    /// Moves queued requests into the batch, first come first served, while they fit.
    fn admit(&self, waiting: &mut VecDeque<Queued>, running: &mut Vec<Running>) {
        let now = Instant::now();
        // Requests whose client left or whose queue wait ran out leave the queue at once.
        waiting.retain(|q| {
            let keep = if q.sink.is_closed() {
                record_outcome(q.task, "cancelled");
                false
            } else if now.duration_since(q.submitted) > self.config.max_queue_wait {
                q.sink
                    .failed(EngineError::QueueTimeout(self.config.max_queue_wait));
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
        let mut batch_sequences: usize = running.iter().map(|r| r.sequences.len()).sum();
        let mut tokens: usize = running
            .iter()
            .map(|r| r.queued.checked.token_budget())
            .sum();
        while let Some(next) = waiting.front() {
            let budget = next.checked.token_budget();
            let fits = batch_sequences + next.checked.sequence_count()
                <= self.config.max_batch_size
                && (running.is_empty() || tokens + budget <= self.config.max_batch_tokens);
            if !fits {
                break;
            }
            let q = waiting.pop_front().expect("front exists");
            self.leave_queue();
            batch_sequences += q.checked.sequence_count();
            tokens += budget;
            let queue_time = now.duration_since(q.submitted);
            metrics::histogram!("motionglot_queue_duration_seconds")
                .record(queue_time.as_secs_f64());
            match guarded("preparing the prompt", || {
                fault::trip(Phase::Admit, [q.checked.params.seed]);
                q.checked.sequences(&self.bundle)
            }) {
                Ok((sequences, input_codes)) => {
                    q.sink.admitted(queue_time);
                    running.push(self.start(q, sequences, input_codes, now));
                }
                Err(e) => {
                    tracing::warn!(parent: &q.span, "{e}");
                    q.sink.failed(e);
                    record_outcome(q.task, "error");
                }
            }
        }
    }

    fn start(
        &self,
        queued: Queued,
        sequences: Vec<Sequence>,
        input_codes: Vec<u32>,
        now: Instant,
    ) -> Running {
        let delivery = queued.delivery;
        let streams = sequences
            .iter()
            .map(|s| {
                delivery
                    .stream
                    .then(|| {
                        SampleStream::new(
                            &self.bundle,
                            s.task.output(),
                            self.config.stream_decode_interval,
                            delivery.limits,
                        )
                    })
                    .flatten()
            })
            .collect();
        let options = FinishOptions {
            include_features: delivery.include_features,
            goal_cell: queued.checked.goal_cell,
        };
        Running {
            queued,
            sequences,
            input_codes,
            options,
            admitted: now,
            first_token: None,
            first_chunk: None,
            streams,
            failed: false,
            last_turn: 0,
            usage_of_all_candidates: None,
        }
    }

    fn leave_queue(&self) {
        self.state.queued.fetch_sub(1, Ordering::SeqCst);
        metrics::gauge!("motionglot_queue_size").decrement(1.0);
    }

    fn publish_gauges(&self, waiting: &VecDeque<Queued>, running: &[Running]) {
        let samples: usize = running
            .iter()
            .map(|r| r.sequences.iter().filter(|s| !s.is_finished()).count())
            .sum();
        self.state
            .active_requests
            .store(running.len(), Ordering::SeqCst);
        self.state.active_samples.store(samples, Ordering::SeqCst);
        metrics::gauge!("motionglot_batch_size").set(samples as f64);
        metrics::gauge!("motionglot_waiting_requests").set(waiting.len() as f64);
    }

    /// One decode step for the whole batch. A failure (error or panic) rolls every sequence
    /// back to where it was and retries request by request, so that only the request that
    /// causes it fails and the others get exactly what they would get alone.
    /// `running` holds no failed request.
    fn step(&self, stepper: &mut Stepper<'_>, mut running: Vec<&mut Running>) {
        let started = Instant::now();
        let checkpoints: Vec<Vec<Checkpoint>> = running
            .iter()
            .map(|r| r.sequences.iter().map(Sequence::checkpoint).collect())
            .collect();
        let result = {
            let seeds: Vec<u64> = running.iter().map(|r| r.seed()).collect();
            let mut batch: Vec<&mut Sequence> = running
                .iter_mut()
                .flat_map(|r| r.sequences.iter_mut())
                .collect();
            catch_unwind(AssertUnwindSafe(|| {
                fault::trip(Phase::Step, seeds);
                stepper.step(&mut batch)
            }))
        };
        metrics::histogram!("motionglot_batch_step_duration_seconds")
            .record(started.elapsed().as_secs_f64());
        if let Ok(Ok(advanced)) = result {
            self.report_step(running, &advanced);
            return;
        }
        for (r, checkpoints) in running.iter_mut().zip(checkpoints) {
            for (sequence, checkpoint) in r.sequences.iter_mut().zip(checkpoints) {
                sequence.restore(checkpoint);
            }
        }
        for r in running {
            let seed = r.seed();
            let mut batch: Vec<&mut Sequence> = r.sequences.iter_mut().collect();
            match catch_unwind(AssertUnwindSafe(|| {
                fault::trip(Phase::Step, [seed]);
                stepper.step(&mut batch)
            })) {
                Ok(Ok(advanced)) => self.report_step(vec![r], &advanced),
                Ok(Err(e)) => r.fail(EngineError::Internal(format!("model: {e}"))),
                Err(_) => r.fail(EngineError::Internal(
                    "the model panicked on this request".into(),
                )),
            }
        }
    }

    /// Reports the tokens of one step. `advanced` indexes the concatenated sequences of
    /// `running`.
    fn report_step(&self, mut running: Vec<&mut Running>, advanced: &[(usize, u32)]) {
        self.follow_plans(&mut running);
        let now = Instant::now();
        let mut due = Vec::with_capacity(running.len());
        let mut offset = 0;
        let mut advanced = advanced.iter().peekable();
        for r in running.iter_mut() {
            let count = r.sequences.len();
            let mut mine = Vec::new();
            while let Some(&&(i, id)) = advanced.peek() {
                if i >= offset + count {
                    break;
                }
                advanced.next();
                mine.push((i - offset, id));
            }
            offset += count;
            if !mine.is_empty() && r.first_token.is_none() {
                r.first_token = Some(now);
                metrics::histogram!("motionglot_time_to_first_token_seconds")
                    .record(now.duration_since(r.queued.submitted).as_secs_f64());
            }
            let streams = !mine.is_empty() && r.queued.delivery.stream && !r.failed;
            due.push(if streams {
                self.stream_tokens(r, &mine)
            } else {
                Vec::new()
            });
        }
        self.release_chunks(running, due);
    }

    /// Lets the goal plans due after this step look where their samples stand, all requests'
    /// in shared decodes; if that fails, request by request, so that a failure stays with the
    /// request that causes it.
    fn follow_plans(&self, running: &mut [&mut Running]) {
        let bundle = &self.bundle;
        let mut due: Vec<&mut Sequence> = running
            .iter_mut()
            .flat_map(|r| r.sequences.iter_mut())
            .filter(|s| goal_plan::is_due(s))
            .collect();
        if due.is_empty() || guarded("goal plans", || goal_plan::look(bundle, &mut due)).is_ok() {
            return;
        }
        for r in running.iter_mut() {
            let mut due: Vec<&mut Sequence> = r
                .sequences
                .iter_mut()
                .filter(|s| goal_plan::is_due(s))
                .collect();
            if due.is_empty() {
                continue;
            }
            if let Err(e) = guarded("the goal plan", || goal_plan::look(bundle, &mut due)) {
                r.fail(e);
            }
        }
    }

    /// Sends a request's new tokens and advances its motion streams; returns the windowed
    /// decodes (by sample) that they need before their frames can go out.
    fn stream_tokens(&self, r: &mut Running, mine: &[(usize, u32)]) -> Vec<(usize, DueDecode)> {
        let streamed = catch_unwind(AssertUnwindSafe(|| {
            fault::trip(Phase::Stream, [r.seed()]);
            mine.iter()
                .filter_map(|&(sample, id)| self.stream_token(r, sample, id))
                .collect()
        }));
        streamed.unwrap_or_else(|_| {
            r.fail(EngineError::Internal(
                "streaming the motion panicked on this request".into(),
            ));
            Vec::new()
        })
    }

    fn stream_token(&self, r: &mut Running, sample: usize, id: u32) -> Option<(usize, DueDecode)> {
        let template = &self.bundle.template;
        let seq = &r.sequences[sample];
        let ended = seq.is_finished();
        let layout = &template.layout;
        let gait = template.gait_of(id);
        let code = [&layout.robot_motion, &layout.human_motion]
            .into_iter()
            .find_map(|range| range.code(id));
        if gait.is_some() || code.is_some() {
            r.queued
                .sink
                .tokens(sample, gait, code.into_iter().collect());
        }
        match r.streams[sample].as_mut()?.advance(code, ended) {
            Ok(due) => due.map(|due| (sample, due)),
            Err(e) => {
                tracing::warn!(parent: &r.queued.span, task = %seq.task, "streaming decode failed: {e}");
                None
            }
        }
    }

    /// Runs the windowed decodes of all streams of this step in shared VQ-VAE batches, then
    /// sends every request its chunks. If the shared decode fails, each request decodes its
    /// own streams, so that a failure stays with the request that causes it.
    fn release_chunks(&self, running: Vec<&mut Running>, due: Vec<Vec<(usize, DueDecode)>>) {
        if due.iter().all(Vec::is_empty) {
            return;
        }
        let all: Vec<&DueDecode> = due.iter().flatten().map(|(_, d)| d).collect();
        let shared = catch_unwind(AssertUnwindSafe(|| decode_due(&self.bundle, &all)));
        let mut shared = shared.ok().and_then(Result::ok).map(Vec::into_iter);
        for (r, due) in running.into_iter().zip(due) {
            let decoded: Option<Vec<Vec<Tensor>>> = shared
                .as_mut()
                .map(|all| all.by_ref().take(due.len()).collect());
            if due.is_empty() {
                continue;
            }
            let released = catch_unwind(AssertUnwindSafe(|| {
                self.release_streams(r, due, decoded);
            }));
            if released.is_err() {
                r.fail(EngineError::Internal(
                    "streaming the motion panicked on this request".into(),
                ));
            }
        }
    }

    /// Emits one request's chunks from its streams' decodes (decoding them now if `decoded` is
    /// None).
    fn release_streams(
        &self,
        r: &mut Running,
        due: Vec<(usize, DueDecode)>,
        decoded: Option<Vec<Vec<Tensor>>>,
    ) {
        let mut decoded = decoded.map(Vec::into_iter);
        for (sample, due) in due {
            let frames = match decoded.as_mut() {
                Some(all) => all
                    .next()
                    .ok_or_else(|| GenerateError::Invalid("a stream's decode is missing".into())),
                None => decode_due(&self.bundle, &[&due]).map(|mut own| own.remove(0)),
            };
            let Some(stream) = r.streams[sample].as_mut() else {
                continue;
            };
            match frames.and_then(|frames| stream.release(&self.bundle, due, frames)) {
                Ok(Some(chunk)) => {
                    if r.first_chunk.is_none() {
                        let now = Instant::now();
                        r.first_chunk = Some(now);
                        metrics::histogram!("motionglot_time_to_first_chunk_seconds")
                            .record(now.duration_since(r.queued.submitted).as_secs_f64());
                    }
                    r.queued.sink.chunk(sample, chunk)
                }
                Ok(None) => {}
                Err(e) => {
                    let task = r.sequences[sample].task;
                    tracing::warn!(parent: &r.queued.span, task = %task, "streaming decode failed: {e}")
                }
            }
        }
    }

    /// Finishes, cancels and times out requests.
    fn retire(&self, stepper: &mut Stepper<'_>, running: &mut Vec<Running>) {
        let now = Instant::now();
        let mut finished = Vec::new();
        let mut index = 0;
        while index < running.len() {
            let r = &running[index];
            let leave = if r.failed {
                true
            } else if r.queued.sink.is_closed() {
                record_outcome(r.queued.task, "cancelled");
                true
            } else if now.duration_since(r.queued.submitted) > self.config.max_request_time {
                r.queued
                    .sink
                    .failed(EngineError::Timeout(self.config.max_request_time));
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
            let ranked = self.keep_best(stepper, finished);
            self.deliver(ranked);
        }
    }

    /// Narrows the best-of requests among `finished` to their best candidates (see
    /// [`super::rerank`]), ranking all of them in shared forward calls (each on its own if the
    /// shared ranking panicked); a request whose ranking failed is told so and left out.
    fn keep_best(&self, stepper: &mut Stepper<'_>, finished: Vec<Running>) -> Vec<Running> {
        let ranked: Vec<bool> = finished
            .iter()
            .map(|r| r.queued.checked.rerank.is_some())
            .collect();
        if !ranked.contains(&true) {
            return finished;
        }
        let rankings: Vec<Ranking<'_>> = finished
            .iter()
            .filter_map(|r| {
                Some(Ranking {
                    rerank: r.queued.checked.rerank.as_ref()?,
                    candidates: &r.sequences,
                    best_of: r.queued.checked.params.best_of,
                })
            })
            .collect();
        let outcomes: Vec<Result<Vec<usize>, EngineError>> =
            match catch_unwind(AssertUnwindSafe(|| {
                choose_together(&self.bundle, stepper, &rankings)
            })) {
                Ok(all) => all
                    .into_iter()
                    .map(|one| guarded("ranking the candidates", || one))
                    .collect(),
                Err(_) => rankings
                    .iter()
                    .map(|one| {
                        guarded("ranking the candidates", || {
                            choose_together(&self.bundle, stepper, std::slice::from_ref(one))
                                .remove(0)
                        })
                    })
                    .collect(),
            };
        let mut outcomes = outcomes.into_iter();
        finished
            .into_iter()
            .zip(ranked)
            .filter_map(|(mut r, ranked)| {
                if !ranked {
                    return Some(r);
                }
                match outcomes.next()? {
                    Ok(kept) => {
                        r.usage_of_all_candidates = Some(TokenUsage::of(&r.sequences));
                        r.sequences = keep(std::mem::take(&mut r.sequences), &kept);
                        r.streams = keep(std::mem::take(&mut r.streams), &kept);
                        Some(r)
                    }
                    Err(e) => {
                        r.fail(e);
                        None
                    }
                }
            })
            .collect()
    }

    /// Decodes the motions of all requests that finished this step in shared VQ-VAE batches
    /// (request by request if the shared decode fails), then answers each request.
    fn deliver(&self, finished: Vec<Running>) {
        let sequences: Vec<&Sequence> = finished.iter().flat_map(|r| &r.sequences).collect();
        let streamed: Vec<Option<Tensor>> = finished
            .iter()
            .flat_map(|r| r.released_features(&self.bundle))
            .collect();
        let shared = catch_unwind(AssertUnwindSafe(|| {
            fault::trip(Phase::Finish, finished.iter().map(Running::seed));
            decode_finished(&self.bundle, &sequences, &streamed)
        }));
        let mut shared = shared.ok().map(Vec::into_iter);
        let now = Instant::now();
        for r in finished {
            let decoded = match shared.as_mut() {
                Some(all) => Ok(all.by_ref().take(r.sequences.len()).collect()),
                None => {
                    let own: Vec<&Sequence> = r.sequences.iter().collect();
                    let streamed = r.released_features(&self.bundle);
                    catch_unwind(AssertUnwindSafe(|| {
                        fault::trip(Phase::Finish, [r.seed()]);
                        decode_finished(&self.bundle, &own, &streamed)
                    }))
                }
            };
            let stats = stats(&r, now);
            let q = &r.queued;
            let answered = match decoded {
                Ok(decoded) => guarded("building the answer", || {
                    q.sink.finish(
                        &self.bundle,
                        decoded,
                        &r.options,
                        stats.clone(),
                        r.input_codes.clone(),
                    )
                }),
                Err(_) => Err(EngineError::Internal(
                    "decoding the motion panicked on this request".into(),
                )),
            };
            match answered {
                Ok(()) => {
                    metrics::histogram!("motionglot_inference_duration_seconds")
                        .record(now.duration_since(r.admitted).as_secs_f64());
                    metrics::histogram!("motionglot_request_duration_seconds")
                        .record(now.duration_since(q.submitted).as_secs_f64());
                    metrics::counter!("motionglot_generated_tokens_total")
                        .increment(stats.generated_tokens as u64);
                    tracing::info!(parent: &q.span, total_ms = stats.total_ms, generated = stats.generated_tokens, "finished");
                    record_outcome(q.task, "success");
                }
                Err(e) => {
                    tracing::error!(parent: &q.span, "{e}");
                    q.sink.failed(e);
                    record_outcome(q.task, "error");
                }
            }
        }
    }
}

fn stats(r: &Running, now: Instant) -> RequestStats {
    let q = &r.queued;
    let usage = r
        .usage_of_all_candidates
        .unwrap_or_else(|| TokenUsage::of(&r.sequences));
    RequestStats {
        prompt_tokens: usage.prompt_tokens,
        prompt_truncated: q.checked.prompt_truncated,
        replaced_words: q.checked.replaced_words.clone(),
        best_of: q.checked.params.best_of,
        clauses: q.checked.clauses.clone(),
        generated_tokens: usage.generated_tokens,
        queue_ms: ms(r.admitted.duration_since(q.submitted)),
        inference_ms: ms(now.duration_since(r.admitted)),
        total_ms: ms(now.duration_since(q.submitted)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Request {
        id: usize,
        samples: usize,
        last_turn: u64,
    }

    impl TakesTurns for &mut Request {
        fn live_samples(&self) -> usize {
            self.samples
        }

        fn last_turn(&self) -> u64 {
            self.last_turn
        }

        fn set_last_turn(&mut self, turn: u64) {
            self.last_turn = turn;
        }
    }

    fn turn(turns: &mut Turns, requests: &mut [Request], max_samples: usize) -> Vec<usize> {
        let ready: Vec<&mut Request> = requests.iter_mut().collect();
        turns
            .take(ready, max_samples)
            .iter()
            .map(|r| r.id)
            .collect()
    }

    #[test]
    fn a_large_batch_steps_in_turns_that_visit_every_request_once_a_round() {
        let samples = [1, 1, 2, 1, 1, 3];
        let mut requests: Vec<Request> = samples
            .iter()
            .enumerate()
            .map(|(id, &samples)| Request {
                id,
                samples,
                last_turn: 0,
            })
            .collect();
        let mut turns = Turns::default();
        // Up to 3 samples a step: a request of 3 takes a turn alone.
        assert_eq!(turn(&mut turns, &mut requests, 3), [0, 1]);
        assert_eq!(turn(&mut turns, &mut requests, 3), [2, 3]);
        assert_eq!(turn(&mut turns, &mut requests, 3), [4]);
        assert_eq!(turn(&mut turns, &mut requests, 3), [5]);
        assert_eq!(turn(&mut turns, &mut requests, 3), [0, 1]);
        // A request larger than a step still steps, alone.
        assert_eq!(turn(&mut turns, &mut requests[5..], 2), [5]);
        // A request that joins goes before those that stepped.
        requests.push(Request {
            id: 6,
            samples: 1,
            last_turn: 0,
        });
        assert_eq!(turn(&mut turns, &mut requests, 3), [6, 2]);
        // 0: the whole batch every step.
        assert_eq!(turn(&mut turns, &mut requests, 0).len(), 7);
    }

    #[test]
    fn starting_streams_get_their_share_then_the_whole_batch_steps() {
        let ms = Duration::from_millis;
        let mut lane = StartLane::default();
        // Nothing measured yet: the whole batch steps first.
        assert!(!lane.is_due(1.0, 1, 4));
        lane.record(false, ms(10));
        assert!(lane.is_due(1.0, 1, 4));
        lane.record(true, ms(6));
        assert!(lane.is_due(1.0, 1, 4));
        lane.record(true, ms(6));
        // 12 ms of the 10 ms share are spent.
        assert!(!lane.is_due(1.0, 1, 4));
        assert!(lane.is_due(2.0, 1, 4));
        assert!(lane.is_due(f32::INFINITY, 1, 4));
        lane.record(false, ms(10));
        assert!(lane.is_due(1.0, 1, 4));
        // Off, nobody starting, or everybody starting (the whole batch is theirs).
        assert!(!lane.is_due(0.0, 1, 4));
        assert!(!lane.is_due(1.0, 0, 4));
        assert!(!lane.is_due(1.0, 4, 4));
    }
}
