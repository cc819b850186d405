//! The server built on the engine: [`config`] → [`service`] (models, admission, the
//! preprocessing pool, the path of a frame set) → [`batcher`] → [`worker`] (runs the engine's
//! pipeline) → answers; [`http`] and [`grpc`] are the transports, [`error`] the one table of
//! error kinds both map, [`metrics`] the Prometheus registry. This file is `fisheyedet serve`:
//! both servers on one service, one shutdown signal for both.

pub mod batcher;
pub mod config;
pub mod conn;
pub mod error;
pub mod grpc;
pub mod http;
pub mod metrics;
pub mod oip;
pub mod registry;
pub mod request_id;
pub mod service;
pub mod worker;

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::server::config::ServeConfig;
use crate::server::conn::Acceptor;
use crate::server::error::StartError;
use crate::server::service::Service;

/// A running server: HTTP and gRPC on one service and one shutdown signal.
pub struct Running {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    pub service: Arc<Service>,
    stop: watch::Sender<bool>,
    done: JoinHandle<()>,
}

impl Running {
    /// Binds the listeners (port 0 picks a free one), starts loading the models and serving.
    pub async fn start(config: ServeConfig) -> Result<Running, StartError> {
        let (http, http_addr) = listen("HTTP", config.http).await?;
        let (grpc, grpc_addr) = listen("gRPC", config.grpc).await?;
        let service = Service::start(config)?;
        let limits = service.config.conn;
        let accept = |l, protocol| {
            Acceptor::new(
                l,
                protocol,
                limits.max_connections,
                limits.idle_timeout,
                &service.metrics,
            )
        };
        let (http, grpc) = (accept(http, "http"), accept(grpc, "grpc"));
        let (stop, stopped) = watch::channel(false);
        let when_stopped = |mut rx: watch::Receiver<bool>| async move {
            let _ = rx.wait_for(|s| *s).await;
        };
        let router = crate::server::http::router(service.clone());
        let svc = service.clone();
        let http_stop = when_stopped(stopped.clone());
        let grpc_stop = when_stopped(stopped);
        let grpc_task = tokio::spawn(crate::server::grpc::serve(service.clone(), grpc, grpc_stop));
        let done = tokio::spawn(async move {
            crate::server::http::serve::serve(http, router, limits, http_stop).await;
            match grpc_task.await {
                Ok(Err(e)) => tracing::error!(error = %e, "gRPC server failed"),
                Err(e) => tracing::error!(error = %e, "gRPC server task failed"),
                Ok(Ok(())) => {}
            }
            // Every connection is finished: nothing can queue more work.
            svc.close();
        });
        tracing::info!(http = %http_addr, grpc = %grpc_addr, "listening");
        Ok(Running {
            http: http_addr,
            grpc: grpc_addr,
            service,
            stop,
            done,
        })
    }

    /// Graceful shutdown: readiness turns false and new work is refused at once; accepted
    /// work completes; returns when both servers have stopped (or the timeout passed).
    pub async fn shutdown(self) {
        self.service.begin_shutdown();
        let _ = self.stop.send(true);
        let timeout = self.service.config.shutdown_timeout;
        if tokio::time::timeout(timeout, self.done).await.is_err() {
            tracing::warn!(?timeout, "shutdown timed out with work still in flight");
        }
    }
}

/// Binds `addr` (port 0 picks a free one) and says which address it got.
async fn listen(
    protocol: &'static str,
    addr: SocketAddr,
) -> Result<(TcpListener, SocketAddr), StartError> {
    let fail = |source| StartError::Listen {
        protocol,
        addr,
        source,
    };
    let l = TcpListener::bind(addr).await.map_err(fail)?;
    let got = l.local_addr().map_err(fail)?;
    Ok((l, got))
}

/// Resolves on SIGINT or SIGTERM.
pub async fn signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
