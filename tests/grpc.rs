//! The gRPC service against a real server on loopback: unary calls, robot streaming (equality
//! with unary, latency, pacing, the final zero chunk, cancellation, slow consumers, many
//! streams), health, reflection and error codes.

mod common;

use std::time::{Duration, Instant};

use common::Server;
use motionglot_server::grpc::pb;
use pb::motion_glot_service_client::MotionGlotServiceClient;
use pb::stream_robot_motion_request::Command;
use serde_json::Value;
use tonic::Code;

type Client = MotionGlotServiceClient<tonic::transport::Channel>;

async fn connect(server: &Server) -> Client {
    MotionGlotServiceClient::connect(server.grpc.clone())
        .await
        .unwrap()
}

fn options(seed: u64, max_tokens: u32) -> Option<pb::GenerationOptions> {
    Some(pb::GenerationOptions {
        seed: Some(seed),
        max_tokens: Some(max_tokens),
        ..Default::default()
    })
}

fn stream_request(
    text: &str,
    seed: u64,
    max_tokens: u32,
    pacing: pb::Pacing,
) -> pb::StreamRobotMotionRequest {
    pb::StreamRobotMotionRequest {
        command: Some(Command::Text(text.into())),
        options: options(seed, max_tokens),
        pacing: pacing as i32,
        ..Default::default()
    }
}

/// Reads a whole stream, with each message's arrival time since the call.
async fn collect(
    client: &mut Client,
    request: pb::StreamRobotMotionRequest,
) -> (
    Vec<(Duration, pb::StreamRobotMotionResponse)>,
    Option<tonic::Status>,
) {
    let started = Instant::now();
    let mut stream = client
        .stream_robot_motion(request)
        .await
        .unwrap()
        .into_inner();
    let mut chunks = Vec::new();
    loop {
        match stream.message().await {
            Ok(Some(chunk)) => chunks.push((started.elapsed(), chunk)),
            Ok(None) => return (chunks, None),
            Err(status) => return (chunks, Some(status)),
        }
    }
}

