//! The page at `GET /ui`: pick a model, drop one image or a camera set, see each
//! representation's shapes (and masks on demand) over the images and the map around the car.
//! Its four files are built into the binary. They call the public API only (`/v1/models`,
//! `…/detect`, `…/frames`), send the key a user types in, and reach nothing outside the server.

use axum::Router;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Redirect, Response};
use axum::routing::get;

/// The page's files: path, content, content type.
const FILES: [(&str, &str, &str); 4] = [
    (
        "/ui",
        include_str!("ui/index.html"),
        "text/html; charset=utf-8",
    ),
    (
        "/ui/app.js",
        include_str!("ui/app.js"),
        "text/javascript; charset=utf-8",
    ),
    (
        "/ui/app.css",
        include_str!("ui/app.css"),
        "text/css; charset=utf-8",
    ),
    ("/ui/icon.svg", include_str!("ui/icon.svg"), "image/svg+xml"),
];

/// Whether `path` is one of the page's (open without a key: they hold no data).
pub fn is_page(path: &str) -> bool {
    path == "/" || FILES.iter().any(|(p, _, _)| *p == path)
}

/// Only this server's own files, and image blobs the page makes itself.
const POLICY: &str = "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob:; connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

fn file(body: &'static str, content_type: &'static str) -> Response {
    let mut r = body.into_response();
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(POLICY),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    r
}

pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    FILES.iter().fold(
        Router::new().route("/", get(|| async { Redirect::to("/ui") })),
        |router, &(path, body, content_type)| {
            router.route(path, get(move || async move { file(body, content_type) }))
        },
    )
}
