//! The gRPC front end (tonic): unary calls for every task and live robot streaming.
//!
//! `StreamRobotMotion` forwards the engine's decoded frames as velocity chunks of one token
//! (0.2 s) each: clamped to the request's limits (capped by the server's), paced as asked,
//! always closed by a zero-velocity chunk. The engine never waits on a client: a forwarding task
//! sits between them with a bounded channel, and a client that falls too far behind is cut off.

use std::pin::Pin;
use std::time::{Duration, Instant};

use futures_util::Stream;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use super::error::ApiError;
use super::types::{GenerationOptions, GoalPoint, Sampling};
use super::validate::*;
use crate::engine::batcher::{Engine, EngineEvent, Job, RequestStats, Submission};
use crate::engine::generate::{CaptionSample, HumanSample, RobotSample, Sample};
use crate::engine::stepper::FinishReason;
use crate::engine::stream::MotionChunk;
use crate::model::template::{Gait, Task, TaskInput};
use crate::motion::robot::{self, BodyVelocity, Pose2, VelocityLimits};

pub mod pb {
    tonic::include_proto!("motionglot.v1");
}

/// The encoded descriptors of `proto/`, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/motionglot_descriptor.bin"));

impl From<ApiError> for Status {
    fn from(e: ApiError) -> Self {
        let message = e.to_string();
        match e {
            ApiError::MalformedJson(_)
            | ApiError::PayloadTooLarge(_)
            | ApiError::UnsupportedMediaType(_)
            | ApiError::Invalid(_) => Status::invalid_argument(message),
            ApiError::Overloaded(_) => Status::resource_exhausted(message),
            ApiError::Unavailable(_) => Status::unavailable(message),
            ApiError::Timeout(_) => Status::deadline_exceeded(message),
            ApiError::Internal(_) => Status::internal(message),
        }
    }
}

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

pub struct MotionGlotService {
    engine: Engine,
    config: StreamConfig,
}

impl MotionGlotService {
    pub fn new(engine: Engine, config: StreamConfig) -> Self {
        Self { engine, config }
    }
}

fn options(o: Option<pb::GenerationOptions>) -> GenerationOptions {
    let o = o.unwrap_or_default();
    GenerationOptions {
        n: o.n.map(|n| n as usize),
        seed: o.seed,
        max_tokens: o.max_tokens.map(|n| n as usize),
        min_tokens: o.min_tokens.map(|n| n as usize),
        sampling: Sampling {
            temperature: o.temperature,
            top_k: o.top_k.map(|k| k as usize),
            top_p: o.top_p,
            greedy: o.greedy,
        },
    }
}

fn gait_of(g: i32) -> Result<Option<Gait>, Status> {
    match pb::Gait::try_from(g) {
        Ok(pb::Gait::Unspecified) => Ok(None),
        Ok(pb::Gait::Trot) => Ok(Some(Gait::Trot)),
        Ok(pb::Gait::Gallop) => Ok(Some(Gait::Gallop)),
        Err(_) => Err(Status::invalid_argument(format!("unknown gait {g}"))),
    }
}

fn gait_pb(g: Option<Gait>) -> i32 {
    match g {
        None => pb::Gait::Unspecified as i32,
        Some(Gait::Trot) => pb::Gait::Trot as i32,
        Some(Gait::Gallop) => pb::Gait::Gallop as i32,
    }
}

fn finish_pb(f: FinishReason) -> i32 {
    match f {
        FinishReason::EndToken => pb::FinishReason::EndToken as i32,
        FinishReason::Length => pb::FinishReason::Length as i32,
    }
}

fn velocity_pb(v: &[f32; 3]) -> pb::Velocity {
    pb::Velocity {
        v_forward: v[0],
        v_left: v[1],
        yaw_rate: v[2],
    }
}

fn pose_pb(p: Pose2) -> pb::Pose2D {
    pb::Pose2D {
        x: p.x,
        y: p.y,
        heading: p.heading,
    }
}

fn stats_pb(s: &RequestStats) -> pb::Stats {
    pb::Stats {
        prompt_tokens: s.prompt_tokens as u32,
        generated_tokens: s.generated_tokens as u32,
        queue_ms: s.queue_ms,
        inference_ms: s.inference_ms,
        total_ms: s.total_ms,
    }
}

