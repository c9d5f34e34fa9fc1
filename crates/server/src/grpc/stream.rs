//! `StreamRobotMotion`: the engine's decoded frames (already clamped to the request's limits
//! and integrated) regrouped into chunks of one token (0.2 s), paced as asked, always closed by
//! a zero-velocity chunk. The engine never waits on a client: a forwarding task sits between
//! them with a bounded channel, and a client that falls too far behind is cut off.

use std::pin::Pin;
use std::time::{Duration, Instant};

use futures_util::Stream;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Status;

use motionglot_core::engine::batcher::{EngineEvent, Submission};
use motionglot_core::engine::output::RobotSample;
use motionglot_core::engine::stream::MotionChunk;
use motionglot_core::model::template::Gait;
use motionglot_core::motion::robot::{BodyVelocity, Pose2, VelocityLimits};

use super::convert::{gait_pb, pose_pb, velocity_pb};
use super::pb;
use crate::error::ApiError;

pub type ChunkStream =
    Pin<Box<dyn Stream<Item = Result<pb::StreamRobotMotionResponse, Status>> + Send>>;

/// How robot streams are served.
#[derive(Debug, Clone)]
pub struct StreamConfig {
    /// The server's velocity limits; requests may only lower them.
    pub limits: VelocityLimits,
    /// Realtime pacing releases chunk k at k x 0.2 s minus this lead.
    pub realtime_lead: Duration,
    /// A client more than this many chunks behind is cut off with RESOURCE_EXHAUSTED.
    pub max_lag_chunks: usize,
    /// Longest stream, whatever the client's deadline.
    pub max_duration: Duration,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            limits: VelocityLimits::default(),
            realtime_lead: Duration::from_millis(100),
            max_lag_chunks: 25,
            max_duration: Duration::from_secs(120),
        }
    }
}

/// The pace and shape of one stream.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    pub realtime: bool,
    pub fps: f32,
    pub frames_per_chunk: usize,
    pub deadline: Duration,
}

/// Why a stream stopped early.
enum Stop {
    /// The client went away: nothing more can be sent.
    ClientGone,
    /// The stream ends with a zero chunk and this status.
    Error(Status),
}

/// One decoded frame waiting to be sent.
struct Frame {
    velocity: BodyVelocity,
    pose: Pose2,
    clamped: bool,
}

pub struct Forwarder {
    submission: Submission<RobotSample>,
    tx: mpsc::Sender<Result<pb::StreamRobotMotionResponse, Status>>,
    config: StreamConfig,
    timing: Timing,
}

/// What has been sent so far.
#[derive(Default)]
struct Progress {
    sequence: u64,
    frames: usize,
    pose: Pose2,
    gait: Option<Gait>,
    pending: Vec<Frame>,
    first_release: Option<Instant>,
}

impl Forwarder {
    /// Spawns the forwarding task and returns the stream the client reads.
    pub fn start(
        submission: Submission<RobotSample>,
        config: StreamConfig,
        timing: Timing,
    ) -> ChunkStream {
        // Two slots beyond the lag limit: the closing chunk and a status always fit.
        let (tx, rx) = mpsc::channel(config.max_lag_chunks + 2);
        let forwarder = Forwarder {
            submission,
            tx,
            config,
            timing,
        };
        tokio::spawn(forwarder.run());
        Box::pin(ReceiverStream::new(rx))
    }

    async fn run(mut self) {
        let started = Instant::now();
        let mut progress = Progress::default();
        match self.forward(&mut progress, started).await {
            Ok(()) => {
                let _ = self.send_final(&mut progress);
            }
            Err(Stop::Error(status)) => {
                let _ = self.send_final(&mut progress);
                let _ = self.tx.try_send(Err(status));
            }
            Err(Stop::ClientGone) => {}
        }
        // Dropping the submission cancels the request in the engine, if it still runs.
    }

