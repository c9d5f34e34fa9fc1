//! Protobuf messages to domain requests and engine results to protobuf messages.

use tonic::Status;

use motionglot_core::engine::batcher::Report;
use motionglot_core::engine::output::{CaptionSample, HumanSample, RobotSample};
use motionglot_core::engine::request::{Goal, MotionInput};
use motionglot_core::engine::stepper::FinishReason;
use motionglot_core::model::template::Gait;
use motionglot_core::motion::human::{Pose, FEATURE_DIM};
use motionglot_core::motion::robot::{BodyVelocity, Pose2};

use super::pb;
use crate::frontend::{ClientOptions, Finished};

impl From<Option<pb::GenerationOptions>> for ClientOptions {
    fn from(o: Option<pb::GenerationOptions>) -> Self {
        let o = o.unwrap_or_default();
        ClientOptions {
            n: o.n.map(|n| n as usize),
            seed: o.seed,
            max_tokens: o.max_tokens.map(|n| n as usize),
            min_tokens: o.min_tokens.map(|n| n as usize),
            temperature: o.temperature,
            top_k: o.top_k.map(|k| k as usize),
            top_p: o.top_p,
            greedy: o.greedy,
        }
    }
}

pub fn gait_of(g: i32) -> Result<Option<Gait>, Status> {
    match pb::Gait::try_from(g) {
        Ok(pb::Gait::Unspecified) => Ok(None),
        Ok(pb::Gait::Trot) => Ok(Some(Gait::Trot)),
        Ok(pb::Gait::Gallop) => Ok(Some(Gait::Gallop)),
        Err(_) => Err(Status::invalid_argument(format!("unknown gait {g}"))),
    }
}

pub fn gait_pb(g: Option<Gait>) -> i32 {
    match g {
        None => pb::Gait::Unspecified as i32,
        Some(Gait::Trot) => pb::Gait::Trot as i32,
        Some(Gait::Gallop) => pb::Gait::Gallop as i32,
    }
}

pub fn goal(point: pb::GoalPoint) -> Goal {
    Goal::Point {
        x: point.x,
        y: point.y,
    }
}

fn finish_pb(f: FinishReason) -> i32 {
    match f {
        FinishReason::EndToken => pb::FinishReason::EndToken as i32,
        FinishReason::Length => pb::FinishReason::Length as i32,
    }
}

pub fn velocity_pb(v: BodyVelocity) -> pb::Velocity {
    pb::Velocity {
        v_forward: v.forward,
        v_left: v.left,
        yaw_rate: v.yaw_rate,
    }
}

pub fn pose_pb(p: Pose2) -> pb::Pose2D {
    pb::Pose2D {
        x: p.x,
        y: p.y,
        heading: p.heading,
    }
}

fn stats_pb<T>(r: &Report<T>) -> pb::Stats {
    let s = r.stats;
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
        velocities: s.velocities.into_iter().map(velocity_pb).collect(),
        path: s.path.into_iter().map(pose_pb).collect(),
        end_pose: Some(pose_pb(s.end_pose)),
        goal: s.goal.map(|g| pb::GoalOutcome {
            cell: g.cell,
            end_cell: g.end_cell,
            reached: g.reached,
        }),
    }
}

fn human_frame_pb(pose: &Pose) -> pb::HumanFrame {
    pb::HumanFrame {
        joints: pose
            .iter()
            .map(|j| pb::Joint {
                x: j[0],
                y: j[1],
                z: j[2],
            })
            .collect(),
    }
}

fn human_sample_pb(s: HumanSample) -> pb::HumanSample {
    pb::HumanSample {
        tokens: s.tokens,
        finish_reason: finish_pb(s.finish_reason),
        fps: s.fps,
        duration_s: s.duration_s,
        frames: s.joints.iter().map(human_frame_pb).collect(),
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

/// Fills a response message of the shape every unary RPC of a task family shares.
macro_rules! responses {
    ($($sample:ty => $convert:ident: $($message:ident),+;)+) => {$($(
        impl From<Finished<$sample>> for pb::$message {
            fn from(f: Finished<$sample>) -> Self {
                pb::$message {
                    id: f.id,
                    task: f.task.into(),
                    seed: f.seed,
                    stats: Some(stats_pb(&f.report)),
                    samples: f.report.samples.into_iter().map($convert).collect(),
                }
            }
        }
    )+)+};
}

responses! {
    RobotSample => robot_sample_pb: GenerateRobotMotionResponse, ReachGoalResponse;
    HumanSample => human_sample_pb: GenerateHumanMotionResponse, AnswerQuestionResponse;
}

macro_rules! caption_responses {
    ($($message:ident),+) => {$(
        impl From<Finished<CaptionSample>> for pb::$message {
            fn from(f: Finished<CaptionSample>) -> Self {
                pb::$message {
                    id: f.id,
                    task: f.task.into(),
                    seed: f.seed,
                    stats: Some(stats_pb(&f.report)),
                    input_tokens: f.report.input_codes,
                    samples: f.report.samples.into_iter().map(caption_pb).collect(),
                }
            }
        }
    )+};
}

caption_responses!(CaptionHumanMotionResponse, CaptionRobotMotionResponse);

pub fn human_motion(
    motion: Option<pb::caption_human_motion_request::Motion>,
) -> Result<MotionInput, Status> {
    use pb::caption_human_motion_request::Motion;
    Ok(match motion {
        Some(Motion::Joints(frames)) => MotionInput::HumanJoints(
            frames
                .frames
                .into_iter()
                .enumerate()
                .map(|(i, f)| pose(i, f))
                .collect::<Result<_, _>>()?,
        ),
        Some(Motion::Features(f)) => {
            if !f.values.len().is_multiple_of(FEATURE_DIM) {
                return Err(Status::invalid_argument(format!(
                    "features has {} values, not a multiple of {FEATURE_DIM}",
                    f.values.len()
                )));
            }
            MotionInput::HumanFeatures(f.values)
        }
        Some(Motion::Tokens(t)) => MotionInput::HumanCodes(t.tokens),
        None => return Err(Status::invalid_argument("give joints, features or tokens")),
    })
}

fn pose(i: usize, frame: pb::HumanFrame) -> Result<Pose, Status> {
    let joints: Vec<[f32; 3]> = frame.joints.iter().map(|j| [j.x, j.y, j.z]).collect();
    joints.try_into().map_err(|j: Vec<[f32; 3]>| {
        Status::invalid_argument(format!("joints[{i}] has {} joints, expected 22", j.len()))
    })
}

pub fn robot_motion(
    motion: Option<pb::caption_robot_motion_request::Motion>,
) -> Result<MotionInput, Status> {
    use pb::caption_robot_motion_request::Motion;
    Ok(match motion {
        Some(Motion::Velocities(v)) => MotionInput::RobotVelocities(
            v.frames
                .iter()
                .map(|f| BodyVelocity::new(f.v_forward, f.v_left, f.yaw_rate))
                .collect(),
        ),
        Some(Motion::Tokens(t)) => MotionInput::RobotCodes(t.tokens),
        None => return Err(Status::invalid_argument("give velocities or tokens")),
    })
}
