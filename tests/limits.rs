//! Hostile input against a real server: a request body as large as the server accepts, full of
//! motion frames, is refused before any model work, and many at once keep memory bounded.

mod common;

use common::{client, Server};

/// A robot-captioning body of about `bytes` bytes: velocity frames, far over the prompt limit.
fn huge_caption_body(bytes: usize) -> String {
    let frame = "[0.5,0.0,0.1],";
    let frames = bytes / frame.len() - 4;
    let mut body = String::with_capacity(bytes + 64);
    body.push_str("{\"velocities\":[");
    for _ in 0..frames {
        body.push_str(frame);
    }
    body.push_str("[0.5,0.0,0.1]]}");
    body
}

#[tokio::test]
async fn max_size_caption_bodies_are_refused_before_model_work() {
    let limit = 4 * 1024 * 1024;
    let server = Server::start(&[]);
    let body = huge_caption_body(limit - 64);
    assert!(body.len() < limit);
    let before = server.peak_rss();
    let started = std::time::Instant::now();
    let calls = (0..16).map(|_| {
        client()
            .post(server.url("/v1/robot/caption"))
            .header("content-type", "application/json")
            .body(body.clone())
            .send()
    });
    for response in futures_util::future::join_all(calls).await {
        let response = response.unwrap();
        assert_eq!(response.status().as_u16(), 422);
        let answer: serde_json::Value = response.json().await.unwrap();
        let message = answer["error"]["message"].as_str().unwrap();
        assert!(message.contains("at most"), "{message}");
    }
    let elapsed = started.elapsed();
    let grown = server.peak_rss().saturating_sub(before);
    // Sixteen parsed bodies of ~300,000 frames each are ~40 MB of floats; no encoder activations
    // (hundreds of MB for motions this long) may appear.
    assert!(
        grown < 300 * 1024 * 1024,
        "peak RSS grew by {} MB",
        grown >> 20
    );
    // No model work ran: the model thread never saw them.
    assert_eq!(
        server
            .metric("motionglot_queue_duration_seconds_count")
            .await,
        0.0,
        "a refused request reached the model thread"
    );
    let refused = "motionglot_requests_total{task=\"caption-robot\",outcome=\"invalid_request\"}";
    assert_eq!(server.metric(refused).await, 16.0);
    assert!(elapsed < std::time::Duration::from_secs(60), "{elapsed:?}");
}
