//! API keys: who may call the service (compared in constant time) and how many requests each
//! key may have in flight. Probes stay open; both protocols check the same keys.

use std::path::Path;
use std::sync::{Arc, Mutex};

use subtle::ConstantTimeEq;

use crate::error::ApiError;

/// The keys a deployment accepts, with each key's count of requests in flight.
#[derive(Debug)]
pub struct ApiKeys {
    keys: Vec<Vec<u8>>,
    in_flight: Mutex<Vec<usize>>,
    /// Most requests one key may have in flight (None: no limit).
    per_key_limit: Option<usize>,
}

/// Held while a request runs; gives its slot back when dropped.
#[derive(Debug)]
pub struct KeyGuard {
    keys: Arc<ApiKeys>,
    index: usize,
}

impl Drop for KeyGuard {
    fn drop(&mut self) {
        let mut in_flight = self
            .keys
            .in_flight
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        in_flight[self.index] -= 1;
    }
}

impl ApiKeys {
    /// Keys from a file (one per line or comma separated; blank lines and `#` comments
    /// skipped) and from a list
    /// (e.g. the comma-separated `MOTIONGLOT_API_KEYS`). None when neither gives a key: the
    /// service is then open.
    pub fn load(
        file: Option<&Path>,
        listed: &[String],
        per_key_limit: Option<usize>,
    ) -> anyhow::Result<Option<Arc<Self>>> {
        let mut keys: Vec<String> = listed.iter().map(|k| k.trim().to_string()).collect();
        if let Some(path) = file {
            let text = std::fs::read_to_string(path)
                .map_err(|e| anyhow::anyhow!("API key file {}: {e}", path.display()))?;
            keys.extend(
                text.lines()
                    .filter(|l| !l.trim_start().starts_with('#'))
                    .flat_map(|l| l.split(','))
                    .map(|k| k.trim().to_string()),
            );
        }
        keys.retain(|k| !k.is_empty());
        if let Some(short) = keys.iter().find(|k| k.len() < 16) {
            anyhow::bail!(
                "API keys must be at least 16 characters (one has {})",
                short.len()
            );
        }
        if keys.is_empty() {
            return Ok(None);
        }
        Ok(Some(Arc::new(Self {
            in_flight: Mutex::new(vec![0; keys.len()]),
            keys: keys.into_iter().map(String::into_bytes).collect(),
            per_key_limit: per_key_limit.filter(|&n| n > 0),
        })))
    }

