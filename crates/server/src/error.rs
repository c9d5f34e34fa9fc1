//! Every error the service returns, mapped to its HTTP status and its gRPC code in one place.

use axum::extract::rejection::JsonRejection;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use motionglot_core::engine::batcher::EngineError;

/// What a client is told to wait before retrying an overloaded service.
pub const RETRY_AFTER_SECONDS: u32 = 1;

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("malformed request body: {0}")]
    MalformedJson(String),
    #[error("request body too large (limit {0} bytes)")]
    PayloadTooLarge(usize),
    #[error("{0}")]
    UnsupportedMediaType(String),
    #[error("{0}")]
    Invalid(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Unauthorized(String),
    #[error("{0}")]
    Overloaded(String),
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Timeout(String),
    #[error("{0}")]
    Internal(String),
}

/// The body of every error response.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code: malformed_json, payload_too_large, unsupported_media_type,
    /// invalid_request, not_found, unauthorized, overloaded, unavailable, timeout, internal.
    pub code: &'static str,
    pub message: String,
}

/// The error responses every generation endpoint can give (for the OpenAPI document).
#[derive(utoipa::IntoResponses)]
#[allow(dead_code)]
pub enum ErrorResponses {
    #[response(status = 400, description = "Malformed JSON")]
    MalformedJson(ErrorBody),
    #[response(
        status = 401,
        description = "An API key is required (the server runs with keys) and was missing or not valid"
    )]
    Unauthorized(ErrorBody),
    #[response(status = 413, description = "Request body too large")]
    PayloadTooLarge(ErrorBody),
    #[response(status = 415, description = "Not application/json")]
    UnsupportedMediaType(ErrorBody),
    #[response(
        status = 422,
        description = "Invalid fields: empty or over-long text, non-finite numbers, wrong array shapes, unknown gait, goal outside the grid, n or lengths over the limits"
    )]
    Invalid(ErrorBody),
    #[response(
        status = 429,
        description = "The queue is full",
        headers(("Retry-After" = u32, description = "Seconds to wait before retrying"))
    )]
    Overloaded(ErrorBody),
    #[response(status = 503, description = "Not ready or draining")]
    Unavailable(ErrorBody),
    #[response(status = 504, description = "Queue wait or request deadline exceeded")]
    Timeout(ErrorBody),
}

impl ApiError {
    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::MalformedJson(_) => StatusCode::BAD_REQUEST,
            ApiError::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            ApiError::Overloaded(_) => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Timeout(_) => StatusCode::GATEWAY_TIMEOUT,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    pub fn code(&self) -> &'static str {
        match self {
            ApiError::MalformedJson(_) => "malformed_json",
            ApiError::PayloadTooLarge(_) => "payload_too_large",
            ApiError::UnsupportedMediaType(_) => "unsupported_media_type",
            ApiError::Invalid(_) => "invalid_request",
            ApiError::NotFound(_) => "not_found",
            ApiError::Unauthorized(_) => "unauthorized",
            ApiError::Overloaded(_) => "overloaded",
            ApiError::Unavailable(_) => "unavailable",
            ApiError::Timeout(_) => "timeout",
            ApiError::Internal(_) => "internal",
        }
    }

    pub fn body(&self) -> ErrorBody {
        ErrorBody {
            error: ErrorDetail {
                code: self.code(),
                message: self.to_string(),
            },
        }
    }

    /// Maps axum's JSON extractor rejections; `limit` is the configured body limit.
    pub fn from_rejection(rejection: JsonRejection, limit: usize) -> Self {
        let text = rejection.body_text();
        match rejection.status() {
            StatusCode::PAYLOAD_TOO_LARGE => ApiError::PayloadTooLarge(limit),
            StatusCode::UNSUPPORTED_MEDIA_TYPE => ApiError::UnsupportedMediaType(text),
            StatusCode::UNPROCESSABLE_ENTITY => ApiError::Invalid(text),
            _ => ApiError::MalformedJson(text),
        }
    }
}

impl From<EngineError> for ApiError {
    fn from(e: EngineError) -> Self {
        match e {
            EngineError::QueueFull(_) => ApiError::Overloaded(e.to_string()),
            EngineError::Draining => ApiError::Unavailable(e.to_string()),
            EngineError::QueueTimeout(_) | EngineError::Timeout(_) => {
                ApiError::Timeout(e.to_string())
            }
            EngineError::Invalid(_) | EngineError::TooManySamples { .. } => {
                ApiError::Invalid(e.to_string())
            }
            EngineError::Internal(_) => ApiError::Internal(e.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status().is_server_error() {
            tracing::error!(code = self.code(), "{self}");
        }
        let mut response = (self.status(), Json(self.body())).into_response();
        let headers = response.headers_mut();
        match self {
            ApiError::Overloaded(_) => {
                headers.insert(
                    axum::http::header::RETRY_AFTER,
                    axum::http::HeaderValue::from(RETRY_AFTER_SECONDS),
                );
            }
            ApiError::Unauthorized(_) => {
                headers.insert(
                    axum::http::header::WWW_AUTHENTICATE,
                    axum::http::HeaderValue::from_static("Bearer"),
                );
            }
            _ => {}
        }
        response
    }
}

impl From<ApiError> for tonic::Status {
    fn from(e: ApiError) -> Self {
        let message = e.to_string();
        match e {
            ApiError::MalformedJson(_)
            | ApiError::PayloadTooLarge(_)
            | ApiError::UnsupportedMediaType(_)
            | ApiError::Invalid(_) => tonic::Status::invalid_argument(message),
            ApiError::NotFound(_) => tonic::Status::not_found(message),
            ApiError::Unauthorized(_) => tonic::Status::unauthenticated(message),
            ApiError::Overloaded(_) => tonic::Status::resource_exhausted(message),
            ApiError::Unavailable(_) => tonic::Status::unavailable(message),
            ApiError::Timeout(_) => tonic::Status::deadline_exceeded(message),
            ApiError::Internal(_) => tonic::Status::internal(message),
        }
    }
}
