//! Request ids (`x-request-id`), the same for HTTP and gRPC: a client's id is kept when it is
//! 1 to 64 of `[A-Za-z0-9._-]`, anything else is dropped and a fresh UUID is set (tower-http's
//! `SetRequestIdLayer` only fills a missing header), so a client cannot forge log fields or
//! flood the log through its header. Every response carries the id.

use axum::http::{HeaderName, Request};

pub const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

/// Whether a client's request id is kept.
pub fn valid_request_id(id: &[u8]) -> bool {
    (1..=64).contains(&id.len())
        && id
            .iter()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, b'.' | b'_' | b'-'))
}

/// Removes a client's `x-request-id` that is not [`valid_request_id`].
pub fn drop_bad_request_id<B>(mut req: Request<B>) -> Request<B> {
    if req
        .headers()
        .get(&REQUEST_ID)
        .is_some_and(|v| !valid_request_id(v.as_bytes()))
    {
        req.headers_mut().remove(&REQUEST_ID);
    }
    req
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_plain_ids_are_kept_others_dropped() {
        for ok in ["a", "req-1.2_3", &"x".repeat(64)] {
            assert!(valid_request_id(ok.as_bytes()), "{ok}");
        }
        for bad in ["", "a b", "x\" level=\"ERROR", &"x".repeat(65), "ä"] {
            assert!(!valid_request_id(bad.as_bytes()), "{bad}");
        }
    }
}
