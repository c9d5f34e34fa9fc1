//! The HTTP service, tested as clients use it: a real `motionglot serve` on a loopback port with
//! a random tiny bundle.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{json, Value};

mod common;
use common::{client, Server};

fn assert_error(status: u16, body: &Value, expected_status: u16, code: &str) {
    assert_eq!(status, expected_status, "{body}");
    assert_eq!(body["error"]["code"], code, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .is_some_and(|m| !m.is_empty()),
        "{body}"
    );
}

/// Parses a server-sent event stream into (event, data) pairs.
async fn read_sse(response: reqwest::Response) -> Vec<(String, Value)> {
    let text = response.text().await.unwrap();
    text.split("\n\n")
        .filter_map(|block| {
            let mut event = None;
            let mut data = String::new();
            for line in block.lines() {
                if let Some(e) = line.strip_prefix("event: ") {
                    event = Some(e.to_string());
                } else if let Some(d) = line.strip_prefix("data: ") {
                    data.push_str(d);
                }
            }
            Some((event?, serde_json::from_str(&data).ok()?))
        })
        .collect()
}

#[tokio::test]
async fn every_endpoint_answers() {
    let server = Server::start(&[]);
    let (s, robot) = server
        .post(
            "/v1/robot/motion",
            json!({"text": "walk forward", "options": {"n": 2, "seed": 11}}),
        )
        .await;
    assert_eq!(s, 200, "{robot}");
    assert_eq!(robot["seed"], 11);
    let samples = robot["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 2);
    for sample in samples {
        let frames = sample["velocities"].as_array().unwrap().len();
        assert_eq!(frames, 4 * sample["tokens"].as_array().unwrap().len());
        assert_eq!(sample["path"].as_array().unwrap().len(), frames);
        assert_eq!(sample["fps"], 20.0);
    }
    let (s, forced) = server
        .post(
            "/v1/robot/motion",
            json!({"text": "run", "gait": "gallop", "options": {"max_tokens": 8}}),
        )
        .await;
    assert_eq!(s, 200);
    assert_eq!(forced["samples"][0]["gait"], "gallop");

    let (s, goal) = server
        .post(
            "/v1/robot/goal",
            json!({"goal": {"x": 2.0, "y": -1.0}, "options": {"seed": 1}}),
        )
        .await;
    assert_eq!(s, 200, "{goal}");
    let outcome = &goal["samples"][0]["goal"];
    assert_eq!(outcome["cell"], 12 * 28 + 18);
    assert!(outcome["reached"].is_boolean());
    let (s, _) = server.post("/v1/robot/goal", json!({"cell": 400})).await;
    assert_eq!(s, 200);

    let (s, human) = server.post("/v1/human/motion", json!({"text": "a person waves", "include_features": true, "options": {"max_tokens": 12}})).await;
    assert_eq!(s, 200, "{human}");
    let h = &human["samples"][0];
    let joints = h["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 4 * h["tokens"].as_array().unwrap().len());
    assert_eq!(joints[0].as_array().unwrap().len(), 22);
    assert_eq!(h["features"][0].as_array().unwrap().len(), 263);

    let (s, answer) = server
        .post(
            "/v1/human/answer",
            json!({"question": "How would someone greet a friend?", "options": {"max_tokens": 10}}),
        )
        .await;
    assert_eq!(s, 200, "{answer}");
    assert_eq!(answer["task"], "answer");

    let bvh = client()
        .post(server.url("/v1/human/motion"))
        .json(&json!({"text": "a person jumps", "format": "bvh", "options": {"max_tokens": 10}}))
        .send()
        .await
        .unwrap();
    assert_eq!(bvh.status().as_u16(), 200);
    assert_eq!(bvh.headers()["content-type"], "application/x-bvh");
    let text = bvh.text().await.unwrap();
    assert!(
        text.starts_with("HIERARCHY")
            && text.contains("MOTION")
            && text.contains("Frame Time: 0.05"),
        "{}",
        &text[..200.min(text.len())]
    );

    let rest_pose: Vec<Vec<[f32; 3]>> = (0..16)
        .map(|t| {
            (0..22)
                .map(|j| {
                    [
                        0.1 * (j % 3) as f32 - 0.1,
                        0.05 * j as f32,
                        0.01 * t as f32 + 0.02 * (j % 2) as f32,
                    ]
                })
                .collect()
        })
        .collect();
    // A hand-made skeleton: hips and shoulders set across, so it has a facing direction.
    let mut joints = rest_pose;
    for frame in &mut joints {
        frame[1] = [0.1, 0.9, 0.0];
        frame[2] = [-0.1, 0.9, 0.0];
        frame[16] = [0.2, 1.4, 0.0];
        frame[17] = [-0.2, 1.4, 0.0];
    }
    let (s, caption) = server
        .post("/v1/human/caption", json!({"joints": joints}))
        .await;
    assert_eq!(s, 200, "{caption}");
    assert!(caption["samples"][0]["text"].is_string());
    assert_eq!(caption["input_tokens"].as_array().unwrap().len(), 3);
    let (s, _) = server
        .post(
            "/v1/human/caption",
            json!({"features": vec![vec![0.0; 263]; 8]}),
        )
        .await;
    assert_eq!(s, 200);
    let (s, _) = server
        .post("/v1/human/caption", json!({"tokens": [1, 2, 3]}))
        .await;
    assert_eq!(s, 200);
    let (s, caption) = server
        .post(
            "/v1/robot/caption",
            json!({"velocities": vec![[0.5, 0.0, 0.1]; 20]}),
        )
        .await;
    assert_eq!(s, 200, "{caption}");
    assert_eq!(caption["input_tokens"].as_array().unwrap().len(), 5);
    let (s, _) = server
        .post("/v1/robot/caption", json!({"tokens": [4, 5]}))
        .await;
    assert_eq!(s, 200);

    let (s, models) = server.get("/v1/models").await;
    assert_eq!(s, 200);
    let models: Value = serde_json::from_str(&models).unwrap();
    assert_eq!(models["vocab_size"], 51694);
    assert_eq!(models["goal_grid"]["cells"], 784);
    assert_eq!(server.get("/health/live").await.0, 200);
    let (s, ready) = server.get("/health/ready").await;
    assert_eq!(s, 200, "{ready}");
    let (s, spec) = server.get("/openapi.json").await;
    assert_eq!(s, 200);
    let spec: Value = serde_json::from_str(&spec).unwrap();
    assert!(spec["paths"]["/v1/robot/motion"].is_object());
    let (s, metrics) = server.get("/metrics").await;
    assert_eq!(s, 200);
    for name in [
        "motionglot_requests_total{task=\"robot\",outcome=\"success\"}",
        "motionglot_queue_size",
        "motionglot_batch_size",
        "motionglot_queue_duration_seconds",
        "motionglot_inference_duration_seconds",
        "motionglot_request_duration_seconds",
        "motionglot_time_to_first_token_seconds",
    ] {
        assert!(metrics.contains(name), "missing {name}");
    }
    assert_eq!(server.get("/nope").await.0, 404);
}

#[tokio::test]
async fn invalid_requests_get_clear_errors() {
    let server = Server::start(&["--body-limit", "65536"]);
    let raw = |body: &'static str| {
        let server = &server;
        async move {
            let r = client()
                .post(server.url("/v1/robot/motion"))
                .header("content-type", "application/json")
                .body(body)
                .send()
                .await
                .unwrap();
            (r.status().as_u16(), r.json::<Value>().await.unwrap())
        }
    };
    let (s, b) = raw("{\"text\": ").await;
    assert_error(s, &b, 400, "malformed_json");
    let (s, b) = raw("{\"text\": NaN}").await;
    assert_error(s, &b, 400, "malformed_json");
    let r = client()
        .post(server.url("/v1/robot/motion"))
        .body("{}")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 415);
    let big = json!({"text": "x".repeat(70_000)});
    let (s, b) = server.post("/v1/robot/motion", big).await;
    assert_error(s, &b, 413, "payload_too_large");

    let cases = [
        ("/v1/robot/motion", json!({"text": "   "}), "empty"),
        (
            "/v1/robot/motion",
            json!({"text": "x".repeat(1001)}),
            "at most 1000",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "gait": "hop"}),
            "unknown gait",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"n": 33}}),
            "n must be",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"n": 0}}),
            "n must be",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"max_tokens": 0}}),
            "max_tokens",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"best_of": 0}}),
            "best_of must be",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"best_of": 33}}),
            "best_of must be",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"best_of": 2}, "stream": true}),
            "cannot be streamed",
        ),
        (
            "/v1/robot/goal",
            json!({"cell": 3, "options": {"best_of": 2}}),
            "text-to-robot and text-to-human",
        ),
        (
            "/v1/human/answer",
            json!({"question": "what now?", "options": {"best_of": 2}}),
            "text-to-robot and text-to-human",
        ),
        (
            "/v1/human/answer",
            json!({"question": "what now?", "options": {"split_clauses": true}}),
            "split_clauses applies to",
        ),
        (
            "/v1/robot/goal",
            json!({"cell": 3, "options": {"split_clauses": true}}),
            "split_clauses applies to",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"sampling": {"temperature": 0}}}),
            "temperature",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "options": {"sampling": {"top_p": 2}}}),
            "top_p",
        ),
        (
            "/v1/robot/motion",
            json!({"text": "go", "speed": 3}),
            "unknown field",
        ),
        ("/v1/robot/motion", json!({}), "text"),
        (
            "/v1/robot/goal",
            json!({"goal": {"x": 7.5, "y": 0}}),
            "outside",
        ),
        ("/v1/robot/goal", json!({"cell": 784}), "outside"),
        (
            "/v1/robot/goal",
            json!({"goal": {"x": 1, "y": 0}, "cell": 3}),
            "exactly one",
        ),
        (
            "/v1/human/motion",
            json!({"text": "wave", "format": "gif"}),
            "format",
        ),
        (
            "/v1/human/motion",
            json!({"text": "wave", "format": "bvh", "stream": true}),
            "bvh",
        ),
        ("/v1/human/caption", json!({"joints": [[[0, 0, 0]]]}), "22"),
        ("/v1/human/caption", json!({"joints": [[[0, 0]]]}), "joints"),
        (
            "/v1/human/caption",
            json!({"features": [[0.0, 1.0]]}),
            "263",
        ),
        (
            "/v1/human/caption",
            json!({"tokens": [512]}),
            "out of range",
        ),
        ("/v1/human/caption", json!({"tokens": []}), "empty"),
        ("/v1/human/caption", json!({}), "exactly one"),
        (
            "/v1/robot/caption",
            json!({"velocities": [[0.1, 0.0, 0.0]]}),
            "at least 4 frames",
        ),
        (
            "/v1/robot/caption",
            json!({"tokens": [128]}),
            "out of range",
        ),
    ];
    for (path, body, needle) in cases {
        let (s, b) = server.post(path, body.clone()).await;
        assert_error(s, &b, 422, "invalid_request");
        let message = b["error"]["message"].as_str().unwrap();
        assert!(message.contains(needle), "{path} {body}: {message}");
    }
    let (s, b) = server
        .post(
            "/v1/robot/caption",
            json!({"velocities": vec![[150.0, 0.0, 0.0]; 8]}),
        )
        .await;
    assert_error(s, &b, 422, "invalid_request");
    assert!(
        b["error"]["message"]
            .as_str()
            .unwrap()
            .contains("within ±100"),
        "{b}"
    );
    // Numbers too large for f32 are not finite after parsing.
    let (s, b) = server
        .post(
            "/v1/robot/caption",
            json!({"velocities": vec![[1e39, 0.0, 0.0]; 8]}),
        )
        .await;
    assert_error(s, &b, 422, "invalid_request");
    assert!(
        b["error"]["message"].as_str().unwrap().contains("finite"),
        "{b}"
    );
    // Nothing above took the service down.
    assert_eq!(server.get("/health/ready").await.0, 200);
}

