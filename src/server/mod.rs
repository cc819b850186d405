//! The server built on the engine: [`config`] → [`service`] (models, admission, the
//! preprocessing pool, the path of a frame set) → [`batcher`] → [`worker`] (runs the engine's
//! pipeline) → answers; [`http`] and [`grpc`] are the transports, [`error`] the one table of
//! error kinds both map, [`metrics`] the Prometheus registry. This file is `fisheyedet serve`:
//! both servers on one service, one shutdown signal for both.

pub mod auth;
pub mod batcher;
pub mod config;
pub mod conn;
pub mod error;
pub mod grpc;
pub mod http;
pub mod loadgen;
pub mod metrics;
pub mod oip;
pub mod registry;
pub mod reload;
pub mod request_id;
pub mod service;
pub mod shm;
pub mod tls;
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
use crate::server::tls::Tls;

/// A running server: HTTP and gRPC on one service and one shutdown signal.
pub struct Running {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    /// The admin port, when `--admin` is set.
    pub admin: Option<SocketAddr>,
    /// TLS on both ports, when `--tls-cert` is set.
    pub tls: Option<Arc<Tls>>,
    pub service: Arc<Service>,
    stop: watch::Sender<bool>,
    done: JoinHandle<()>,
}

impl Running {
    /// Binds the listeners (port 0 picks a free one), starts loading the models and serving.
    pub async fn start(config: ServeConfig) -> Result<Running, StartError> {
        let tls = match &config.ops.tls {
            Some(files) => Some(Arc::new(Tls::load(files).map_err(StartError::Config)?)),
            None => None,
        };
        let (http, http_addr) = listen("HTTP", config.http).await?;
        let (grpc, grpc_addr) = listen("gRPC", config.grpc).await?;
        let admin = match config.ops.admin {
            Some(a) => Some(listen("admin", a).await?),
            None => None,
        };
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
        let tls_http = tls.clone();
        let (stop, stopped) = watch::channel(false);
        let when_stopped = |mut rx: watch::Receiver<bool>| async move {
            let _ = rx.wait_for(|s| *s).await;
        };
        let router = crate::server::http::router(service.clone());
        let svc = service.clone();
        let http_stop = when_stopped(stopped.clone());
        let grpc_stop = when_stopped(stopped.clone());
        let incoming = crate::server::tls::incoming(grpc, tls.clone(), limits.header_read_timeout);
        let grpc_task = tokio::spawn(crate::server::grpc::serve(
            service.clone(),
            incoming,
            grpc_stop,
        ));
        let admin_addr = admin.as_ref().map(|(_, a)| *a);
        let admin_task = admin.map(|(l, _)| {
            let acceptor = Acceptor::new(l, "admin", 64, limits.idle_timeout, &service.metrics);
            let router = crate::server::http::admin::router(service.clone());
            tokio::spawn(crate::server::http::serve::serve(
                acceptor,
                router,
                limits,
                None,
                when_stopped(stopped.clone()),
            ))
        });
        tokio::spawn(hangups(service.clone(), tls.clone()));
        if let Some(tls) = &tls {
            tokio::spawn(crate::server::tls::watch(
                tls.clone(),
                service.metrics.clone(),
                service.stopped(),
            ));
        }
        if let Some(every) = service.config.ops.watch_models {
            tokio::spawn(crate::server::reload::watch(service.clone(), every));
        }
        let done = tokio::spawn(async move {
            crate::server::http::serve::serve(http, router, limits, tls_http, http_stop).await;
            if let Some(t) = admin_task {
                let _ = t.await;
            }
            match grpc_task.await {
                Ok(Err(e)) => tracing::error!(error = %e, "gRPC server failed"),
                Err(e) => tracing::error!(error = %e, "gRPC server task failed"),
                Ok(Ok(())) => {}
            }
            // Every connection is finished: nothing can queue more work.
            svc.close();
        });
        let admin_shown = admin_addr.map(|a| a.to_string()).unwrap_or_default();
        let tiles = service.config.tiles.to_string();
        for name in service.config.tiles.named() {
            if service.model(name).is_err() {
                tracing::warn!(
                    model = name,
                    "--tiles names a model this server does not serve (yet): its entry applies once a reload adds it"
                );
            }
        }
        tracing::info!(http = %http_addr, grpc = %grpc_addr, admin = %admin_shown, tls = tls.is_some(), tiles = %tiles, "listening");
        Ok(Running {
            http: http_addr,
            grpc: grpc_addr,
            admin: admin_addr,
            tls,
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
        // Clients' shared-memory regions are unmapped (a request still running keeps its own).
        self.service.shm.unregister("");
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

/// On SIGHUP: the models folder, the API keys and the TLS files are read again.
async fn hangups(svc: Arc<Service>, tls: Option<Arc<Tls>>) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let Ok(mut hup) = signal(SignalKind::hangup()) else {
            tracing::warn!("cannot listen for SIGHUP: reload by the admin port only");
            return;
        };
        let stopped = svc.stopped();
        tokio::pin!(stopped);
        loop {
            tokio::select! {
                got = hup.recv() => if got.is_none() { return },
                _ = &mut stopped => return,
            }
            tracing::info!("SIGHUP: reloading");
            if let Some(keys) = &svc.keys {
                match keys.reload() {
                    Ok(n) => tracing::info!(keys = n, "API keys reloaded"),
                    Err(e) => {
                        tracing::error!(error = %e, "API keys not reloaded; the keys in force stay")
                    }
                }
            }
            if let Some(tls) = &tls {
                crate::server::tls::reload(tls, &svc.metrics);
            }
            match svc.reload().await {
                Ok(r) => tracing::info!(report = ?r.models, "models reloaded"),
                Err(e) => tracing::error!(error = %e, "models not reloaded"),
            }
        }
    }
    #[cfg(not(unix))]
    let _ = (svc, tls);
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
