//! The playground and the interactive API reference: static files embedded in the binary at
//! build time (`web/`), so both work offline and behind a firewall.

use axum::extract::Path;
use axum::http::header;
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::get;
use axum::Router;
use rust_embed::Embed;

#[derive(Embed)]
#[folder = "web/"]
#[exclude = "README.md"]
struct Assets;

/// `/`, `/playground/…` and `/docs/…`.
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route("/", get(|| async { Redirect::permanent("/playground/") }))
        .route(
            "/playground",
            get(|| async { Redirect::permanent("/playground/") }),
        )
        .route(
            "/playground/",
            get(|| async { asset("playground", "index.html") }),
        )
        .route(
            "/playground/{file}",
            get(|Path(file): Path<String>| async move { asset("playground", &file) }),
        )
        .route("/docs", get(|| async { Redirect::permanent("/docs/") }))
        .route("/docs/", get(|| async { asset("docs", "index.html") }))
        .route(
            "/docs/{file}",
            get(|Path(file): Path<String>| async move { asset("docs", &file) }),
        )
}

fn asset(folder: &str, file: &str) -> Response {
    match Assets::get(&format!("{folder}/{file}")) {
        Some(content) => (
            [
                (header::CONTENT_TYPE, content_type(file)),
                (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            content.data,
        )
            .into_response(),
        None => crate::error::ApiError::NotFound(format!("no file {file:?} in /{folder}/"))
            .into_response(),
    }
}

/// Browsers run ES modules only when served as JavaScript.
fn content_type(file: &str) -> &'static str {
    match file.rsplit_once('.').map(|(_, ext)| ext) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("png") => "image/png",
        Some("svg") => "image/svg+xml",
        _ => "text/plain; charset=utf-8",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::StatusCode;

    #[test]
    fn every_embedded_file_has_a_known_type() {
        let files: Vec<_> = Assets::iter().collect();
        assert!(
            files.iter().any(|f| f == "playground/index.html"),
            "{files:?}"
        );
        assert!(files.iter().any(|f| f == "docs/index.html"), "{files:?}");
        for file in files {
            let name = file.rsplit('/').next().unwrap();
            let typed = content_type(name);
            let licence = name.starts_with("LICENSE") || name == "NOTICE";
            assert!(
                licence || typed != "text/plain; charset=utf-8" || name.ends_with(".txt"),
                "{file} has no content type"
            );
        }
    }

    #[test]
    fn unknown_files_are_not_found() {
        assert_eq!(
            asset("playground", "missing.js").status(),
            StatusCode::NOT_FOUND
        );
        assert_eq!(
            asset("docs", "../Cargo.toml").status(),
            StatusCode::NOT_FOUND
        );
    }
}