fn robot_sample_pb(s: RobotSample) -> pb::RobotSample {
    pb::RobotSample {
        gait: gait_pb(s.gait),
        tokens: s.tokens,
        finish_reason: finish_pb(s.finish_reason),
        fps: s.fps,
        duration_s: s.duration_s,
        velocities: s.velocities.iter().map(velocity_pb).collect(),
        path: s
            .path
            .iter()
            .map(|p| pose_pb(Pose2::new(p[0], p[1], p[2])))
            .collect(),
        end_pose: Some(pose_pb(s.end_pose)),
        goal: s.goal.map(|g| pb::GoalOutcome {
            cell: g.cell,
            end_cell: g.end_cell,
            reached: g.reached,
        }),
    }
}

fn human_sample_pb(s: HumanSample) -> pb::HumanSample {
    pb::HumanSample {
        tokens: s.tokens,
        finish_reason: finish_pb(s.finish_reason),
        fps: s.fps,
        duration_s: s.duration_s,
        frames: s
            .joints
            .iter()
            .map(|pose| pb::HumanFrame {
                joints: pose
                    .iter()
                    .map(|j| pb::Joint {
                        x: j[0],
                        y: j[1],
                        z: j[2],
                    })
                    .collect(),
            })
            .collect(),
        features: s
            .features
            .map(|f| f.into_iter().flatten().collect())
            .unwrap_or_default(),
    }
}

fn caption_pb(s: CaptionSample) -> pb::CaptionSample {
    pb::CaptionSample {
        text: s.text,
        finish_reason: finish_pb(s.finish_reason),
    }
}

impl MotionGlotService {
    async fn run(
        &self,
        request: crate::engine::generate::GenerationRequest,
        include_features: bool,
    ) -> Result<Finished, Status> {
        let task = request.task;
        let seed = request.seed;
        let submission = submit(
            &self.engine,
            task,
            Job {
                request,
                stream: false,
                include_features,
            },
        )?;
        Ok(wait(submission, seed).await?)
    }

    async fn robot(
        &self,
        request: crate::engine::generate::GenerationRequest,
    ) -> Result<Response<pb::RobotMotionResponse>, Status> {
        let task = request.task;
        let f = self.run(request, false).await?;
        Ok(Response::new(pb::RobotMotionResponse {
            id: f.id,
            task: task.name().into(),
            seed: f.seed,
            stats: Some(stats_pb(&f.stats)),
            samples: samples_of(f.samples, |s| match s {
                Sample::Robot(r) => Some(robot_sample_pb(r)),
                _ => None,
            })?,
        }))
    }

    async fn human(
        &self,
        request: crate::engine::generate::GenerationRequest,
        include_features: bool,
    ) -> Result<Response<pb::HumanMotionResponse>, Status> {
        let task = request.task;
        let f = self.run(request, include_features).await?;
        Ok(Response::new(pb::HumanMotionResponse {
            id: f.id,
            task: task.name().into(),
            seed: f.seed,
            stats: Some(stats_pb(&f.stats)),
            samples: samples_of(f.samples, |s| match s {
                Sample::Human(h) => Some(human_sample_pb(h)),
                _ => None,
            })?,
        }))
    }

    async fn caption(
        &self,
        task: Task,
        motion: crate::engine::generate::MotionInput,
        o: Option<pb::GenerationOptions>,
    ) -> Result<Response<pb::CaptionResponse>, Status> {
        let input = encode_motion(&self.engine, motion).await?;
        let input_tokens = match &input {
            TaskInput::HumanCodes(c) | TaskInput::RobotCodes(c) => c.clone(),
            _ => Vec::new(),
        };
        let request = request(task, input, None, &options(o))?;
        let f = self.run(request, false).await?;
        Ok(Response::new(pb::CaptionResponse {
            id: f.id,
            task: task.name().into(),
            seed: f.seed,
            input_tokens,
            stats: Some(stats_pb(&f.stats)),
            samples: samples_of(f.samples, |s| match s {
                Sample::Caption(c) => Some(caption_pb(c)),
                _ => None,
            })?,
        }))
    }