#[tokio::test]
async fn lengths_past_the_bundle_limits_are_held_to_them() {
    let server = Server::start(&[]);
    let (_, models) = server.get("/v1/models").await;
    let models: Value = serde_json::from_str(&models).unwrap();
    let limit = models["limits"]["max_robot_tokens"].as_u64().unwrap() as usize;
    // Under the 1000-character limit, over the prompt budget.
    let text = "walk forward then turn left ".repeat(34);
    let body = json!({"text": text, "options": {"seed": 3, "max_tokens": 5000, "min_tokens": 9000,
        "sampling": {"greedy": true}}});
    let (s, b) = server.post("/v1/robot/motion", body).await;
    assert_eq!(s, 200, "{b}");
    assert_eq!(b["stats"]["prompt_truncated"], true);
    let prompt = b["stats"]["prompt_tokens"].as_u64().unwrap();
    assert!(prompt <= models["limits"]["max_prompt_tokens"].as_u64().unwrap());
    // min_tokens past the limit holds the end token back to the end: the answer runs to the
    // task's answer limit (the gait token and max_robot_tokens codes, no more).
    let sample = &b["samples"][0];
    assert_eq!(sample["finish_reason"], "length");
    assert_eq!(
        b["stats"]["generated_tokens"].as_u64().unwrap() as usize,
        limit + 1
    );
    assert_eq!(sample["tokens"].as_array().unwrap().len(), limit);
    let (s, b) = server
        .post("/v1/robot/motion", json!({"text": "walk forward"}))
        .await;
    assert_eq!(s, 200);
    assert_eq!(b["stats"]["prompt_truncated"], false);
}

