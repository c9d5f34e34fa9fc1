//! API keys on both protocols, against a real server on loopback.

mod common;

use common::{client, Server};
use motionglot_server::grpc::pb;
use pb::motion_glot_service_client::MotionGlotServiceClient;
use serde_json::{json, Value};

const KEY: &str = "test-key-0123456789abcdef";
const OTHER: &str = "other-key-0123456789abcdef";

fn request() -> Value {
    json!({"text": "walk forward", "options": {"seed": 1, "max_tokens": 6}})
}

async fn post(server: &Server, key: Option<&str>) -> reqwest::Response {
    let mut call = client()
        .post(server.url("/v1/robot/motion"))
        .json(&request());
    if let Some(key) = key {
        call = call.bearer_auth(key);
    }
    call.send().await.unwrap()
}

#[tokio::test]
async fn rest_needs_a_valid_key_and_probes_stay_open() {
    let keys = format!("{KEY},{OTHER}");
    let server = Server::start(&["--api-keys", &keys]);
    for key in [None, Some("not-a-key-0123456789abcdef")] {
        let response = post(&server, key).await;
        assert_eq!(response.status().as_u16(), 401, "{key:?}");
        assert_eq!(response.headers()["www-authenticate"], "Bearer");
        let body: Value = response.json().await.unwrap();
        assert_eq!(body["error"]["code"], "unauthorized");
    }
    for key in [KEY, OTHER] {
        assert_eq!(post(&server, Some(key)).await.status().as_u16(), 200);
    }
    // Probes, the spec and the playground need no key; metrics do.
    for path in [
        "/health/live",
        "/health/ready",
        "/openapi.json",
        "/playground/",
    ] {
        assert_eq!(server.get(path).await.0, 200, "{path}");
    }
    assert_eq!(server.get("/metrics").await.0, 401);
    let metrics = client()
        .get(server.url("/metrics"))
        .bearer_auth(KEY)
        .send()
        .await
        .unwrap();
    assert_eq!(metrics.status().as_u16(), 200);
}

#[tokio::test]
async fn keys_come_from_a_file_and_metrics_can_be_open() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("keys");
    std::fs::write(&file, format!("# keys\n{KEY}\n")).unwrap();
    let server = Server::start(&[
        "--api-keys-file",
        file.to_str().unwrap(),
        "--metrics",
        "open",
    ]);
    assert_eq!(post(&server, None).await.status().as_u16(), 401);
    assert_eq!(post(&server, Some(KEY)).await.status().as_u16(), 200);
    assert_eq!(server.get("/metrics").await.0, 200);
}