    fn goal_input(
        &self,
        goal: Option<pb::GoalPoint>,
        cell: Option<u32>,
    ) -> Result<TaskInput, Status> {
        let grid = self.engine.bundle().config.goal_grid;
        let point = goal.map(|g| GoalPoint { x: g.x, y: g.y });
        Ok(TaskInput::GoalCell(goal_cell(&grid, point, cell)?))
    }

    /// The request's limits, each capped by the server's (0 = the server's).
    fn limits(&self, requested: Option<pb::VelocityLimits>) -> Result<VelocityLimits, Status> {
        let server = self.config.limits;
        let Some(r) = requested else {
            return Ok(server);
        };
        let pick = |name: &str, asked: f32, cap: f32| -> Result<f32, Status> {
            if !asked.is_finite() || asked < 0.0 {
                return Err(Status::invalid_argument(format!(
                    "limits.{name} must be a finite number >= 0, got {asked}"
                )));
            }
            Ok(if asked == 0.0 { cap } else { asked.min(cap) })
        };
        Ok(VelocityLimits {
            forward_max: pick("forward_max", r.forward_max, server.forward_max)?,
            backward_max: pick("backward_max", r.backward_max, server.backward_max)?,
            lateral_max: pick("lateral_max", r.lateral_max, server.lateral_max)?,
            yaw_rate_max: pick("yaw_rate_max", r.yaw_rate_max, server.yaw_rate_max)?,
        })
    }
}

type ChunkStream = Pin<Box<dyn Stream<Item = Result<pb::VelocityChunk, Status>> + Send>>;

#[tonic::async_trait]
impl pb::motion_glot_server::MotionGlot for MotionGlotService {
    async fn generate_robot_motion(
        &self,
        req: Request<pb::RobotMotionRequest>,
    ) -> Result<Response<pb::RobotMotionResponse>, Status> {
        let r = req.into_inner();
        let text = check_text("text", &r.text)?;
        let request = request(
            Task::Robot,
            TaskInput::Text(text),
            gait_of(r.gait)?,
            &options(r.options),
        )?;
        self.robot(request).await
    }

    async fn reach_goal(
        &self,
        req: Request<pb::RobotGoalRequest>,
    ) -> Result<Response<pb::RobotMotionResponse>, Status> {
        let r = req.into_inner();
        let input = match r.target {
            Some(pb::robot_goal_request::Target::Goal(g)) => self.goal_input(Some(g), None)?,
            Some(pb::robot_goal_request::Target::Cell(c)) => self.goal_input(None, Some(c))?,
            None => return Err(Status::invalid_argument("give a goal or a cell")),
        };
        let request = request(Task::Goal, input, None, &options(r.options))?;
        self.robot(request).await
    }

    async fn generate_human_motion(
        &self,
        req: Request<pb::HumanMotionRequest>,
    ) -> Result<Response<pb::HumanMotionResponse>, Status> {
        let r = req.into_inner();
        let text = check_text("text", &r.text)?;
        let request = request(
            Task::Human,
            TaskInput::Text(text),
            None,
            &options(r.options),
        )?;
        self.human(request, r.include_features).await
    }

    async fn answer_question(
        &self,
        req: Request<pb::HumanAnswerRequest>,
    ) -> Result<Response<pb::HumanMotionResponse>, Status> {
        let r = req.into_inner();
        let question = check_text("question", &r.question)?;
        let request = request(
            Task::Answer,
            TaskInput::Text(question),
            None,
            &options(r.options),
        )?;
        self.human(request, r.include_features).await
    }

    async fn caption_human_motion(
        &self,
        req: Request<pb::HumanCaptionRequest>,
    ) -> Result<Response<pb::CaptionResponse>, Status> {
        use pb::human_caption_request::Motion;
        let r = req.into_inner();
        let motion = match r.motion {
            Some(Motion::Joints(frames)) => {
                let joints = frames
                    .frames
                    .into_iter()
                    .map(|f| f.joints.into_iter().map(|j| [j.x, j.y, j.z]).collect())
                    .collect();
                human_motion_input(Some(joints), None, None)?
            }
            Some(Motion::Features(f)) => {
                let width = crate::motion::human::FEATURE_DIM;
                if f.values.len() % width != 0 {
                    return Err(Status::invalid_argument(format!(
                        "features has {} values, not a multiple of {width}",
                        f.values.len()
                    )));
                }
                human_motion_input(
                    None,
                    Some(f.values.chunks(width).map(<[f32]>::to_vec).collect()),
                    None,
                )?
            }
            Some(Motion::Tokens(t)) => human_motion_input(None, None, Some(t.tokens))?,
            None => return Err(Status::invalid_argument("give joints, features or tokens")),
        };
        self.caption(Task::CaptionHuman, motion, r.options).await
    }