    /// Checks an `Authorization` value (`Bearer <key>`) and takes one of the key's slots.
    pub fn admit(self: &Arc<Self>, authorization: Option<&str>) -> Result<KeyGuard, ApiError> {
        let presented = authorization.ok_or_else(|| {
            ApiError::Unauthorized(
                "an API key is required: send Authorization: Bearer <key>".into(),
            )
        })?;
        let token = presented
            .strip_prefix("Bearer ")
            .or_else(|| presented.strip_prefix("bearer "))
            .ok_or_else(|| {
                ApiError::Unauthorized("the Authorization header must be Bearer <key>".into())
            })?
            .trim()
            .as_bytes();
        // Every key is compared, whichever matches, so timing does not tell which one did.
        let mut found = None;
        for (i, key) in self.keys.iter().enumerate() {
            if bool::from(key.as_slice().ct_eq(token)) {
                found = Some(i);
            }
        }
        let index =
            found.ok_or_else(|| ApiError::Unauthorized("the API key is not valid".into()))?;
        let mut in_flight = self.in_flight.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(limit) = self.per_key_limit {
            if in_flight[index] >= limit {
                return Err(ApiError::Overloaded(format!(
                    "this API key already has {limit} requests in flight; retry later"
                )));
            }
        }
        in_flight[index] += 1;
        Ok(KeyGuard {
            keys: self.clone(),
            index,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keys(limit: Option<usize>) -> Arc<ApiKeys> {
        ApiKeys::load(
            None,
            &[
                "first-key-0123456789".into(),
                "second-key-0123456789".into(),
            ],
            limit,
        )
        .unwrap()
        .unwrap()
    }

    #[test]
    fn only_listed_bearer_keys_are_admitted() {
        let keys = keys(None);
        assert!(keys.admit(Some("Bearer first-key-0123456789")).is_ok());
        assert!(keys.admit(Some("Bearer second-key-0123456789")).is_ok());
        for bad in [
            None,
            Some("first-key-0123456789"),
            Some("Bearer first-key-012345678"),
            Some("Bearer first-key-01234567890"),
            Some("Basic Zmlyc3Q="),
            Some("Bearer "),
        ] {
            assert!(
                matches!(keys.admit(bad), Err(ApiError::Unauthorized(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn a_key_holds_at_most_its_limit_of_requests() {
        let keys = keys(Some(2));
        let a = keys.admit(Some("Bearer first-key-0123456789")).unwrap();
        let _b = keys.admit(Some("Bearer first-key-0123456789")).unwrap();
        assert!(matches!(
            keys.admit(Some("Bearer first-key-0123456789")),
            Err(ApiError::Overloaded(_))
        ));
        // Other keys have their own slots; a finished request frees one.
        assert!(keys.admit(Some("Bearer second-key-0123456789")).is_ok());
        drop(a);
        assert!(keys.admit(Some("Bearer first-key-0123456789")).is_ok());
    }

    #[test]
    fn keys_come_from_a_file_and_short_keys_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("keys");
        std::fs::write(&path, "# deploy keys\nfile-key-0123456789\n\n").unwrap();
        let keys = ApiKeys::load(Some(&path), &[], None).unwrap().unwrap();
        assert!(keys.admit(Some("Bearer file-key-0123456789")).is_ok());
        assert!(ApiKeys::load(None, &["short".into()], None).is_err());
        assert!(ApiKeys::load(None, &[], None).unwrap().is_none());
    }
}

/// REST: answers 401 without a valid key; otherwise holds the key's slot until the response
/// body (a whole answer or an event stream) has been sent.
pub async fn require_key(
    axum::extract::State(keys): axum::extract::State<Arc<ApiKeys>>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    use futures_util::StreamExt;
    let authorization = request
        .headers()
        .get(axum::http::header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok());
    let guard = match keys.admit(authorization) {
        Ok(guard) => guard,
        Err(e) => return e.into_response(),
    };
    let (parts, body) = next.run(request).await.into_parts();
    let body = body.into_data_stream().map(move |chunk| {
        let _held = &guard;
        chunk
    });
    axum::response::Response::from_parts(parts, axum::body::Body::from_stream(body))
}

/// gRPC: a service that answers UNAUTHENTICATED without a valid key in the `authorization`
/// metadata, and otherwise holds the key's slot until the response stream ends.
#[derive(Debug, Clone)]
pub struct Keyed<S> {
    inner: S,
    keys: Arc<ApiKeys>,
}

impl<S> Keyed<S> {
    pub fn new(inner: S, keys: Arc<ApiKeys>) -> Self {
        Self { inner, keys }
    }
}

impl<S: tonic::server::NamedService> tonic::server::NamedService for Keyed<S> {
    const NAME: &'static str = S::NAME;
}

type GrpcRequest = http::Request<tonic::body::Body>;
type GrpcResponse = http::Response<tonic::body::Body>;

impl<S> tower::Service<GrpcRequest> for Keyed<S>
where
    S: tower::Service<GrpcRequest, Response = GrpcResponse, Error = std::convert::Infallible>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
{
    type Response = GrpcResponse;
    type Error = std::convert::Infallible;
    type Future = std::pin::Pin<
        Box<
            dyn std::future::Future<Output = Result<GrpcResponse, std::convert::Infallible>> + Send,
        >,
    >;

    fn poll_ready(
        &mut self,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: GrpcRequest) -> Self::Future {
        let authorization = request
            .headers()
            .get(http::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok());
        let admitted = self.keys.admit(authorization);
        // The clone that was made ready serves this call; a fresh clone waits for the next.
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(async move {
            let guard = match admitted {
                Ok(guard) => guard,
                Err(e) => return Ok(tonic::Status::from(e).into_http()),
            };
            let response = inner.call(request).await?;
            Ok(response.map(|body| tonic::body::Body::new(Guarded { body, guard })))
        })
    }
}

/// A response body that keeps a key's slot until it is dropped.
struct Guarded {
    body: tonic::body::Body,
    guard: KeyGuard,
}

impl http_body::Body for Guarded {
    type Data = bytes::Bytes;
    type Error = tonic::Status;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        let _held = &self.guard;
        std::pin::Pin::new(&mut self.body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.body.size_hint()
    }
}
