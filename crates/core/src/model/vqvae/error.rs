//! The error type of every fallible VQ-VAE operation.

use std::path::PathBuf;

use candle_core::DType;

/// Everything that can go wrong when configuring, loading or running the VQ-VAE.
#[derive(Debug, thiserror::Error)]
pub enum VqVaeError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("invalid VQ-VAE config: {0}")]
    Config(String),
    #[error("a decode window for frames from {start} on reached a stream at frame {emitted}")]
    WindowOutOfOrder { start: usize, emitted: usize },
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot parse {path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("unsupported checkpoint {0} (expected a .pth/.pt or .safetensors file)")]
    UnsupportedCheckpoint(PathBuf),
    #[error("cannot read checkpoint {path}: {source}")]
    Checkpoint {
        path: PathBuf,
        source: candle_core::Error,
    },
    #[error("tensor `{name}` is missing from the checkpoint")]
    MissingTensor { name: String },
    #[error("tensor `{name}` has shape {got:?}, the config expects {expected:?}")]
    ShapeMismatch {
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
    },
    #[error(
        "unexpected tensor `{name}`: the checkpoint does not match the config (depth, down_t?)"
    )]
    UnexpectedTensor { name: String },
    #[error("cannot load weights `{name}`: {source}")]
    Weight {
        name: String,
        source: candle_core::Error,
    },
    #[error("code {code} is out of range: the codebook has {nb_code} entries")]
    CodeOutOfRange { code: i64, nb_code: usize },
    #[error("codes must be an integer tensor (u8, u32 or i64), got {0:?}")]
    CodeDtype(DType),
    #[error("expected {expected} features per frame, got {got}")]
    WrongWidth { expected: usize, got: usize },
    #[error("expected a tensor of shape {expected}, got {got:?}")]
    WrongShape {
        expected: &'static str,
        got: Vec<usize>,
    },
    #[error("{what} has length {got}, at least {min} is needed")]
    TooShort {
        what: &'static str,
        got: usize,
        min: usize,
    },
    #[error("{0} contains NaN or infinite values")]
    NonFinite(&'static str),
    #[error("normaliser std must be strictly positive")]
    NonPositiveStd,
}