#[tokio::test]
async fn streaming_sends_tokens_and_frames_then_the_summary() {
    let server = Server::start(&[]);
    let response = client()
        .post(server.url("/v1/robot/motion"))
        .json(
            &json!({"text": "turn left", "stream": true, "options": {"seed": 4, "max_tokens": 40}}),
        )
        .send()
        .await
        .unwrap();
    assert_eq!(response.headers()["content-type"], "text/event-stream");
    let events = read_sse(response).await;
    let names: Vec<&str> = events.iter().map(|(e, _)| e.as_str()).collect();
    assert_eq!(names.first(), Some(&"admitted"));
    assert_eq!(names.last(), Some(&"done"));
    assert!(
        names.contains(&"tokens") && names.contains(&"chunk"),
        "{names:?}"
    );
    let done = &events.last().unwrap().1;
    let sample = &done["samples"][0];
    let streamed: Vec<Value> = events
        .iter()
        .filter(|(e, _)| e == "chunk")
        .flat_map(|(_, d)| d["chunk"]["velocities"].as_array().unwrap().clone())
        .collect();
    let unary = sample["velocities"].as_array().unwrap();
    assert_eq!(streamed.len(), unary.len());
    for (a, b) in streamed.iter().zip(unary) {
        for k in 0..3 {
            assert!((a[k].as_f64().unwrap() - b[k].as_f64().unwrap()).abs() < 1e-5);
        }
    }
    let tokens: Vec<u64> = events
        .iter()
        .filter(|(e, _)| e == "tokens")
        .flat_map(|(_, d)| {
            d["tokens"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t.as_u64().unwrap())
                .collect::<Vec<_>>()
        })
        .collect();
    let unary_tokens: Vec<u64> = sample["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_u64().unwrap())
        .collect();
    assert_eq!(tokens, unary_tokens);

    // The same request without streaming gives the same motion.
    let (_, plain) = server
        .post(
            "/v1/robot/motion",
            json!({"text": "turn left", "options": {"seed": 4, "max_tokens": 40}}),
        )
        .await;
    assert_eq!(plain["samples"][0]["tokens"], sample["tokens"]);
    // The summary reuses the streamed frames: they must equal a one-shot decode.
    assert_close(&plain["samples"][0]["velocities"], &sample["velocities"]);
    assert_close(&plain["samples"][0]["path"], &sample["path"]);
    // The stream's first chunk is timed.
    let (_, metrics) = server.get("/metrics").await;
    let count = metrics
        .lines()
        .find(|l| l.starts_with("motionglot_time_to_first_chunk_seconds_count"))
        .unwrap_or_else(|| panic!("no first-chunk histogram in {metrics}"));
    assert!(count.ends_with(" 1"), "{count}");

    let response = client()
        .post(server.url("/v1/human/motion"))
        .json(&json!({"text": "a person squats", "stream": true, "options": {"seed": 6, "max_tokens": 30}}))
        .send()
        .await
        .unwrap();
    let events = read_sse(response).await;
    let frames: usize = events
        .iter()
        .filter(|(e, _)| e == "chunk")
        .map(|(_, d)| d["chunk"]["joints"].as_array().unwrap().len())
        .sum();
    let done = &events.last().unwrap().1;
    assert_eq!(
        frames,
        done["samples"][0]["joints"].as_array().unwrap().len()
    );
    let (_, plain) = server
        .post(
            "/v1/human/motion",
            json!({"text": "a person squats", "options": {"seed": 6, "max_tokens": 30}}),
        )
        .await;
    assert_close(
        &plain["samples"][0]["joints"],
        &done["samples"][0]["joints"],
    );
}

/// Nested arrays of numbers of the same shape, equal within 1e-4.
fn assert_close(a: &Value, b: &Value) {
    match (a, b) {
        (Value::Array(a), Value::Array(b)) => {
            assert_eq!(a.len(), b.len());
            a.iter().zip(b).for_each(|(a, b)| assert_close(a, b));
        }
        _ => {
            let (x, y) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            assert!((x - y).abs() < 1e-4, "{x} vs {y}");
        }
    }
}

#[tokio::test]
async fn results_do_not_depend_on_batching() {
    a_request_gets_what_it_gets_alone_in_a_batch(&[]).await;
}

#[tokio::test]
async fn results_do_not_depend_on_the_batch_stepping_in_turns() {
    // Turns of two samples: the batch of 19 samples steps in ten turns a round.
    a_request_gets_what_it_gets_alone_in_a_batch(&["--max-step-samples", "2"]).await;
}

async fn a_request_gets_what_it_gets_alone_in_a_batch(args: &[&str]) {
    let server = Server::start(args);
    let body = |seed: u64| json!({"text": "walk backward slowly", "options": {"seed": seed, "max_tokens": 30}});
    let (_, alone) = server.post("/v1/robot/motion", body(5)).await;
    let mut others = Vec::new();
    for seed in 0..6u64 {
        let server_url = server.url("/v1/robot/motion");
        others.push(tokio::spawn(async move {
            let r = client()
                .post(server_url)
                .json(&json!({"text": "spin around", "options": {"seed": seed, "n": 3}}))
                .send()
                .await
                .unwrap();
            r.status().as_u16()
        }));
    }
    let (_, batched) = server.post("/v1/robot/motion", body(5)).await;
    for o in others {
        assert_eq!(o.await.unwrap(), 200);
    }
    assert_eq!(
        alone["samples"][0]["tokens"],
        batched["samples"][0]["tokens"]
    );
    assert_eq!(
        alone["samples"][0]["velocities"],
        batched["samples"][0]["velocities"]
    );
}

/// The motion tokens of every sample of an answer.
fn sample_tokens(answer: &Value) -> Vec<Value> {
    answer["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["tokens"].clone())
        .collect()
}

#[tokio::test]
async fn best_of_keeps_one_of_the_candidates_that_plain_samples_of_the_same_seed_are() {
    let server = Server::start(&[]);
    for (path, text) in [
        ("/v1/robot/motion", "walk backward slowly"),
        ("/v1/human/motion", "a person waves"),
    ] {
        let body = |n: usize, best_of: usize| json!({"text": text, "options": {"seed": 11, "n": n, "best_of": best_of, "max_tokens": 24}});
        let (status, plain) = server.post(path, body(6, 1)).await;
        assert_eq!(status, 200, "{plain}");
        let (status, ranked) = server.post(path, body(2, 3)).await;
        assert_eq!(status, 200, "{ranked}");
        let (candidates, kept) = (sample_tokens(&plain), sample_tokens(&ranked));
        assert_eq!(kept.len(), 2);
        // Sample i of best_of 3 is one of candidates 3i..3i+3: the seeds of plain samples.
        for (i, sample) in kept.iter().enumerate() {
            assert!(
                candidates[3 * i..3 * i + 3].contains(sample),
                "{path}: sample {i} {sample} is not among its candidates"
            );
        }
        assert_eq!(
            ranked["stats"]["generated_tokens"], plain["stats"]["generated_tokens"],
            "usage counts every candidate"
        );
        assert_eq!(ranked["stats"]["best_of"], 3);
        assert_eq!(plain["stats"]["best_of"], 1);
    }
    // 8 x 5 candidates would pass the 32 a request may decode: best_of is held to 4.
    let (status, held) = server
        .post(
            "/v1/robot/motion",
            json!({"text": "go", "options": {"n": 8, "best_of": 5, "max_tokens": 4}}),
        )
        .await;
    assert_eq!(status, 200, "{held}");
    assert_eq!(held["stats"]["best_of"], 4);
    assert_eq!(held["samples"].as_array().unwrap().len(), 8);
}

/// Best-of requests that finish in the same step are ranked in shared forward calls: each keeps
/// what it keeps alone.
#[tokio::test]
async fn best_of_requests_ranked_together_keep_what_they_keep_alone() {
    let server = Server::start(&[]);
    let requests = [
        (
            "/v1/robot/motion",
            json!({"text": "turn left", "options": {"seed": 5, "n": 2, "best_of": 3, "max_tokens": 8}}),
        ),
        (
            "/v1/human/motion",
            json!({"text": "a person jumps", "options": {"seed": 6, "best_of": 4, "max_tokens": 8}}),
        ),
        (
            "/v1/robot/motion",
            json!({"text": "walk back", "options": {"seed": 7, "best_of": 2, "max_tokens": 8}}),
        ),
    ];
    let mut alone = Vec::new();
    for (path, body) in &requests {
        let (status, answer) = server.post(path, body.clone()).await;
        assert_eq!(status, 200, "{answer}");
        alone.push(sample_tokens(&answer));
    }
    for _ in 0..3 {
        let (a, b, c) = tokio::join!(
            server.post(requests[0].0, requests[0].1.clone()),
            server.post(requests[1].0, requests[1].1.clone()),
            server.post(requests[2].0, requests[2].1.clone()),
        );
        for (i, (status, answer)) in [a, b, c].into_iter().enumerate() {
            assert_eq!(status, 200, "{answer}");
            assert_eq!(sample_tokens(&answer), alone[i], "request {i}");
        }
    }
}

/// best_of above the server's batch is refused whatever n is (held to 32 / n first, n > 1
/// would otherwise let it in); within it, n x best_of past the batch is held.
#[tokio::test]
async fn best_of_above_the_batch_is_refused_for_every_n() {
    let server = Server::start(&["--max-batch-size", "8"]);
    for n in [1, 4] {
        let (status, body) = server
            .post(
                "/v1/robot/motion",
                json!({"text": "go", "options": {"n": n, "best_of": 9, "max_tokens": 4}}),
            )
            .await;
        assert_eq!(status, 422, "n {n}: {body}");
        assert!(body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("batch slots"));
    }
    let (status, held) = server
        .post(
            "/v1/robot/motion",
            json!({"text": "go", "options": {"n": 4, "best_of": 8, "max_tokens": 4}}),
        )
        .await;
    assert_eq!(status, 200, "{held}");
    assert_eq!(held["stats"]["best_of"], 2);
}

#[tokio::test]
async fn words_the_model_never_read_are_read_as_their_synonyms() {
    let dir = common::tiny_bundle_with_synonyms("rearward\tbackward\nmove back\tretreat\n");
    let server = Server::start_with(dir.path(), &[]);
    let body = |text: &str| json!({"text": text, "options": {"seed": 7, "max_tokens": 20}});
    let (status, rewritten) = server
        .post("/v1/robot/motion", body("Move back, then walk rearward"))
        .await;
    assert_eq!(status, 200, "{rewritten}");
    assert_eq!(
        rewritten["stats"]["replaced_words"],
        json!([
            {"word": "Move back", "read_as": "retreat"},
            {"word": "rearward", "read_as": "backward"}
        ])
    );
    let (_, plain) = server
        .post("/v1/robot/motion", body("Retreat, then walk backward"))
        .await;
    assert_eq!(plain["stats"]["replaced_words"], json!([]));
    assert_eq!(rewritten["samples"], plain["samples"]);
    let (status, human) = server
        .post("/v1/human/motion", body("a person walks rearward"))
        .await;
    assert_eq!(status, 200, "{human}");
    assert_eq!(human["stats"]["replaced_words"][0]["read_as"], "backward");
}

#[tokio::test]
async fn chains_of_clauses_are_answered_clause_by_clause_as_alone() {
    let server = Server::start(&[]);
    let (_, models) = server.get("/v1/models").await;
    let models: Value = serde_json::from_str(&models).unwrap();
    assert_eq!(
        models["split_clauses"], false,
        "the test bundle does not say"
    );
    let text = "walk forward slowly, then turn left and then stop";
    let body = |split: bool| json!({"text": text, "options": {"seed": 9, "max_tokens": 40, "split_clauses": split}});
    let (status, alone) = server.post("/v1/robot/motion", body(true)).await;
    assert_eq!(status, 200, "{alone}");
    assert_eq!(
        alone["stats"]["clauses"],
        json!(["walk forward slowly", "turn left", "stop"])
    );
    let (_, whole) = server.post("/v1/robot/motion", body(false)).await;
    assert_eq!(whole["stats"]["clauses"], json!([]));
    let mut others = Vec::new();
    for seed in 0..6u64 {
        let url = server.url("/v1/robot/motion");
        let other = json!({"text": "spin, then walk back", "options": {"seed": seed, "n": 2, "split_clauses": true}});
        others.push(tokio::spawn(async move {
            client()
                .post(url)
                .json(&other)
                .send()
                .await
                .unwrap()
                .status()
                .as_u16()
        }));
    }
    let (_, batched) = server.post("/v1/robot/motion", body(true)).await;
    for o in others {
        assert_eq!(o.await.unwrap(), 200);
    }
    assert_eq!(sample_tokens(&alone), sample_tokens(&batched));
    assert_eq!(
        alone["samples"][0]["velocities"],
        batched["samples"][0]["velocities"]
    );
    // Streamed, the same answer, and the summary says how it was read.
    let mut streamed = body(true);
    streamed["stream"] = json!(true);
    let response = client()
        .post(server.url("/v1/robot/motion"))
        .json(&streamed)
        .send()
        .await
        .unwrap();
    let events = read_sse(response).await;
    let (_, summary) = events.last().unwrap();
    assert_eq!(summary["stats"]["clauses"], alone["stats"]["clauses"]);
    assert_eq!(sample_tokens(summary), sample_tokens(&alone));
    let (status, human) = server
        .post(
            "/v1/human/motion",
            json!({"text": "a person jumps, then sits down.", "options": {"split_clauses": true}}),
        )
        .await;
    assert_eq!(status, 200, "{human}");
    assert_eq!(
        human["stats"]["clauses"],
        json!(["a person jumps.", "a person sits down."])
    );
}

#[tokio::test]
async fn goal_plans_re_aim_the_model_and_do_not_depend_on_batching() {
    let server = Server::start(&[]);
    let body = |seed: u64, replan: u32| {
        json!({"goal": {"x": 2.0, "y": -1.0}, "replan_tokens": replan,
               "options": {"seed": seed, "max_tokens": 40, "min_tokens": 30}})
    };
    let (status, alone) = server.post("/v1/robot/goal", body(5, 3)).await;
    assert_eq!(status, 200, "{alone}");
    let mut others = Vec::new();
    for seed in 0..6u64 {
        let url = server.url("/v1/robot/goal");
        let other =
            json!({"cell": 300 + seed, "replan_tokens": seed, "options": {"seed": seed, "n": 3}});
        others.push(tokio::spawn(async move {
            let r = client().post(url).json(&other).send().await.unwrap();
            r.status().as_u16()
        }));
    }
    let (_, batched) = server.post("/v1/robot/goal", body(5, 3)).await;
    for o in others {
        assert_eq!(o.await.unwrap(), 200);
    }
    let tokens = |v: &Value| v["samples"][0]["tokens"].as_array().unwrap().clone();
    assert_eq!(tokens(&alone), tokens(&batched));
    assert_eq!(
        alone["samples"][0]["velocities"],
        batched["samples"][0]["velocities"]
    );
    // Open loop, same seed: the same codes until the first look, another answer after it
    // (an arrival cannot end it before the 30 codes asked for).
    let (_, open) = server.post("/v1/robot/goal", body(5, 0)).await;
    let (planned, open) = (tokens(&alone), tokens(&open));
    assert!(planned.len() >= 30, "{}", planned.len());
    assert_eq!(planned[..3], open[..3]);
    assert_ne!(planned, open, "the plan changed nothing");
    let (status, error) = server.post("/v1/robot/goal", body(5, 101)).await;
    assert_eq!(status, 422, "{error}");
    assert!(error["error"]["message"]
        .as_str()
        .unwrap()
        .contains("replan_tokens"));
}

#[tokio::test]
async fn a_burst_over_the_queue_gets_429_and_the_rest_succeeds() {
    let server = Server::start(&["--max-queue", "2", "--max-batch-size", "2"]);
    let mut requests = Vec::new();
    for seed in 0..16u64 {
        let url = server.url("/v1/human/motion");
        requests.push(tokio::spawn(async move {
            let r = client().post(url).json(&json!({"text": "a person walks in a circle", "options": {"seed": seed, "n": 2}})).send().await.unwrap();
            let status = r.status().as_u16();
            (status, r.json::<Value>().await.unwrap())
        }));
    }
    let mut ok = 0;
    let mut overloaded = 0;
    for r in requests {
        let (status, body) = r.await.unwrap();
        match status {
            200 => {
                assert_eq!(body["samples"].as_array().unwrap().len(), 2);
                ok += 1;
            }
            429 => {
                assert_eq!(body["error"]["code"], "overloaded");
                overloaded += 1;
            }
            other => panic!("unexpected {other}: {body}"),
        }
    }
    assert!(
        ok >= 2 && overloaded >= 1,
        "ok {ok}, overloaded {overloaded}"
    );
    assert!(
        server
            .metric("motionglot_requests_total{task=\"human\",outcome=\"overloaded\"}")
            .await
            >= 1.0
    );
}

#[tokio::test]
async fn a_client_that_leaves_frees_its_slot() {
    let server = Server::start(&[]);
    let response = client()
        .post(server.url("/v1/human/motion"))
        .json(&json!({"text": "a person dances", "stream": true, "options": {"n": 32}}))
        .send()
        .await
        .unwrap();
    let mut body = response.bytes_stream();
    let first = body.next().await.unwrap().unwrap();
    assert!(String::from_utf8_lossy(&first).contains("admitted"));
    drop(body);
    server.wait_for_cancellation("human").await;
    assert_eq!(server.metric("motionglot_batch_size").await, 0.0);
}

#[tokio::test]
async fn a_plain_request_whose_client_leaves_is_cancelled() {
    let server = Server::start_with(&common::small_bundle(), &["--max-batch-size", "64"]);
    // The longest answers of the longest task, so that the request runs several times as long
    // as the client waits even in an optimised build on a fast machine.
    let body =
        json!({"text": "walk forward", "options": {"n": 32, "min_tokens": 100, "max_tokens": 100}});
    let result = client()
        .post(server.url("/v1/robot/motion"))
        .json(&body)
        .timeout(Duration::from_millis(100))
        .send()
        .await;
    assert!(
        result.is_err(),
        "the request should still be running after 100 ms"
    );
    server.wait_for_cancellation("robot").await;
    assert_eq!(
        server
            .metric("motionglot_requests_total{task=\"robot\",outcome=\"success\"}")
            .await,
        0.0
    );
}

#[tokio::test]
async fn deadlines_give_504() {
    let server = Server::start(&["--request-timeout-ms", "1"]);
    let (s, b) = server
        .post(
            "/v1/human/motion",
            json!({"text": "a person runs", "options": {"n": 8}}),
        )
        .await;
    assert_error(s, &b, 504, "timeout");
    assert_eq!(server.get("/health/live").await.0, 200);
}

#[tokio::test]
async fn draining_refuses_new_work_with_503() {
    let mut server = Server::start(&["--drain-delay-ms", "3000"]);
    assert_eq!(server.get("/health/ready").await.0, 200);
    server.terminate();
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        let (s, body) = server.get("/health/ready").await;
        if s == 503 {
            assert!(body.contains("draining"), "{body}");
            break;
        }
        assert!(Instant::now() < deadline, "readiness never failed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (s, b) = server
        .post("/v1/robot/motion", json!({"text": "walk"}))
        .await;
    assert_error(s, &b, 503, "unavailable");
    assert_eq!(server.get("/health/live").await.0, 200);
}

#[test]
fn openapi_command_prints_the_committed_spec() {
    let out = Command::new(env!("CARGO_BIN_EXE_motionglot"))
        .arg("openapi")
        .output()
        .unwrap();
    assert!(out.status.success());
    let committed =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi.yaml"))
            .unwrap();
    assert_eq!(String::from_utf8(out.stdout).unwrap(), committed);
}