#[tokio::test]
async fn a_key_over_its_concurrency_limit_gets_429() {
    let keys = format!("{KEY},{OTHER}");
    let server = Server::start_with(
        &common::small_bundle(),
        &["--api-keys", &keys, "--max-requests-per-key", "1"],
    );
    // A stream holds its slot until its last event; a long one outlives the next request.
    let body = json!({"text": "walk forward", "stream": true,
        "options": {"seed": 1, "min_tokens": 90, "max_tokens": 100}});
    let stream = client()
        .post(server.url("/v1/robot/motion"))
        .bearer_auth(KEY)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(stream.status().as_u16(), 200);
    let second = post(&server, Some(KEY)).await;
    assert_eq!(second.status().as_u16(), 429);
    assert!(second.headers().contains_key("retry-after"));
    // Another key is not affected, and the slot comes back when the stream ends.
    assert_eq!(post(&server, Some(OTHER)).await.status().as_u16(), 200);
    stream.text().await.unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let status = post(&server, Some(KEY)).await.status().as_u16();
        if status == 200 {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "slot not returned: {status}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn grpc_needs_the_key_in_its_metadata() {
    let server = Server::start(&["--api-keys", KEY]);
    let mut client = MotionGlotServiceClient::connect(server.grpc.clone())
        .await
        .unwrap();
    let request = || pb::GenerateRobotMotionRequest {
        text: "walk forward".into(),
        options: Some(pb::GenerationOptions {
            seed: Some(1),
            max_tokens: Some(6),
            ..Default::default()
        }),
        ..Default::default()
    };
    let refused = client.generate_robot_motion(request()).await.unwrap_err();
    assert_eq!(refused.code(), tonic::Code::Unauthenticated);
    let mut keyed = tonic::Request::new(request());
    keyed
        .metadata_mut()
        .insert("authorization", format!("Bearer {KEY}").parse().unwrap());
    let answer = client
        .generate_robot_motion(keyed)
        .await
        .unwrap()
        .into_inner();
    assert_eq!(answer.seed, 1);
    // The health service stays open for probes.
    let channel = tonic::transport::Channel::from_shared(server.grpc.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap();
}

/// A self-signed certificate for `localhost` and its key, as PEM files in `dir`.
fn certificate(dir: &std::path::Path) -> (String, std::path::PathBuf, std::path::PathBuf) {
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let pem = cert.cert.pem();
    let (cert_path, key_path) = (dir.join("cert.pem"), dir.join("key.pem"));
    std::fs::write(&cert_path, &pem).unwrap();
    std::fs::write(&key_path, cert.signing_key.serialize_pem()).unwrap();
    (pem, cert_path, key_path)
}

#[tokio::test]
async fn both_listeners_speak_tls() {
    let dir = tempfile::tempdir().unwrap();
    let (pem, cert, key) = certificate(dir.path());
    let server = Server::start(&[
        "--tls-cert",
        cert.to_str().unwrap(),
        "--tls-key",
        key.to_str().unwrap(),
    ]);
    let port = |url: &str| url.rsplit(':').next().unwrap().to_string();
    let https = format!("https://localhost:{}", port(&server.base));
    let tls_client = reqwest::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(pem.as_bytes()).unwrap())
        .build()
        .unwrap();
    let response = tls_client
        .post(format!("{https}/v1/robot/motion"))
        .json(&request())
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 200);
    // Plain HTTP on the TLS port gets no answer.
    assert!(client()
        .get(server.url("/health/live"))
        .send()
        .await
        .is_err());

    let tls = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(&pem))
        .domain_name("localhost");
    let channel =
        tonic::transport::Channel::from_shared(format!("https://localhost:{}", port(&server.grpc)))
            .unwrap()
            .tls_config(tls)
            .unwrap()
            .connect()
            .await
            .unwrap();
    let answer = MotionGlotServiceClient::new(channel)
        .generate_robot_motion(pb::GenerateRobotMotionRequest {
            text: "walk forward".into(),
            options: Some(pb::GenerationOptions {
                seed: Some(2),
                max_tokens: Some(6),
                ..Default::default()
            }),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(answer.seed, 2);
}

fn http_address(server: &Server) -> String {
    server.base.trim_start_matches("http://").to_string()
}

/// Reads until the peer closes the connection or `limit` passes; true if it closed.
async fn closed_within(stream: &mut tokio::net::TcpStream, limit: std::time::Duration) -> bool {
    use tokio::io::AsyncReadExt;
    let mut buffer = [0u8; 4096];
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        match tokio::time::timeout_at(deadline, stream.read(&mut buffer)).await {
            Ok(Ok(0)) | Ok(Err(_)) => return true,
            Ok(Ok(_)) => continue,
            Err(_) => return false,
        }
    }
}

#[tokio::test]
async fn slow_and_idle_connections_are_closed() {
    use tokio::io::AsyncWriteExt;
    let server = Server::start(&["--header-timeout-s", "1"]);
    let address = http_address(&server);
    // Headers that never finish.
    let mut slow = tokio::net::TcpStream::connect(&address).await.unwrap();
    slow.write_all(b"GET /health/live HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    assert!(closed_within(&mut slow, std::time::Duration::from_secs(5)).await);
    // A kept-alive connection that goes quiet after its request.
    let mut idle = tokio::net::TcpStream::connect(&address).await.unwrap();
    idle.write_all(b"GET /health/live HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    assert!(closed_within(&mut idle, std::time::Duration::from_secs(5)).await);
    // A body that never arrives.
    let server = Server::start(&["--body-timeout-s", "1"]);
    let mut body = tokio::net::TcpStream::connect(http_address(&server))
        .await
        .unwrap();
    body.write_all(
        b"POST /v1/robot/motion HTTP/1.1\r\nHost: x\r\ncontent-type: application/json\r\ncontent-length: 100\r\n\r\n{\"text\"",
    )
    .await
    .unwrap();
    let mut answer = Vec::new();
    let started = std::time::Instant::now();
    use tokio::io::AsyncReadExt;
    let _ = tokio::time::timeout(
        std::time::Duration::from_secs(5),
        body.read_to_end(&mut answer),
    )
    .await;
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.starts_with("HTTP/1.1 400"), "{answer}");
    assert!(started.elapsed() < std::time::Duration::from_secs(5));
}

#[tokio::test]
async fn connections_beyond_the_cap_wait_for_a_free_one() {
    let server = Server::start(&["--max-connections", "2"]);
    let address = http_address(&server);
    let first = tokio::net::TcpStream::connect(&address).await.unwrap();
    let _second = tokio::net::TcpStream::connect(&address).await.unwrap();
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let fresh = || {
        reqwest::Client::builder()
            .pool_max_idle_per_host(0)
            .build()
            .unwrap()
    };
    let waiting = fresh().get(server.url("/health/live")).send();
    let waited = tokio::time::timeout(std::time::Duration::from_millis(800), waiting).await;
    assert!(
        waited.is_err(),
        "a third connection was served while two were open"
    );
    drop(first);
    let served = tokio::time::timeout(
        std::time::Duration::from_secs(5),
        fresh().get(server.url("/health/live")).send(),
    )
    .await
    .expect("served once a connection closed")
    .unwrap();
    assert_eq!(served.status().as_u16(), 200);
}
