//! Server-sent events of a streaming request: `admitted`, `tokens`, `chunk`, then `done` with
//! the full response body or `error` with an error body.

use std::convert::Infallible;
use std::time::Duration;

use axum::http::HeaderValue;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::StreamExt;
use serde::Serialize;
use serde_json::json;
use tokio_stream::wrappers::UnboundedReceiverStream;

use motionglot_core::engine::batcher::{EngineEvent, Submission};
use motionglot_core::engine::stream::MotionChunk;

use super::types::StreamEventName;
use crate::error::ApiError;
use crate::frontend::Finished;

/// Streams a submission's events; `body` turns the finished request into the `done` payload
/// (the same body the non-streaming call answers with).
pub fn events<T, B>(
    submission: Submission<T>,
    task: &'static str,
    body: fn(Finished<T>) -> B,
) -> Response
where
    T: Send + 'static,
    B: Serialize + 'static,
{
    let (id, seed) = (submission.id, submission.seed);
    let stream = UnboundedReceiverStream::new(submission.events)
        .map(move |event| -> (Event, bool) {
            match event {
                EngineEvent::Admitted { queue_time } => (
                    json_event(
                        StreamEventName::Admitted,
                        &json!({ "id": id, "seed": seed, "queue_ms": queue_time.as_secs_f64() * 1e3 }),
                    ),
                    false,
                ),
                EngineEvent::Tokens {
                    sample,
                    gait,
                    codes,
                } => (
                    json_event(
                        StreamEventName::Tokens,
                        &json!({ "sample": sample, "gait": gait.map(|g| g.name()), "tokens": codes }),
                    ),
                    false,
                ),
                EngineEvent::Chunk { sample, chunk } => (
                    json_event(StreamEventName::Chunk, &json!({ "sample": sample, "chunk": chunk_json(&chunk) })),
                    false,
                ),
                EngineEvent::Finished(report) => {
                    let finished = Finished {
                        id,
                        task,
                        seed,
                        report,
                    };
                    (json_event(StreamEventName::Done, &body(finished)), true)
                }
                EngineEvent::Failed(e) => (json_event(StreamEventName::Error, &ApiError::from(e).body()), true),
            }
        })
        .scan(false, |ended, (event, last)| {
            if *ended {
                return std::future::ready(None);
            }
            *ended = last;
            std::future::ready(Some(Ok::<_, Infallible>(event)))
        });
    let mut response = Sse::new(stream)
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(10)))
        .into_response();
    response
        .headers_mut()
        .insert("x-accel-buffering", HeaderValue::from_static("no"));
    response
}

/// A chunk as the `chunk` event carries it: frames `start_frame ..` of one sample.
fn chunk_json(chunk: &MotionChunk) -> serde_json::Value {
    match chunk {
        MotionChunk::Robot {
            start_frame,
            velocities,
            path,
            ..
        } => json!({
            "start_frame": start_frame,
            "velocities": velocities.iter().map(|v| v.to_array()).collect::<Vec<_>>(),
            "path": path.iter().map(|p| [p.x, p.y, p.heading]).collect::<Vec<_>>(),
        }),
        MotionChunk::Human {
            start_frame,
            joints,
        } => json!({ "start_frame": start_frame, "joints": joints }),
    }
}

fn json_event(name: StreamEventName, value: &impl Serialize) -> Event {
    Event::default()
        .event(name.name())
        .json_data(value)
        .unwrap_or_else(|_| {
            Event::default()
                .event(StreamEventName::Error.name())
                .data("serialisation failed")
        })
}
