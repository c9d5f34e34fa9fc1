//! What browser apps need, against a real server: the embedded playground and API reference,
//! CORS for other origins, and gRPC-Web for the robot stream.

mod common;

use common::{client, Server};
use motionglot_server::grpc::pb;
use prost::Message;

#[tokio::test]
async fn the_playground_and_the_api_reference_are_served_from_the_binary() {
    let server = Server::start(&[]);
    let no_redirects = reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap();
    for (path, target) in [
        ("/", "/playground/"),
        ("/playground", "/playground/"),
        ("/docs", "/docs/"),
    ] {
        let response = no_redirects.get(server.url(path)).send().await.unwrap();
        assert_eq!(response.status().as_u16(), 308, "{path}");
        assert_eq!(response.headers()["location"], target, "{path}");
    }
    for (path, content_type, needle) in [
        ("/playground/", "text/html; charset=utf-8", "<canvas"),
        (
            "/playground/app.js",
            "text/javascript; charset=utf-8",
            "import",
        ),
        ("/playground/style.css", "text/css; charset=utf-8", "{"),
        ("/docs/", "text/html; charset=utf-8", "swagger-ui"),
        (
            "/docs/swagger-ui-bundle.js",
            "text/javascript; charset=utf-8",
            "SwaggerUI",
        ),
    ] {
        let response = client().get(server.url(path)).send().await.unwrap();
        assert_eq!(response.status().as_u16(), 200, "{path}");
        assert_eq!(response.headers()["content-type"], content_type, "{path}");
        assert!(response.text().await.unwrap().contains(needle), "{path}");
    }
    let (status, body) = server.get("/playground/missing.js").await;
    assert_eq!(status, 404);
    assert!(body.contains("not_found"), "{body}");
}

async fn preflight(server: &Server, origin: &str) -> reqwest::Response {
    client()
        .request(reqwest::Method::OPTIONS, server.url("/v1/robot/motion"))
        .header("origin", origin)
        .header("access-control-request-method", "POST")
        .header(
            "access-control-request-headers",
            "content-type,authorization",
        )
        .send()
        .await
        .unwrap()
}

#[tokio::test]
async fn cors_admits_only_the_configured_origins() {
    let open = Server::start(&[
        "--cors-allow-origin",
        "http://app.example,http://localhost:3000",
    ]);
    let allowed = preflight(&open, "http://app.example").await;
    assert!(allowed.status().is_success(), "{}", allowed.status());
    let headers = allowed.headers();
    assert_eq!(headers["access-control-allow-origin"], "http://app.example");
    let methods = headers["access-control-allow-methods"].to_str().unwrap();
    assert!(methods.contains("POST"), "{methods}");
    let allowed_headers = headers["access-control-allow-headers"].to_str().unwrap();
    assert!(
        allowed_headers.contains("authorization"),
        "{allowed_headers}"
    );
    let other = preflight(&open, "http://evil.example").await;
    assert!(other.headers().get("access-control-allow-origin").is_none());
    // A real cross-origin call carries the header too.
    let response = client()
        .post(open.url("/v1/robot/motion"))
        .header("origin", "http://localhost:3000")
        .json(&serde_json::json!({"text": "walk forward", "options": {"seed": 1, "max_tokens": 4}}))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    assert_eq!(
        response.headers()["access-control-allow-origin"],
        "http://localhost:3000"
    );

    let closed = Server::start(&[]);
    let refused = preflight(&closed, "http://app.example").await;
    assert!(refused
        .headers()
        .get("access-control-allow-origin")
        .is_none());
}

/// One gRPC-Web frame: flag byte, big-endian length, payload.
fn frame(flag: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![flag];
    out.extend_from_slice(&(payload.len() as u32).to_be_bytes());
    out.extend_from_slice(payload);
    out
}

/// Splits a gRPC-Web body into its message payloads and its trailer block.
fn parse_frames(mut body: &[u8]) -> (Vec<Vec<u8>>, String) {
    let (mut messages, mut trailers) = (Vec::new(), String::new());
    while body.len() >= 5 {
        let flag = body[0];
        let len = u32::from_be_bytes([body[1], body[2], body[3], body[4]]) as usize;
        let payload = &body[5..5 + len];
        if flag & 0x80 != 0 {
            trailers.push_str(&String::from_utf8_lossy(payload));
        } else {
            messages.push(payload.to_vec());
        }
        body = &body[5 + len..];
    }
    assert!(body.is_empty(), "trailing bytes in the gRPC-Web body");
    (messages, trailers)
}

#[tokio::test]
async fn a_grpc_web_client_receives_the_robot_stream() {
    use pb::stream_robot_motion_request::Command;
    let server = Server::start(&[]);
    let request = pb::StreamRobotMotionRequest {
        command: Some(Command::Text("walk forward".into())),
        options: Some(pb::GenerationOptions {
            seed: Some(5),
            max_tokens: Some(12),
            ..Default::default()
        }),
        ..Default::default()
    };
    let response = client()
        .post(format!(
            "{}/motionglot.v1.MotionGlotService/StreamRobotMotion",
            server.grpc
        ))
        .header("content-type", "application/grpc-web+proto")
        .header("x-grpc-web", "1")
        .body(frame(0, &request.encode_to_vec()))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    assert!(response.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("application/grpc-web"));
    let body = response.bytes().await.unwrap();
    let (messages, trailers) = parse_frames(&body);
    assert!(trailers.contains("grpc-status:0"), "{trailers}");
    let chunks: Vec<pb::StreamRobotMotionResponse> = messages
        .iter()
        .map(|m| pb::StreamRobotMotionResponse::decode(m.as_slice()).unwrap())
        .collect();
    assert!(chunks.len() >= 2, "{} chunks", chunks.len());
    let last = chunks.last().unwrap();
    assert!(last.r#final);
    assert!(last
        .frames
        .iter()
        .all(|f| f.v_forward == 0.0 && f.v_left == 0.0 && f.yaw_rate == 0.0));
    assert!(chunks.iter().all(|c| c.seed == 5));
    for (i, chunk) in chunks.iter().enumerate() {
        assert_eq!(chunk.sequence, i as u64);
    }
}