    async fn caption_robot_motion(
        &self,
        req: Request<pb::RobotCaptionRequest>,
    ) -> Result<Response<pb::CaptionResponse>, Status> {
        use pb::robot_caption_request::Motion;
        let r = req.into_inner();
        let motion = match r.motion {
            Some(Motion::Velocities(v)) => robot_motion_input(
                Some(
                    v.frames
                        .iter()
                        .map(|f| [f.v_forward, f.v_left, f.yaw_rate])
                        .collect(),
                ),
                None,
            )?,
            Some(Motion::Tokens(t)) => robot_motion_input(None, Some(t.tokens))?,
            None => return Err(Status::invalid_argument("give velocities or tokens")),
        };
        self.caption(Task::CaptionRobot, motion, r.options).await
    }

    type StreamRobotMotionStream = ChunkStream;

    async fn stream_robot_motion(
        &self,
        req: Request<pb::StreamRobotMotionRequest>,
    ) -> Result<Response<ChunkStream>, Status> {
        let deadline = grpc_timeout(req.metadata()).map_or(self.config.max_duration, |d| {
            d.min(self.config.max_duration)
        });
        let r = req.into_inner();
        use pb::stream_robot_motion_request::Command;
        let mut o = options(r.options);
        if o.n.is_some_and(|n| n != 1) {
            return Err(Status::invalid_argument(
                "a stream carries one motion: n must be 1",
            ));
        }
        o.n = Some(1);
        let gait = gait_of(r.gait)?;
        let (task, input) = match r.command {
            Some(Command::Text(text)) => (Task::Robot, TaskInput::Text(check_text("text", &text)?)),
            Some(Command::Goal(g)) => (Task::Goal, self.goal_input(Some(g), None)?),
            Some(Command::Cell(c)) => (Task::Goal, self.goal_input(None, Some(c))?),
            None => return Err(Status::invalid_argument("give text, goal or cell")),
        };
        if gait.is_some() && task == Task::Goal {
            return Err(Status::invalid_argument(
                "a gait can only be forced for text commands",
            ));
        }
        let limits = self.limits(r.limits)?;
        let pacing = pb::Pacing::try_from(r.pacing)
            .map_err(|_| Status::invalid_argument(format!("unknown pacing {}", r.pacing)))?;
        let request = request(task, input, gait, &o)?;
        let seed = request.seed;
        let submission = submit(
            &self.engine,
            task,
            Job {
                request,
                stream: true,
                include_features: false,
            },
        )?;
        let (tx, rx) = mpsc::channel(self.config.max_lag_chunks + 2);
        let forwarder = Forwarder {
            submission,
            tx,
            limits,
            realtime: pacing == pb::Pacing::Realtime,
            config: self.config.clone(),
            fps: self.engine.bundle().config.motion.fps,
            frames_per_chunk: self.engine.bundle().config.motion.frames_per_token,
            seed,
            deadline,
        };
        tokio::spawn(forwarder.run());
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

/// Parses the `grpc-timeout` header (`<digits><H|M|S|m|u|n>`).
fn grpc_timeout(metadata: &tonic::metadata::MetadataMap) -> Option<Duration> {
    let value = metadata.get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = value.split_at(value.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// Why a stream stopped early.
enum Stop {
    /// The client went away: nothing more can be sent.
    ClientGone,
    /// The stream ends with a zero chunk and this status.
    Error(Status),
}

struct Forwarder {
    submission: Submission,
    tx: mpsc::Sender<Result<pb::VelocityChunk, Status>>,
    limits: VelocityLimits,
    realtime: bool,
    config: StreamConfig,
    fps: f32,
    frames_per_chunk: usize,
    seed: u64,
    deadline: Duration,
}

/// What has been sent so far.
#[derive(Default)]
struct Progress {
    sequence: u64,
    frames: usize,
    pose: Pose2,
    gait: Option<Gait>,
    pending: Vec<[f32; 3]>,
    first_release: Option<Instant>,
}

impl Forwarder {
    async fn run(mut self) {
        let started = Instant::now();
        let mut progress = Progress::default();
        let outcome = self.forward(&mut progress, started).await;
        match outcome {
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
        let deadline = tokio::time::Instant::from_std(started + self.deadline);
        loop {
            let event = tokio::select! {
                event = self.submission.events.recv() => event,
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(Stop::Error(Status::deadline_exceeded(format!("the stream did not finish within {:?}", self.deadline))));
                }
                _ = self.tx.closed() => return Err(Stop::ClientGone),
            };
            match event {
                Some(EngineEvent::Tokens { gait: Some(g), .. }) => progress.gait = Some(g),
                Some(EngineEvent::Chunk {
                    chunk: MotionChunk::Robot { velocities, .. },
                    ..
                }) => {
                    progress.pending.extend(velocities);
                    while progress.pending.len() >= self.frames_per_chunk {
                        let frames: Vec<[f32; 3]> =
                            progress.pending.drain(..self.frames_per_chunk).collect();
                        self.release(progress, frames, deadline).await?;
                    }
                }
                Some(EngineEvent::Finished { .. }) => {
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

    /// Clamps, integrates, paces and sends one chunk.
    async fn release(
        &mut self,
        progress: &mut Progress,
        frames: Vec<[f32; 3]>,
        deadline: tokio::time::Instant,
    ) -> Result<(), Stop> {
        if self.realtime {
            let first = *progress.first_release.get_or_insert_with(Instant::now);
            let period = Duration::from_secs_f32(self.frames_per_chunk as f32 / self.fps);
            let due = (first + period * progress.sequence as u32)
                .checked_sub(self.config.realtime_lead)
                .unwrap_or(first);
            let due = tokio::time::Instant::from_std(due);
            tokio::select! {
                _ = tokio::time::sleep_until(due.min(deadline)) => {}
                _ = self.tx.closed() => return Err(Stop::ClientGone),
            }
        }
        let mut clamped_any = false;
        let commands: Vec<BodyVelocity> = frames
            .iter()
            .map(|&[f, l, y]| {
                let (v, clamped) = self.limits.clamp(BodyVelocity::new(f, l, y));
                clamped_any |= clamped;
                v
            })
            .collect();
        robot::integrate_from(&mut progress.pose, &commands, self.fps)
            .map_err(|e| Stop::Error(Status::internal(e.to_string())))?;
        let chunk = self.chunk(
            progress,
            commands
                .iter()
                .map(|v| velocity_pb(&v.to_array()))
                .collect(),
            clamped_any,
            false,
        );
        progress.frames += commands.len();
        progress.sequence += 1;
        self.wait_for_client().await?;
        self.tx.try_send(Ok(chunk)).map_err(|_| Stop::ClientGone)
    }

    /// A burst of chunks (a decode releases several) is normal; a client that still holds
    /// `max_lag_chunks` unread chunks after one chunk period has fallen behind.
    async fn wait_for_client(&self) -> Result<(), Stop> {
        let grace = Duration::from_secs_f32(self.frames_per_chunk as f32 / self.fps);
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
    ) -> pb::VelocityChunk {
        pb::VelocityChunk {
            sequence: progress.sequence,
            start_time_s: progress.frames as f64 / f64::from(self.fps),
            frame_period_s: 1.0 / self.fps,
            frames,
            gait: gait_pb(progress.gait),
            pose: Some(pose_pb(progress.pose)),
            clamped,
            r#final: last,
            seed: self.seed,
        }
    }

    /// The closing zero-velocity chunk (one frame); uses the slots kept free for it.
    fn send_final(&mut self, progress: &mut Progress) -> Result<(), Stop> {
        let zero = pb::Velocity {
            v_forward: 0.0,
            v_left: 0.0,
            yaw_rate: 0.0,
        };
        let chunk = self.chunk(progress, vec![zero], false, true);
        progress.sequence += 1;
        self.tx.try_send(Ok(chunk)).map_err(|_| Stop::ClientGone)
    }
}