    async fn forward(&mut self, progress: &mut Progress, started: Instant) -> Result<(), Stop> {
        let deadline = tokio::time::Instant::from_std(started + self.timing.deadline);
        let per_chunk = self.timing.frames_per_chunk;
        loop {
            let event = tokio::select! {
                event = self.submission.events.recv() => event,
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(Stop::Error(Status::deadline_exceeded(format!("the stream did not finish within {:?}", self.timing.deadline))));
                }
                _ = self.tx.closed() => return Err(Stop::ClientGone),
            };
            match event {
                Some(EngineEvent::Tokens { gait: Some(g), .. }) => progress.gait = Some(g),
                Some(EngineEvent::Chunk {
                    chunk:
                        MotionChunk::Robot {
                            velocities,
                            path,
                            clamped,
                            ..
                        },
                    ..
                }) => {
                    progress
                        .pending
                        .extend(velocities.into_iter().zip(path).zip(clamped).map(
                            |((velocity, pose), clamped)| Frame {
                                velocity,
                                pose,
                                clamped,
                            },
                        ));
                    while progress.pending.len() >= per_chunk {
                        let frames: Vec<Frame> = progress.pending.drain(..per_chunk).collect();
                        self.release(progress, frames, deadline).await?;
                    }
                }
                Some(EngineEvent::Finished(_)) => {
                    let rest = std::mem::take(&mut progress.pending);
                    if !rest.is_empty() {
                        self.release(progress, rest, deadline).await?;
                    }
                    return Ok(());
                }
                Some(EngineEvent::Failed(e)) => return Err(Stop::Error(ApiError::from(e).into())),
                Some(_) => {}
                None => {
                    return Err(Stop::Error(Status::internal(
                        "the engine dropped the stream",
                    )))
                }
            }
        }
    }

    /// Paces and sends one chunk.
    async fn release(
        &mut self,
        progress: &mut Progress,
        frames: Vec<Frame>,
        deadline: tokio::time::Instant,
    ) -> Result<(), Stop> {
        if self.timing.realtime {
            let first = *progress.first_release.get_or_insert_with(Instant::now);
            let due = (first + self.chunk_period() * progress.sequence as u32)
                .checked_sub(self.config.realtime_lead)
                .unwrap_or(first);
            let due = tokio::time::Instant::from_std(due);
            tokio::select! {
                _ = tokio::time::sleep_until(due.min(deadline)) => {}
                _ = self.tx.closed() => return Err(Stop::ClientGone),
            }
        }
        if let Some(last) = frames.last() {
            progress.pose = last.pose;
        }
        let clamped = frames.iter().any(|f| f.clamped);
        let chunk = self.chunk(
            progress,
            frames.iter().map(|f| velocity_pb(f.velocity)).collect(),
            clamped,
            false,
        );
        progress.frames += frames.len();
        progress.sequence += 1;
        self.wait_for_client().await?;
        self.tx.try_send(Ok(chunk)).map_err(|_| Stop::ClientGone)
    }

    fn chunk_period(&self) -> Duration {
        Duration::from_secs_f32(self.timing.frames_per_chunk as f32 / self.timing.fps)
    }

    /// A burst of chunks (a decode releases several) is normal; a client that still holds
    /// `max_lag_chunks` unread chunks after one chunk period has fallen behind.
    async fn wait_for_client(&self) -> Result<(), Stop> {
        let grace = self.chunk_period();
        let started = Instant::now();
        while self.tx.max_capacity() - self.tx.capacity() >= self.config.max_lag_chunks {
            if self.tx.is_closed() {
                return Err(Stop::ClientGone);
            }
            if started.elapsed() > grace {
                return Err(Stop::Error(Status::resource_exhausted(format!(
                    "the client fell more than {} chunks behind; stopping rather than sending stale commands",
                    self.config.max_lag_chunks
                ))));
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        Ok(())
    }

    fn chunk(
        &self,
        progress: &Progress,
        frames: Vec<pb::Velocity>,
        clamped: bool,
        last: bool,
    ) -> pb::StreamRobotMotionResponse {
        let fps = self.timing.fps;
        pb::StreamRobotMotionResponse {
            sequence: progress.sequence,
            start_time_s: progress.frames as f64 / f64::from(fps),
            frame_period_s: 1.0 / fps,
            frames,
            gait: gait_pb(progress.gait),
            pose: Some(pose_pb(progress.pose)),
            clamped,
            r#final: last,
            seed: self.submission.seed,
        }
    }

    /// The closing zero-velocity chunk (one frame); uses the slots kept free for it.
    fn send_final(&mut self, progress: &mut Progress) -> Result<(), Stop> {
        let chunk = self.chunk(progress, vec![velocity_pb(BodyVelocity::ZERO)], false, true);
        progress.sequence += 1;
        self.tx.try_send(Ok(chunk)).map_err(|_| Stop::ClientGone)
    }
}
