//! What every HTTP request passes before a handler: the API key ([`crate::server::auth`]) and
//! the browser origin.
//!
//! Origins: with no `--cors-origin`, a request that carries an `Origin` header (only browsers
//! send one) and is not a plain read (GET, HEAD) is refused 403 `origin_not_allowed`. A
//! multipart POST is a "simple" request that browsers send without a CORS pre-flight, so
//! without this check any web page could make its visitors' browsers run inference. With
//! `--cors-origin`, the listed origins (or `*`) get CORS headers (tower-http's `CorsLayer`)
//! and pass; other origins are refused the same way.
//!
//! A request whose origin is the server itself (`Origin` is `http://` or `https://` and the
//! request's own `Host`) passes: that is the page at `/ui` calling the API. This does not stop
//! DNS rebinding (a hostile name pointed at the server is its own origin too); a server that
//! browsers can reach should have `--api-keys-file`, which the page asks for.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tower_http::cors::{AllowOrigin, CorsLayer};

use crate::server::auth::needs_key;
use crate::server::error::{ApiError, ErrorKind};
use crate::server::service::Service;

/// Refuses a request without a valid key (when keys are configured) and with an origin that
/// is not allowed.
pub async fn check(State(svc): State<Arc<Service>>, req: Request, next: Next) -> Response {
    if let Some(origin) = req.headers().get(header::ORIGIN)
        && !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS)
        && !allowed(&svc.config.ops.cors_origins, origin)
        && !same_origin(origin, &req)
    {
        return ApiError::new(
            ErrorKind::OriginNotAllowed,
            format!(
                "requests from origin {:?} are not allowed (--cors-origin)",
                String::from_utf8_lossy(origin.as_bytes())
                    .chars()
                    .take(100)
                    .collect::<String>()
            ),
        )
        .into_response();
    }
    if let Some(keys) = &svc.keys
        && req.method() != Method::OPTIONS
        && needs_key(req.uri().path())
    {
        let value = req.headers().get(header::AUTHORIZATION);
        if let Err(refusal) = keys.check(value.map(|v| v.as_bytes())) {
            svc.metrics
                .auth_failures
                .with_label_values(&["http", refusal.label()])
                .inc();
            let mut r = refusal.error().into_response();
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            return r;
        }
    }
    next.run(req).await
}

/// Whether `origin` is the server the request was sent to (its `Host`, or the HTTP/2
/// `:authority`).
fn same_origin(origin: &HeaderValue, req: &Request) -> bool {
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .or_else(|| req.uri().authority().map(|a| a.as_str()));
    let (Some(host), Ok(origin)) = (host, origin.to_str()) else {
        return false;
    };
    ["http://", "https://"]
        .iter()
        .any(|scheme| origin.strip_prefix(scheme) == Some(host))
}

fn allowed(origins: &[String], origin: &HeaderValue) -> bool {
    origins
        .iter()
        .any(|o| o == "*" || o.as_bytes() == origin.as_bytes())
}

/// CORS headers for the allowed origins; `None` when none are (no CORS headers at all).
pub fn cors(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST])
            .allow_headers([
                header::AUTHORIZATION,
                header::CONTENT_TYPE,
                crate::server::http::handlers::REQUEST_TIMEOUT,
                crate::server::request_id::REQUEST_ID,
            ])
            .expose_headers([
                crate::server::http::handlers::MODEL_VERSION,
                crate::server::request_id::REQUEST_ID,
            ])
            .max_age(std::time::Duration::from_secs(600)),
    )
}
