//! The HTTP server loop: hyper (HTTP/1.1 and h2, in the clear or over TLS) over
//! [`crate::server::conn`]'s bounded connections, with a TLS handshake and request-head timeout, HTTP/2 stream and keepalive limits, and graceful
//! shutdown (open connections finish their requests, then close). axum's own `serve` has no
//! knobs for these, so the loop is here (hyper-util's documented pattern).

use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;

use std::sync::Arc;

use crate::server::config::ConnConfig;
use crate::server::conn::Acceptor;
use crate::server::tls::{Io, Port, Tls};

/// Serves `router` on `acceptor`'s connections until `shutdown` resolves, then waits for the
/// open connections to finish.
pub async fn serve(
    acceptor: Acceptor,
    router: Router,
    limits: ConnConfig,
    tls: Option<Arc<Tls>>,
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
                let svc = TowerToHyperService::new(router.clone());
                let (builder, watcher, tls) = (builder.clone(), graceful.watcher(), tls.clone());
                tokio::spawn(async move {
                    let io = match tls {
                        Some(tls) => match tls.handshake(conn, Port::Http, limits.header_read_timeout).await {
                            Some(io) => io,
                            None => return,
                        },
                        None => Io::Plain(conn),
                    };
                    let peer = io.peer();
                    let c = watcher.watch(builder.serve_connection(TokioIo::new(io), svc).into_owned());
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
