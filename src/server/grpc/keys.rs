//! The API-key check for every gRPC call but the health ones ([`crate::server::auth`]): a
//! tower layer on the whole server, since tonic's interceptors do not see the method path.

use std::sync::Arc;
use std::task::{Context, Poll};

use futures::future::BoxFuture;

use crate::server::auth::needs_key;
use crate::server::grpc::convert::status;
use crate::server::service::Service;

#[derive(Clone)]
pub struct KeyLayer(pub Arc<Service>);

impl<S> tower::Layer<S> for KeyLayer {
    type Service = KeyCheck<S>;

    fn layer(&self, inner: S) -> KeyCheck<S> {
        KeyCheck {
            inner,
            svc: self.0.clone(),
        }
    }
}

#[derive(Clone)]
pub struct KeyCheck<S> {
    inner: S,
    svc: Arc<Service>,
}

impl<S, B, R> tower::Service<axum::http::Request<B>> for KeyCheck<S>
where
    S: tower::Service<axum::http::Request<B>, Response = axum::http::Response<R>> + Send,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    R: Default + Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<'static, Result<S::Response, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: axum::http::Request<B>) -> Self::Future {
        if let Some(keys) = &self.svc.keys
            && needs_key(req.uri().path())
        {
            let value = req.headers().get(axum::http::header::AUTHORIZATION);
            if let Err(refusal) = keys.check(value.map(|v| v.as_bytes())) {
                self.svc
                    .metrics
                    .auth_failures
                    .with_label_values(&["grpc", refusal.label()])
                    .inc();
                let response = status(refusal.error()).into_http::<R>();
                return Box::pin(std::future::ready(Ok(response)));
            }
        }
        Box::pin(self.inner.call(req))
    }
}