fn frames(chunks: &[(Duration, pb::StreamRobotMotionResponse)]) -> Vec<[f32; 3]> {
    chunks
        .iter()
        .filter(|(_, c)| !c.r#final)
        .flat_map(|(_, c)| c.frames.iter().map(|f| [f.v_forward, f.v_left, f.yaw_rate]))
        .collect()
}

fn assert_final_zero(chunks: &[(Duration, pb::StreamRobotMotionResponse)]) {
    let (_, last) = chunks.last().expect("at least the final chunk");
    assert!(last.r#final, "the stream must end with a final chunk");
    assert!(!last.frames.is_empty());
    assert!(last
        .frames
        .iter()
        .all(|f| f.v_forward == 0.0 && f.v_left == 0.0 && f.yaw_rate == 0.0));
    assert_eq!(chunks.iter().filter(|(_, c)| c.r#final).count(), 1);
}

#[tokio::test]
async fn stream_equals_unary_and_starts_early() {
    let server = Server::start(&[]);
    let mut client = connect(&server).await;
    let started = Instant::now();
    let unary = client
        .generate_robot_motion(pb::GenerateRobotMotionRequest {
            text: "walk forward, then turn left".into(),
            options: options(21, 100),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let unary_time = started.elapsed();
    let sample = &unary.samples[0];
    assert_eq!(unary.seed, 21);

    let (chunks, status) = collect(
        &mut client,
        stream_request("walk forward, then turn left", 21, 100, pb::Pacing::Asap),
    )
    .await;
    assert!(status.is_none(), "{status:?}");
    assert_final_zero(&chunks);
    let streamed = frames(&chunks);
    assert_eq!(streamed.len(), sample.velocities.len());
    for (a, b) in streamed.iter().zip(&sample.velocities) {
        assert!(
            (a[0] - b.v_forward).abs() < 1e-5
                && (a[1] - b.v_left).abs() < 1e-5
                && (a[2] - b.yaw_rate).abs() < 1e-5
        );
    }
    // Chunks are one token (4 frames, 0.2 s) each, numbered, timed and posed.
    let body: Vec<&pb::StreamRobotMotionResponse> = chunks
        .iter()
        .map(|(_, c)| c)
        .filter(|c| !c.r#final)
        .collect();
    for (k, c) in body.iter().enumerate() {
        assert_eq!(c.sequence, k as u64);
        assert!((c.frame_period_s - 0.05).abs() < 1e-6);
        assert!((c.start_time_s - 0.2 * k as f64).abs() < 1e-6);
        assert_eq!(c.seed, 21);
        assert_eq!(c.gait, sample.gait);
    }
    let end = body.last().unwrap().pose.unwrap();
    let unary_end = sample.end_pose.unwrap();
    assert!((end.x - unary_end.x).abs() < 1e-4 && (end.y - unary_end.y).abs() < 1e-4);
    // The robot can start long before the motion is complete.
    let first = chunks[0].0;
    let last = chunks[chunks.len() - 1].0;
    eprintln!("first chunk after {first:?}, last after {last:?}, unary took {unary_time:?}");
    assert!(first < last, "first {first:?} last {last:?}");
    assert!(
        first < unary_time,
        "first chunk {first:?} vs whole motion {unary_time:?}"
    );
}

#[tokio::test]
async fn realtime_pacing_holds_its_schedule() {
    let server = Server::start(&["--realtime-lead-ms", "100"]);
    let mut client = connect(&server).await;
    let (chunks, status) = collect(
        &mut client,
        stream_request("walk forward", 3, 12, pb::Pacing::Realtime),
    )
    .await;
    assert!(status.is_none(), "{status:?}");
    assert_final_zero(&chunks);
    let body: Vec<&(Duration, pb::StreamRobotMotionResponse)> =
        chunks.iter().filter(|(_, c)| !c.r#final).collect();
    assert!(body.len() >= 8, "{} chunks", body.len());
    let t0 = body[0].0;
    for (k, (at, _)) in body.iter().enumerate() {
        let since = at.saturating_sub(t0).as_secs_f64();
        let due = (0.2 * k as f64 - 0.1).max(0.0);
        // The first chunk's own delivery may trail its release by a few tens of milliseconds.
        assert!(
            since >= due - 0.05,
            "chunk {k} at {since:.3}s, due {due:.3}s"
        );
        assert!(
            since <= due + 0.25,
            "chunk {k} late: {since:.3}s, due {due:.3}s"
        );
    }
}

#[tokio::test]
async fn goal_streams_and_clamps_to_the_requested_limits() {
    let server = Server::start(&[]);
    let mut client = connect(&server).await;
    let request = pb::StreamRobotMotionRequest {
        command: Some(Command::Goal(pb::GoalPoint { x: 2.0, y: 1.0 })),
        options: options(8, 30),
        limits: Some(pb::VelocityLimits {
            forward_max: 1e-4,
            backward_max: 1e-4,
            lateral_max: 1e-4,
            yaw_rate_max: 1e-4,
        }),
        ..Default::default()
    };
    let (chunks, status) = collect(&mut client, request).await;
    assert!(status.is_none(), "{status:?}");
    assert_final_zero(&chunks);
    let body: Vec<&pb::StreamRobotMotionResponse> = chunks
        .iter()
        .map(|(_, c)| c)
        .filter(|c| !c.r#final)
        .collect();
    assert!(
        body.iter().any(|c| c.clamped),
        "random motion is faster than 0.1 mm/s somewhere"
    );
    for f in body.iter().flat_map(|c| &c.frames) {
        assert!(
            f.v_forward.abs() <= 1e-4 + 1e-9
                && f.v_left.abs() <= 1e-4 + 1e-9
                && f.yaw_rate.abs() <= 1e-4 + 1e-9
        );
    }
}

#[tokio::test]
async fn chains_of_clauses_stream_as_they_are_answered() {
    let server = Server::start(&[]);
    let mut client = connect(&server).await;
    let text = "turn left, then walk back and then stop";
    let split = Some(pb::GenerationOptions {
        split_clauses: Some(true),
        ..options(8, 60).unwrap()
    });
    let unary = client
        .generate_robot_motion(pb::GenerateRobotMotionRequest {
            text: text.into(),
            options: split,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        unary.stats.unwrap().clauses,
        ["turn left", "walk back", "stop"]
    );
    let mut request = stream_request(text, 8, 60, pb::Pacing::Asap);
    request.options = split;
    let (chunks, status) = collect(&mut client, request).await;
    assert!(status.is_none(), "{status:?}");
    assert_final_zero(&chunks);
    let streamed = frames(&chunks);
    let sample = &unary.samples[0];
    assert_eq!(streamed.len(), sample.velocities.len());
    for (a, b) in streamed.iter().zip(&sample.velocities) {
        assert!((a[0] - b.v_forward).abs() < 1e-5 && (a[2] - b.yaw_rate).abs() < 1e-5);
    }
    // Caption requests read their input whole and refuse to split it.
    let refused = client
        .caption_robot_motion(pb::CaptionRobotMotionRequest {
            motion: Some(pb::caption_robot_motion_request::Motion::Tokens(
                pb::Tokens {
                    tokens: vec![1, 2, 3],
                },
            )),
            options: Some(pb::GenerationOptions {
                split_clauses: Some(true),
                ..Default::default()
            }),
        })
        .await
        .unwrap_err();
    assert_eq!(refused.code(), tonic::Code::InvalidArgument);
    assert!(refused.message().contains("split_clauses"), "{refused:?}");
}

#[tokio::test]
async fn replaced_words_are_reported_in_the_stats() {
    let dir = common::tiny_bundle_with_synonyms("rearward\tbackward\n");
    let server = Server::start_with(dir.path(), &[]);
    let mut client = connect(&server).await;
    let request = |text: &str| pb::GenerateRobotMotionRequest {
        text: text.into(),
        gait: pb::Gait::Unspecified as i32,
        options: options(3, 12),
    };
    let read = client
        .generate_robot_motion(request("Walk rearward"))
        .await
        .unwrap()
        .into_inner();
    let stats = read.stats.unwrap();
    assert_eq!(
        stats.replaced_words,
        [pb::ReplacedWord {
            word: "rearward".into(),
            read_as: "backward".into()
        }]
    );
    let plain = client
        .generate_robot_motion(request("Walk backward"))
        .await
        .unwrap()
        .into_inner();
    assert!(plain.stats.unwrap().replaced_words.is_empty());
    assert_eq!(read.samples[0].tokens, plain.samples[0].tokens);
}

#[tokio::test]
async fn unary_calls_cover_every_task() {
    let server = Server::start(&[]);
    let mut client = connect(&server).await;
    let goal = client
        .reach_goal(pb::ReachGoalRequest {
            target: Some(pb::reach_goal_request::Target::Cell(400)),
            options: options(1, 20),
            replan_tokens: Some(2),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(goal.samples[0].goal.unwrap().cell, 400);
    let human = client
        .generate_human_motion(pb::GenerateHumanMotionRequest {
            text: "a person waves".into(),
            include_features: true,
            options: options(2, 10),
        })
        .await
        .unwrap()
        .into_inner();
    let h = &human.samples[0];
    assert_eq!(h.frames.len(), 4 * h.tokens.len());
    assert_eq!(h.frames[0].joints.len(), 22);
    assert_eq!(h.features.len(), 263 * h.frames.len());
    let answer = client
        .answer_question(pb::AnswerQuestionRequest {
            question: "How do you greet a friend?".into(),
            options: options(3, 10),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(answer.task, "answer");
    let caption = client
        .caption_robot_motion(pb::CaptionRobotMotionRequest {
            motion: Some(pb::caption_robot_motion_request::Motion::Velocities(
                pb::Velocities {
                    frames: vec![
                        pb::Velocity {
                            v_forward: 0.5,
                            v_left: 0.0,
                            yaw_rate: 0.0
                        };
                        12
                    ],
                },
            )),
            options: options(4, 8),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(caption.input_tokens.len(), 3);
    let caption = client
        .caption_human_motion(pb::CaptionHumanMotionRequest {
            motion: Some(pb::caption_human_motion_request::Motion::Tokens(
                pb::Tokens {
                    tokens: vec![1, 2, 3],
                },
            )),
            options: options(5, 8),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(caption.samples.len(), 1);
}

#[tokio::test]
async fn invalid_requests_get_invalid_argument() {
    let server = Server::start(&[]);
    let mut client = connect(&server).await;
    let code = |r: Result<tonic::Response<pb::GenerateRobotMotionResponse>, tonic::Status>| {
        r.unwrap_err().code()
    };
    assert_eq!(
        code(
            client
                .generate_robot_motion(pb::GenerateRobotMotionRequest {
                    text: " ".into(),
                    ..Default::default()
                })
                .await
        ),
        Code::InvalidArgument
    );
    assert_eq!(
        code(
            client
                .generate_robot_motion(pb::GenerateRobotMotionRequest {
                    text: "go".into(),
                    gait: 9,
                    ..Default::default()
                })
                .await
        ),
        Code::InvalidArgument
    );
    let far = pb::ReachGoalRequest {
        target: Some(pb::reach_goal_request::Target::Goal(pb::GoalPoint {
            x: 9.0,
            y: 0.0,
        })),
        options: None,
        replan_tokens: None,
    };
    let status = client.reach_goal(far).await.unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("outside"), "{}", status.message());
    let replanned_text = pb::StreamRobotMotionRequest {
        command: Some(Command::Text("walk forward".into())),
        replan_tokens: Some(4),
        ..Default::default()
    };
    let status = client
        .stream_robot_motion(replanned_text)
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().contains("replan_tokens"),
        "{}",
        status.message()
    );
    let too_many = pb::GenerateRobotMotionRequest {
        text: "go".into(),
        options: Some(pb::GenerationOptions {
            n: Some(99),
            ..Default::default()
        }),
        ..Default::default()
    };
    assert_eq!(
        code(client.generate_robot_motion(too_many).await),
        Code::InvalidArgument
    );
    let mut two = stream_request("go", 1, 5, pb::Pacing::Asap);
    two.options.as_mut().unwrap().n = Some(2);
    assert_eq!(
        client.stream_robot_motion(two).await.err().unwrap().code(),
        Code::InvalidArgument
    );
    let mut negative = stream_request("go", 1, 5, pb::Pacing::Asap);
    negative.limits = Some(pb::VelocityLimits {
        forward_max: -1.0,
        ..Default::default()
    });
    assert_eq!(
        client
            .stream_robot_motion(negative)
            .await
            .err()
            .unwrap()
            .code(),
        Code::InvalidArgument
    );
    let empty = pb::StreamRobotMotionRequest::default();
    assert_eq!(
        client
            .stream_robot_motion(empty)
            .await
            .err()
            .unwrap()
            .code(),
        Code::InvalidArgument
    );
    let bad_tokens = pb::CaptionHumanMotionRequest {
        motion: Some(pb::caption_human_motion_request::Motion::Tokens(
            pb::Tokens { tokens: vec![512] },
        )),
        options: None,
    };
    assert_eq!(
        client
            .caption_human_motion(bad_tokens)
            .await
            .unwrap_err()
            .code(),
        Code::InvalidArgument
    );
}

#[tokio::test]
async fn a_cancelled_stream_frees_its_slot() {
    // A slower model, other work in the batch and a 20 s motion: it is still being generated
    // when the client leaves.
    let server = Server::start_with(&common::small_bundle(), &["--max-batch-size", "64"]);
    let load_url = server.url("/v1/human/motion");
    let load = tokio::spawn(async move {
        let body = serde_json::json!({"text": "a person runs", "options": {"n": 32, "min_tokens": 49, "max_tokens": 49}});
        common::client()
            .post(load_url)
            .json(&body)
            .send()
            .await
            .unwrap()
            .status()
            .as_u16()
    });
    let mut client = connect(&server).await;
    let mut request = stream_request("walk in a circle", 1, 101, pb::Pacing::Realtime);
    request.options.as_mut().unwrap().min_tokens = Some(100);
    let mut stream = client
        .stream_robot_motion(request)
        .await
        .unwrap()
        .into_inner();
    let first = stream.message().await.unwrap().unwrap();
    assert!(!first.r#final);
    drop(stream);
    server.wait_for_cancellation("robot").await;
    assert_eq!(load.await.unwrap(), 200);
    assert_eq!(
        server
            .metric("motionglot_requests_total{task=\"robot\",outcome=\"success\"}")
            .await,
        0.0
    );
}

#[tokio::test]
async fn a_slow_consumer_is_cut_off_without_hurting_others() {
    let server = Server::start(&["--max-stream-lag", "3"]);
    // A robot whose receive window is small: once it stops reading, the server sees it.
    let channel = tonic::transport::Endpoint::from_shared(server.grpc.clone())
        .unwrap()
        .initial_stream_window_size(Some(1024))
        .initial_connection_window_size(Some(1024))
        .connect()
        .await
        .unwrap();
    let mut slow_client = MotionGlotServiceClient::new(channel);
    let mut request = stream_request("walk forward for ten meters", 2, 101, pb::Pacing::Asap);
    request.options.as_mut().unwrap().min_tokens = Some(100);
    let mut slow = slow_client
        .stream_robot_motion(request)
        .await
        .unwrap()
        .into_inner();
    let first = slow.message().await.unwrap().unwrap();
    assert!(!first.r#final);
    // Meanwhile a well-behaved stream completes normally.
    let mut other = connect(&server).await;
    let (chunks, status) = collect(
        &mut other,
        stream_request("turn right", 3, 40, pb::Pacing::Asap),
    )
    .await;
    assert!(status.is_none(), "{status:?}");
    assert_final_zero(&chunks);
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut saw_final = false;
    let status = loop {
        match slow.message().await {
            Ok(Some(chunk)) => saw_final |= chunk.r#final,
            Ok(None) => panic!("the slow stream ended without an error"),
            Err(status) => break status,
        }
    };
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(saw_final, "a zero-velocity final chunk precedes the error");
}

#[tokio::test]
async fn thirty_two_concurrent_streams_complete() {
    let server = Server::start(&[]);
    let mut tasks = Vec::new();
    for seed in 0..32u64 {
        let grpc = server.grpc.clone();
        tasks.push(tokio::spawn(async move {
            let mut client = MotionGlotServiceClient::connect(grpc).await.unwrap();
            collect(
                &mut client,
                stream_request("walk backward", seed, 30, pb::Pacing::Asap),
            )
            .await
        }));
    }
    for t in tasks {
        let (chunks, status) = t.await.unwrap();
        assert!(status.is_none(), "{status:?}");
        assert_final_zero(&chunks);
    }
}

#[tokio::test]
async fn stream_deadlines_are_enforced() {
    let server = Server::start(&[]);
    let mut client = connect(&server).await;
    let mut request =
        tonic::Request::new(stream_request("walk forward", 1, 100, pb::Pacing::Realtime));
    request.set_timeout(Duration::from_millis(600));
    let mut stream = client
        .stream_robot_motion(request)
        .await
        .unwrap()
        .into_inner();
    let mut saw_final = false;
    let status = loop {
        match stream.message().await {
            Ok(Some(chunk)) => saw_final |= chunk.r#final,
            Ok(None) => panic!("a 20 s realtime stream cannot finish in 600 ms"),
            Err(status) => break status,
        }
    };
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(saw_final);
}

#[tokio::test]
async fn health_and_reflection_answer() {
    let server = Server::start(&[]);
    let channel = tonic::transport::Channel::from_shared(server.grpc.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    for service in ["", "motionglot.v1.MotionGlotService"] {
        let reply = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            reply.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );
    }
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    let mut reflection = ServerReflectionClient::new(channel);
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies = reflection
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("{reply:?}")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(
        names.contains(&"motionglot.v1.MotionGlotService".to_string()),
        "{names:?}"
    );
    assert!(
        names.contains(&"grpc.health.v1.Health".to_string()),
        "{names:?}"
    );
}

#[test]
fn robot_client_prints_commands_and_ends_at_zero() {
    let server = Server::start(&[]);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_motionglot"))
        .args([
            "robot-client",
            "--addr",
            &server.grpc,
            "--text",
            "turn left",
            "--seed",
            "4",
            "--no-wait",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.len() > 2);
    assert!(lines[0]["t"].as_f64().is_some() && lines[0]["gait"].is_string());
    let last = lines.last().unwrap();
    assert_eq!(last["stop"], "completed");
    assert_eq!(last["v_forward"], 0.0);
    assert_eq!(last["yaw_rate"], 0.0);
    // An unreachable server is an error, and still ends at zero velocity.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_motionglot"))
        .args([
            "robot-client",
            "--addr",
            "http://127.0.0.1:1",
            "--text",
            "go",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("\"stop\":\"error\""));
}
