//! Faults injected into the model thread of a real server (the test-only `MOTIONGLOT_FAULT`
//! hook, `<phase>:<seed>`): a request that panics fails alone and the others get exactly what
//! they get alone; an engine that cannot go on fails liveness; and every open robot stream
//! ends with its zero-velocity final chunk, whatever stopped it.

mod common;

use std::time::Duration;

use common::{client, tiny_bundle, Server};
use motionglot_server::grpc::pb;
use pb::motion_glot_service_client::MotionGlotServiceClient;
use pb::stream_robot_motion_request::Command;
use serde_json::{json, Value};

const CULPRIT: u64 = 666;

fn faulty(plan: &str) -> Server {
    Server::start_with_env(&tiny_bundle(), &[], &[("MOTIONGLOT_FAULT", plan)])
}

fn body(seed: u64, stream: bool) -> Value {
    json!({"text": "walk forward, then turn left", "stream": stream,
        "options": {"seed": seed, "n": 2, "max_tokens": 30}})
}

async fn samples(server: &Server, seed: u64) -> Value {
    let (status, answer) = server.post("/v1/robot/motion", body(seed, false)).await;
    assert_eq!(status, 200, "{answer}");
    answer["samples"].clone()
}

/// The names of the server-sent events of a streaming request, and the last event's data.
async fn events(server: &Server, seed: u64) -> (Vec<String>, Value) {
    let text = client()
        .post(server.url("/v1/robot/motion"))
        .json(&body(seed, true))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let mut names = Vec::new();
    let mut last = Value::Null;
    for block in text.split("\n\n") {
        for line in block.lines() {
            if let Some(name) = line.strip_prefix("event: ") {
                names.push(name.to_string());
            } else if let Some(data) = line.strip_prefix("data: ") {
                last = serde_json::from_str(data).unwrap_or(Value::Null);
            }
        }
    }
    (names, last)
}

#[tokio::test]
async fn a_request_that_panics_fails_alone_in_every_phase() {
    let reference = Server::start(&[]);
    let mut alone = Vec::new();
    for seed in [1, 2, 3] {
        alone.push(samples(&reference, seed).await);
    }
    for phase in ["admit", "step", "stream", "finish"] {
        let server = faulty(&format!("{phase}:{CULPRIT}"));
        // The culprit streams (so that the stream phase sees it) next to three plain requests.
        let (culprit, a, b, c) = tokio::join!(
            events(&server, CULPRIT),
            samples(&server, 1),
            samples(&server, 2),
            samples(&server, 3),
        );
        let (names, last) = culprit;
        assert_eq!(
            names.last().map(String::as_str),
            Some("error"),
            "{phase}: {names:?}"
        );
        assert_eq!(last["error"]["code"], "internal", "{phase}: {last}");
        assert_eq!(
            [a, b, c].to_vec(),
            alone,
            "{phase}: the others differ from alone"
        );
        // The engine goes on.
        assert_eq!(server.get("/health/live").await.0, 200, "{phase}");
        assert_eq!(samples(&server, 1).await, alone[0], "{phase}");
    }
}

fn stream_request(seed: u64, pacing: pb::Pacing) -> pb::StreamRobotMotionRequest {
    pb::StreamRobotMotionRequest {
        command: Some(Command::Text("walk forward for ten meters".into())),
        options: Some(pb::GenerationOptions {
            seed: Some(seed),
            min_tokens: Some(20),
            max_tokens: Some(24),
            ..Default::default()
        }),
        pacing: pacing as i32,
        ..Default::default()
    }
}

/// Reads a stream to its end: its chunks and the status it ended with, if any.
async fn read_stream(
    mut stream: tonic::Streaming<pb::StreamRobotMotionResponse>,
) -> (Vec<pb::StreamRobotMotionResponse>, Option<tonic::Status>) {
    let mut chunks = Vec::new();
    loop {
        match stream.message().await {
            Ok(Some(chunk)) => chunks.push(chunk),
            Ok(None) => return (chunks, None),
            Err(status) => return (chunks, Some(status)),
        }
    }
}

fn assert_ends_at_rest(chunks: &[pb::StreamRobotMotionResponse]) {
    let last = chunks.last().expect("at least the final chunk");
    assert!(last.r#final, "the stream must end with its final chunk");
    assert!(last
        .frames
        .iter()
        .all(|f| f.v_forward == 0.0 && f.v_left == 0.0 && f.yaw_rate == 0.0));
}

async fn open_stream(
    server: &Server,
    seed: u64,
    pacing: pb::Pacing,
) -> tonic::Streaming<pb::StreamRobotMotionResponse> {
    let mut client = MotionGlotServiceClient::connect(server.grpc.clone())
        .await
        .unwrap();
    client
        .stream_robot_motion(stream_request(seed, pacing))
        .await
        .unwrap()
        .into_inner()
}

#[tokio::test]
async fn a_stream_whose_request_panics_ends_at_rest() {
    let server = faulty(&format!("stream:{CULPRIT}"));
    let (chunks, status) = read_stream(open_stream(&server, CULPRIT, pb::Pacing::Asap).await).await;
    assert_ends_at_rest(&chunks);
    assert_eq!(status.map(|s| s.code()), Some(tonic::Code::Internal));
}

#[tokio::test]
async fn an_engine_that_cannot_go_on_fails_liveness_and_ends_open_streams_at_rest() {
    let server = faulty(&format!("loop:{CULPRIT}"));
    let stream = open_stream(&server, 5, pb::Pacing::Realtime).await;
    let reading = tokio::spawn(read_stream(stream));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (status, _) = server.post("/v1/robot/motion", body(CULPRIT, false)).await;
    assert_eq!(status, 500);
    let (chunks, _) = reading.await.unwrap();
    assert_ends_at_rest(&chunks);
    let (live, text) = server.get("/health/live").await;
    assert_eq!(live, 503, "{text}");
    assert!(text.contains("stopped"), "{text}");
    assert_eq!(server.get("/health/ready").await.0, 503);
    let (status, _) = server.post("/v1/robot/motion", body(1, false)).await;
    assert_eq!(status, 500, "a stopped engine takes no work");
}

#[tokio::test]
async fn sigterm_lets_an_open_stream_finish_at_rest() {
    let mut server = Server::start(&[]);
    let mut stream = open_stream(&server, 9, pb::Pacing::Realtime).await;
    let first = stream.message().await.unwrap().unwrap();
    assert!(!first.r#final);
    server.terminate();
    let (chunks, status) = read_stream(stream).await;
    assert!(status.is_none(), "{status:?}");
    assert_ends_at_rest(&chunks);
}
