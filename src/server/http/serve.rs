//! The HTTP server loop: hyper (HTTP/1.1 and h2c) over [`crate::server::conn`]'s bounded
//! connections, with a request-head timeout, HTTP/2 stream and keepalive limits, and graceful
//! shutdown (open connections finish their requests, then close). axum's own `serve` has no
//! knobs for these, so the loop is here (hyper-util's documented pattern).

use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;

use crate::server::config::ConnConfig;
use crate::server::conn::Acceptor;

/// Serves `router` on `acceptor`'s connections until `shutdown` resolves, then waits for the
/// open connections to finish.
pub async fn serve(
    acceptor: Acceptor,
    router: Router,
    limits: ConnConfig,
    shutdown: impl std::future::Future<Output = ()>,
) {
    let mut builder = auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout)
        .max_headers(100);
    builder
        .http2()
        .timer(TokioTimer::new())
        .max_concurrent_streams(limits.max_streams)
        .keep_alive_interval(Some(limits.keepalive))
        .keep_alive_timeout(Duration::from_secs(20))
        .max_pending_accept_reset_streams(Some(20))
        .max_header_list_size(64 << 10);
    let graceful = GracefulShutdown::new();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            conn = acceptor.accept() => {
                let peer = conn.peer();
                let svc = TowerToHyperService::new(router.clone());
                let c = graceful.watch(builder.serve_connection(TokioIo::new(conn), svc).into_owned());
                tokio::spawn(async move {
                    if let Err(e) = c.await {
                        tracing::debug!(%peer, error = %e, "HTTP connection ended with an error");
                    }
                });
            }
            _ = &mut shutdown => break,
        }
    }
    drop(acceptor); // no new connections
    graceful.shutdown().await;
}
