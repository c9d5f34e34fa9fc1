//! The gRPC codec (tonic): unary calls for every task over the task front-end, and live robot
//! streaming ([`stream`]).

mod convert;
mod stream;

use std::time::Duration;

use tonic::{Request, Response, Status};

use motionglot_core::engine::batcher::Delivery;
use motionglot_core::engine::request::{Goal, TaskRequest};
use motionglot_core::motion::robot::VelocityLimits;

use crate::frontend::{ClientOptions, Frontend};
use convert::{gait_of, goal};
pub use stream::StreamConfig;

pub mod pb {
    tonic::include_proto!("motionglot.v1");
}

/// The encoded descriptors of `proto/`, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/motionglot_descriptor.bin"));

pub struct MotionGlotService {
    frontend: Frontend,
    config: StreamConfig,
}

impl MotionGlotService {
    pub fn new(frontend: Frontend, config: StreamConfig) -> Self {
        Self { frontend, config }
    }

    /// Runs a unary request and answers with its response message.
    async fn unary<T, M>(
        &self,
        request: TaskRequest<T>,
        delivery: Delivery,
    ) -> Result<Response<M>, Status>
    where
        T: motionglot_core::engine::output::TaskOutput,
        M: From<crate::frontend::Finished<T>>,
    {
        let finished = self.frontend.run(request, delivery).await?;
        Ok(Response::new(finished.into()))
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

fn with_features(include_features: bool) -> Delivery {
    Delivery {
        include_features,
        ..Delivery::default()
    }
}

#[tonic::async_trait]
impl pb::motion_glot_service_server::MotionGlotService for MotionGlotService {
    async fn generate_robot_motion(
        &self,
        req: Request<pb::GenerateRobotMotionRequest>,
    ) -> Result<Response<pb::GenerateRobotMotionResponse>, Status> {
        let r = req.into_inner();
        let params = ClientOptions::from(r.options).params();
        let request = TaskRequest::robot(r.text, gait_of(r.gait)?, params);
        self.unary(request, Delivery::default()).await
    }

    async fn reach_goal(
        &self,
        req: Request<pb::ReachGoalRequest>,
    ) -> Result<Response<pb::ReachGoalResponse>, Status> {
        use pb::reach_goal_request::Target;
        let r = req.into_inner();
        let target = match r.target {
            Some(Target::Goal(g)) => goal(g),
            Some(Target::Cell(c)) => Goal::Cell(c),
            None => return Err(Status::invalid_argument("give a goal or a cell")),
        };
        let request = TaskRequest::goal(target, ClientOptions::from(r.options).params())
            .replanning_every(r.replan_tokens.map(|n| n as usize));
        self.unary(request, Delivery::default()).await
    }

    async fn generate_human_motion(
        &self,
        req: Request<pb::GenerateHumanMotionRequest>,
    ) -> Result<Response<pb::GenerateHumanMotionResponse>, Status> {
        let r = req.into_inner();
        let request = TaskRequest::human(r.text, ClientOptions::from(r.options).params());
        self.unary(request, with_features(r.include_features)).await
    }

    async fn answer_question(
        &self,
        req: Request<pb::AnswerQuestionRequest>,
    ) -> Result<Response<pb::AnswerQuestionResponse>, Status> {
        let r = req.into_inner();
        let request = TaskRequest::answer(r.question, ClientOptions::from(r.options).params());
        self.unary(request, with_features(r.include_features)).await
    }

    async fn caption_human_motion(
        &self,
        req: Request<pb::CaptionHumanMotionRequest>,
    ) -> Result<Response<pb::CaptionHumanMotionResponse>, Status> {
        let r = req.into_inner();
        let motion = convert::human_motion(r.motion)?;
        let request = TaskRequest::caption(motion, ClientOptions::from(r.options).params());
        self.unary(request, Delivery::default()).await
    }

    async fn caption_robot_motion(
        &self,
        req: Request<pb::CaptionRobotMotionRequest>,
    ) -> Result<Response<pb::CaptionRobotMotionResponse>, Status> {
        let r = req.into_inner();
        let motion = convert::robot_motion(r.motion)?;
        let request = TaskRequest::caption(motion, ClientOptions::from(r.options).params());
        self.unary(request, Delivery::default()).await
    }

    type StreamRobotMotionStream = stream::ChunkStream;

    async fn stream_robot_motion(
        &self,
        req: Request<pb::StreamRobotMotionRequest>,
    ) -> Result<Response<stream::ChunkStream>, Status> {
        use pb::stream_robot_motion_request::Command;
        let deadline = grpc_timeout(req.metadata()).map_or(self.config.max_duration, |d| {
            d.min(self.config.max_duration)
        });
        let r = req.into_inner();
        let mut options = ClientOptions::from(r.options);
        if options.n.is_some_and(|n| n != 1) {
            return Err(Status::invalid_argument(
                "a stream carries one motion: n must be 1",
            ));
        }
        options.n = Some(1);
        let gait = gait_of(r.gait)?;
        let params = options.params();
        let replan = r.replan_tokens.map(|n| n as usize);
        let request = match r.command {
            Some(Command::Text(_)) if replan.is_some() => {
                return Err(Status::invalid_argument(
                    "replan_tokens is for goal commands only",
                ))
            }
            Some(Command::Text(text)) => TaskRequest::robot(text, gait, params),
            Some(_) if gait.is_some() => {
                return Err(Status::invalid_argument(
                    "a gait can only be forced for text commands",
                ))
            }
            Some(Command::Goal(g)) => TaskRequest::goal(goal(g), params).replanning_every(replan),
            Some(Command::Cell(c)) => {
                TaskRequest::goal(Goal::Cell(c), params).replanning_every(replan)
            }
            None => return Err(Status::invalid_argument("give text, goal or cell")),
        };
        let pacing = pb::Pacing::try_from(r.pacing)
            .map_err(|_| Status::invalid_argument(format!("unknown pacing {}", r.pacing)))?;
        let delivery = Delivery {
            stream: true,
            limits: Some(self.limits(r.limits)?),
            include_features: false,
        };
        let submission = self.frontend.submit(request, delivery)?;
        let motion = &self.frontend.bundle().config.motion;
        let chunks = stream::Forwarder::start(
            submission,
            self.config.clone(),
            stream::Timing {
                realtime: pacing == pb::Pacing::Realtime,
                fps: motion.fps,
                frames_per_chunk: motion.frames_per_token,
                deadline,
            },
        );
        Ok(Response::new(chunks))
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
