//! A real `motionglot serve` on loopback ports, with a random tiny bundle, for the end-to-end
//! tests.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;

use serde_json::Value;

/// A random bundle of a preset, made once per test binary.
fn preset_bundle(preset: &'static str, cell: &'static OnceLock<tempfile::TempDir>) -> PathBuf {
    let dir = cell.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let status = Command::new(env!("CARGO_BIN_EXE_motionglot"))
            .args(["bundle", "init", "--random", "--preset", preset, "--out"])
            .arg(dir.path().join(preset))
            .stdout(Stdio::null())
            .status()
            .unwrap();
        assert!(status.success());
        dir
    });
    dir.path().join(preset)
}

pub fn tiny_bundle() -> PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    preset_bundle("tiny", &DIR)
}

pub fn small_bundle() -> PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    preset_bundle("small", &DIR)
}

/// A copy of the tiny bundle with `synonyms.tsv` added (`word<TAB>replacement` lines).
pub fn tiny_bundle_with_synonyms(synonyms: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(tiny_bundle()).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), dir.path().join(entry.file_name())).unwrap();
    }
    std::fs::write(dir.path().join("synonyms.tsv"), synonyms).unwrap();
    dir
}

pub struct Server {
    child: Child,
    pub base: String,
    /// `http://host:port` of the gRPC service.
    pub grpc: String,
}

impl Server {
    pub fn start(extra: &[&str]) -> Self {
        Self::start_with(&tiny_bundle(), extra)
    }

    pub fn start_with(bundle: &Path, extra: &[&str]) -> Self {
        Self::start_with_env(bundle, extra, &[])
    }

    /// A server whose process gets `env` too (e.g. `MOTIONGLOT_FAULT`).
    pub fn start_with_env(bundle: &Path, extra: &[&str], env: &[(&str, &str)]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_motionglot"))
            .envs(env.iter().copied())
            .args([
                "serve",
                "--http-addr",
                "127.0.0.1:0",
                "--grpc-addr",
                "127.0.0.1:0",
                "--bundle",
            ])
            .arg(bundle)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let announced: Value =
            serde_json::from_str(&line).expect("the server announces its address");
        let base = format!("http://{}", announced["http"].as_str().unwrap());
        let grpc = format!("http://{}", announced["grpc"].as_str().unwrap());
        Self { child, base, grpc }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn post(&self, path: &str, body: Value) -> (u16, Value) {
        let response = client()
            .post(self.url(path))
            .json(&body)
            .send()
            .await
            .unwrap();
        let status = response.status().as_u16();
        (status, response.json().await.unwrap_or(Value::Null))
    }

    pub async fn get(&self, path: &str) -> (u16, String) {
        let response = client().get(self.url(path)).send().await.unwrap();
        (response.status().as_u16(), response.text().await.unwrap())
    }

    pub async fn metric(&self, line_prefix: &str) -> f64 {
        let (_, text) = self.get("/metrics").await;
        text.lines()
            .find(|l| l.starts_with(line_prefix))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0)
    }

    /// Waits until a request of `task` was cancelled and the batch is empty again.
    pub async fn wait_for_cancellation(&self, task: &str) {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        let counter = format!("motionglot_requests_total{{task=\"{task}\",outcome=\"cancelled\"}}");
        loop {
            let cancelled = self.metric(&counter).await;
            let (_, ready) = self.get("/health/ready").await;
            let ready: Value = serde_json::from_str(&ready).unwrap();
            if cancelled >= 1.0 && ready["active_requests"] == 0 {
                return;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "not cancelled: {ready}"
            );
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
    }

    /// Peak resident memory of the server process so far (VmHWM), in bytes.
    pub fn peak_rss(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        let kib: u64 = status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .unwrap();
        kib * 1024
    }

    pub fn terminate(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One client for the tests of a binary, without idle connections: the servers of tests that
/// ran before bind ephemeral ports that a later server may get again, and a pooled connection
/// to the dead one would be reset.
pub fn client() -> reqwest::Client {
    static CLIENT: OnceLock<reqwest::Client> = OnceLock::new();
    CLIENT
        .get_or_init(|| {
            reqwest::Client::builder()
                .pool_max_idle_per_host(0)
                .build()
                .expect("a plain HTTP client builds")
        })
        .clone()
}
