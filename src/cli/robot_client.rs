//! `motionglot robot-client`: the reference consumer of `StreamRobotMotion`. It applies (here:
//! prints) one velocity command per frame at the control rate, and always ends with zero
//! velocity: on completion, on a server error and on Ctrl-C.

use std::collections::VecDeque;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, ValueEnum};
use serde_json::json;

use super::print_json;
use motionglot_server::grpc::pb;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum PacingArg {
    Asap,
    Realtime,
}

#[derive(Args)]
pub struct RobotClientArgs {
    /// The server's gRPC address.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    addr: String,
    /// A text command, e.g. "walk forward, then turn left".
    #[arg(long, conflicts_with = "goal")]
    text: Option<String>,
    /// A goal "X,Y" in metres (x forward, y left).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    goal: Option<Vec<f32>>,
    /// With --goal: re-aim at the goal every this many motion tokens (0: open loop; default:
    /// the server's model's).
    #[arg(long, requires = "goal")]
    replan_tokens: Option<u32>,
    #[arg(long, value_enum, default_value = "asap")]
    pacing: PacingArg,
    /// Force the gait of a text command (trot or gallop).
    #[arg(long)]
    gait: Option<String>,
    /// With --text: answer a chain of clauses clause by clause (true) or whole (false);
    /// default: the server's model's choice.
    #[arg(long, requires = "text")]
    split_clauses: Option<bool>,
    #[arg(long)]
    seed: Option<u64>,
    /// Lower the server's velocity limits for this robot (m/s, m/s, m/s, rad/s; 0 = server's).
    #[arg(long, default_value_t = 0.0)]
    max_forward: f32,
    #[arg(long, default_value_t = 0.0)]
    max_backward: f32,
    #[arg(long, default_value_t = 0.0)]
    max_lateral: f32,
    #[arg(long, default_value_t = 0.0)]
    max_yaw_rate: f32,
    /// Print the commands as fast as they arrive instead of at the control rate.
    #[arg(long)]
    no_wait: bool,
}

pub fn run(args: RobotClientArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime
        .block_on(async {
            tokio::select! {
                result = drive(&args) => {
                    stop("completed");
                    result
                }
                _ = tokio::signal::ctrl_c() => {
                    stop("interrupted");
                    Ok(())
                }
            }
        })
        .inspect_err(|_| stop("error"))
}

/// The safe end state of every run.
fn stop(reason: &str) {
    let _ = print_json(
        &json!({"t": null, "v_forward": 0.0, "v_left": 0.0, "yaw_rate": 0.0, "stop": reason}),
    );
}

fn request(args: &RobotClientArgs) -> anyhow::Result<pb::StreamRobotMotionRequest> {
    use pb::stream_robot_motion_request::Command;
    let command = match (&args.text, &args.goal) {
        (Some(text), None) => Command::Text(text.clone()),
        (None, Some(goal)) => {
            let [x, y] = goal[..] else {
                anyhow::bail!("--goal takes X,Y")
            };
            Command::Goal(pb::GoalPoint { x, y })
        }
        _ => anyhow::bail!("give --text or --goal"),
    };
    let gait = match args.gait.as_deref() {
        None => pb::Gait::Unspecified,
        Some("trot") => pb::Gait::Trot,
        Some("gallop") => pb::Gait::Gallop,
        Some(other) => anyhow::bail!("unknown gait {other:?} (trot or gallop)"),
    };
    Ok(pb::StreamRobotMotionRequest {
        command: Some(command),
        gait: gait as i32,
        options: Some(pb::GenerationOptions {
            seed: args.seed,
            split_clauses: args.split_clauses,
            ..Default::default()
        }),
        pacing: match args.pacing {
            PacingArg::Asap => pb::Pacing::Asap,
            PacingArg::Realtime => pb::Pacing::Realtime,
        } as i32,
        replan_tokens: args.replan_tokens,
        limits: Some(pb::VelocityLimits {
            forward_max: args.max_forward,
            backward_max: args.max_backward,
            lateral_max: args.max_lateral,
            yaw_rate_max: args.max_yaw_rate,
        }),
    })
}

fn gait_name(g: i32) -> &'static str {
    match pb::Gait::try_from(g) {
        Ok(pb::Gait::Trot) => "trot",
        Ok(pb::Gait::Gallop) => "gallop",
        _ => "unspecified",
    }
}

async fn drive(args: &RobotClientArgs) -> anyhow::Result<()> {
    let request = request(args)?;
    let mut client =
        pb::motion_glot_service_client::MotionGlotServiceClient::connect(args.addr.clone())
            .await
            .with_context(|| format!("connecting to {}", args.addr))?;
    let mut stream = client.stream_robot_motion(request).await?.into_inner();
    // Frames are applied on a 20 Hz clock that starts with the first chunk.
    let mut queue: VecDeque<(f64, pb::Velocity, i32)> = VecDeque::new();
    let mut ticker: Option<tokio::time::Interval> = None;
    let mut ended = false;
    loop {
        if ended && queue.is_empty() {
            return Ok(());
        }
        tokio::select! {
            message = stream.message(), if !ended => {
                match message? {
                    Some(chunk) => {
                        if chunk.r#final {
                            ended = true;
                            continue;
                        }
                        if ticker.is_none() {
                            let mut t = tokio::time::interval(Duration::from_secs_f32(chunk.frame_period_s.max(1e-3)));
                            t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
                            ticker = Some(t);
                        }
                        for (i, frame) in chunk.frames.into_iter().enumerate() {
                            let t = chunk.start_time_s + i as f64 * f64::from(chunk.frame_period_s);
                            queue.push_back((t, frame, chunk.gait));
                        }
                        if args.no_wait {
                            while let Some(command) = queue.pop_front() {
                                apply(command)?;
                            }
                        }
                    }
                    None => ended = true,
                }
            }
            _ = async { ticker.as_mut().expect("guarded").tick().await }, if ticker.is_some() && !queue.is_empty() => {
                if let Some(command) = queue.pop_front() {
                    apply(command)?;
                }
            }
        }
    }
}

fn apply((t, v, gait): (f64, pb::Velocity, i32)) -> anyhow::Result<()> {
    print_json(&json!({
        "t": (t * 1000.0).round() / 1000.0,
        "v_forward": v.v_forward,
        "v_left": v.v_left,
        "yaw_rate": v.yaw_rate,
        "gait": gait_name(gait),
    }))
}
