//! Refused bodies are read and discarded before the refusal is sent, so HTTP/2 clients
//! receive it (nginx's "lingering close" does the same for HTTP/1).
//!
//! A refusal made before the body is read (401, 403, 404, 413, 429, 503) ends the stream
//! while the client is still uploading. Over HTTP/2 hyper then sends the answer and a
//! RST_STREAM, which RFC 9113 §8.1 allows. curl and httpx see their upload cut, though, and drop
//! the answer: the client gets a broken stream instead of the JSON error. So when an HTTP/2
//! answer is ready and the request body has not been read to its end, the rest of it is read
//! and thrown away first. This costs at most `--refused-body-drain-bytes` (default 64 MiB) and
//! `--refused-body-drain-s` (default 5 s) per request. A body declared larger than that budget
//! is not read at all, and a body still arriving when the budget runs out is cut. Either way
//! the answer is sent at once, as before. Nothing read is kept: the memory cost is one frame.
//! HTTP/1.1 clients get the early answer already (and curl, waiting for `100 Continue`, has not
//! sent the body at all), but hyper closes such a connection after the answer, without saying
//! so: a client that pooled it sent its next request into the closing socket and saw it cut
//! (reqwest's `IncompleteMessage`, 1 run in 3 of tests/raw_frames.rs). So an HTTP/1 answer
//! given while the request body is unread says `Connection: close`.
//!
//! The function is hand-written: tower-http has no layer that drains an unread body after the
//! inner service answered.

use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{Request, State};
use axum::http::{StatusCode, Version};
use axum::middleware::Next;
use axum::response::Response;
use http_body::{Body as _, Frame, SizeHint};
use http_body_util::BodyExt;

use crate::server::http::handlers::declared_length;
use crate::server::service::Service;

/// The request body, shared between the handler (which may read it or drop it) and this
/// layer (which drains what is left).
struct Shared(Arc<Mutex<Option<Body>>>);

fn lock(slot: &Mutex<Option<Body>>) -> MutexGuard<'_, Option<Body>> {
    slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl http_body::Body for Shared {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let mut slot = lock(&self.0);
        let Some(body) = slot.as_mut() else {
            return Poll::Ready(None);
        };
        let polled = Pin::new(body).poll_frame(cx);
        if let Poll::Ready(None) = polled {
            *slot = None; // read to the end: nothing to drain
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        lock(&self.0).as_ref().is_none_or(|b| b.is_end_stream())
    }

    fn size_hint(&self) -> SizeHint {
        lock(&self.0)
            .as_ref()
            .map_or_else(|| SizeHint::with_exact(0), |b| b.size_hint())
    }
}

/// The drain budget of one refused body.
#[derive(Debug, Clone, Copy)]
pub struct Budget {
    pub bytes: u64,
    pub time: Duration,
}

/// Runs the request, then reads what its handler left of an HTTP/2 body (within the budget)
/// before the answer goes out; an HTTP/1 answer with the body unread closes the connection.
pub async fn drain_unread(State(svc): State<Arc<Service>>, req: Request, next: Next) -> Response {
    let http2 = req.version() == Version::HTTP_2;
    let budget = svc.config.conn.refused_body_drain;
    let declared = declared_length(req.headers());
    let (parts, body) = req.into_parts();
    let slot = Arc::new(Mutex::new(Some(body)));
    let mut res = next
        .run(Request::from_parts(parts, Body::new(Shared(slot.clone()))))
        .await;
    let left = lock(&slot).take();
    let Some(body) = left else {
        return res;
    };
    if !http2 {
        if !body.is_end_stream() {
            res.headers_mut().insert(
                axum::http::header::CONNECTION,
                axum::http::HeaderValue::from_static("close"),
            );
        }
        return res;
    }
    // A client too slow to send its body in time would only be waited for again.
    if body.is_end_stream()
        || res.status() == StatusCode::REQUEST_TIMEOUT
        || declared.is_some_and(|n| n > budget.bytes)
    {
        return res;
    }
    let drained = tokio::time::timeout(budget.time, discard(body, budget.bytes)).await;
    if !matches!(drained, Ok(true)) {
        tracing::debug!("a refused HTTP/2 body was cut at the drain budget");
    }
    res
}

/// Reads `body` to its end, discarding it; false when it is longer than `max` bytes or fails.
async fn discard(mut body: Body, max: u64) -> bool {
    let mut seen = 0u64;
    while let Some(frame) = body.frame().await {
        let Ok(frame) = frame else {
            return false;
        };
        if let Some(data) = frame.data_ref() {
            seen += data.len() as u64;
            if seen > max {
                return false;
            }
        }
    }
    true
}
