//! TLS for both ports (rustls, ring provider): HTTPS (ALPN h2 and http/1.1) and gRPC over TLS
//! (ALPN h2), with optional mutual TLS (`--tls-client-ca`: a client without a certificate
//! signed by it fails the handshake). The certificate, key and CA are read again on SIGHUP
//! and whenever one of the files changes (polled every [`POLL`]), so that cert-manager's
//! rotation needs no restart; a set of files that does not load keeps the one in force, and
//! each reload is counted in `fisheyedet_tls_reloads_total{result}`. New connections use the
//! newest certificate; open ones keep theirs.
//!
//! Handshakes run on their own tasks with the `--header-read-timeout-s` limit, so a client
//! that opens a connection and sends nothing cannot hold up the others.

use std::io;
use std::pin::Pin;
use std::sync::{Arc, RwLock};
use std::task::{Context, Poll};
use std::time::Duration;

use rustls::RootCertStore;
use rustls::ServerConfig;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::server::WebPkiClientVerifier;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio_rustls::TlsAcceptor;

use crate::server::config::TlsFiles;
use crate::server::conn::Conn;
use crate::server::registry::FileStamp;

/// How often the files are checked for a change.
pub const POLL: Duration = Duration::from_secs(10);

/// Which port a configuration is for: they differ in ALPN.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Port {
    Http,
    Grpc,
}

pub struct Tls {
    files: TlsFiles,
    http: RwLock<Arc<ServerConfig>>,
    grpc: RwLock<Arc<ServerConfig>>,
    stamps: RwLock<Vec<Option<FileStamp>>>,
}

fn read_certs(path: &std::path::Path, what: &str) -> Result<Vec<CertificateDer<'static>>, String> {
    let certs = CertificateDer::pem_file_iter(path)
        .and_then(|it| it.collect::<Result<Vec<_>, _>>())
        .map_err(|e| format!("{what} {}: {e}", path.display()))?;
    if certs.is_empty() {
        return Err(format!("{what} {}: no PEM certificates", path.display()));
    }
    Ok(certs)
}

fn build(files: &TlsFiles, port: Port) -> Result<ServerConfig, String> {
    // ring, not aws-lc-rs: it builds with cc alone (aws-lc-rs's build wants more of the
    // machine). rustls deprecates ring's provider only for its lack of post-quantum key
    // exchange; X25519 and the NIST curves are there.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let certs = read_certs(&files.cert, "--tls-cert")?;
    let key = PrivateKeyDer::from_pem_file(&files.key)
        .map_err(|e| format!("--tls-key {}: {e}", files.key.display()))?;
    let builder = ServerConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()
        .map_err(|e| format!("TLS: {e}"))?;
    let builder = match &files.client_ca {
        Some(ca) => {
            let mut roots = RootCertStore::empty();
            for c in read_certs(ca, "--tls-client-ca")? {
                roots
                    .add(c)
                    .map_err(|e| format!("--tls-client-ca {}: {e}", ca.display()))?;
            }
            let verifier = WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider)
                .build()
                .map_err(|e| format!("--tls-client-ca {}: {e}", ca.display()))?;
            builder.with_client_cert_verifier(verifier)
        }
        None => builder.with_no_client_auth(),
    };
    let mut config = builder
        .with_single_cert(certs, key)
        .map_err(|e| format!("--tls-cert and --tls-key do not make a certificate: {e}"))?;
    config.alpn_protocols = match port {
        Port::Http => vec![b"h2".to_vec(), b"http/1.1".to_vec()],
        Port::Grpc => vec![b"h2".to_vec()],
    };
    Ok(config)
}

impl Tls {
    /// Reads the files; at start, files that do not load are an error.
    pub fn load(files: &TlsFiles) -> Result<Tls, String> {
        let tls = Tls {
            http: RwLock::new(Arc::new(build(files, Port::Http)?)),
            grpc: RwLock::new(Arc::new(build(files, Port::Grpc)?)),
            stamps: RwLock::new(Self::stamps_of(files)),
            files: files.clone(),
        };
        tracing::info!(cert = %files.cert.display(), mutual = files.client_ca.is_some(), "TLS on");
        Ok(tls)
    }

    fn stamps_of(files: &TlsFiles) -> Vec<Option<FileStamp>> {
        std::iter::once(&files.cert)
            .chain(std::iter::once(&files.key))
            .chain(files.client_ca.iter())
            .map(|p| FileStamp::of(p).ok())
            .collect()
    }

    /// Whether a file changed since the last load.
    pub fn changed(&self) -> bool {
        *self.stamps.read().unwrap_or_else(|p| p.into_inner()) != Self::stamps_of(&self.files)
    }

    /// Reads the files again; on error the configuration in force stays.
    pub fn reload(&self) -> Result<(), String> {
        let stamps = Self::stamps_of(&self.files);
        // The stamps move first: a broken set is reported once, not at every poll.
        *self.stamps.write().unwrap_or_else(|p| p.into_inner()) = stamps;
        let http = build(&self.files, Port::Http)?;
        let grpc = build(&self.files, Port::Grpc)?;
        *self.http.write().unwrap_or_else(|p| p.into_inner()) = Arc::new(http);
        *self.grpc.write().unwrap_or_else(|p| p.into_inner()) = Arc::new(grpc);
        Ok(())
    }

    fn acceptor(&self, port: Port) -> TlsAcceptor {
        let l = match port {
            Port::Http => &self.http,
            Port::Grpc => &self.grpc,
        };
        TlsAcceptor::from(l.read().unwrap_or_else(|p| p.into_inner()).clone())
    }

    /// The handshake on `conn`, within `timeout`; `None` (logged) when it fails.
    pub async fn handshake(&self, conn: Conn, port: Port, timeout: Duration) -> Option<Io> {
        let peer = conn.peer();
        match tokio::time::timeout(timeout, self.acceptor(port).accept(conn)).await {
            Ok(Ok(s)) => Some(Io::Tls(Box::new(s))),
            Ok(Err(e)) => {
                tracing::debug!(%peer, error = %e, "TLS handshake failed");
                None
            }
            Err(_) => {
                tracing::debug!(%peer, "TLS handshake timed out");
                None
            }
        }
    }
}

/// A connection, plain or over TLS.
pub enum Io {
    Plain(Conn),
    Tls(Box<tokio_rustls::server::TlsStream<Conn>>),
}

impl Io {
    pub fn peer(&self) -> std::net::SocketAddr {
        match self {
            Io::Plain(c) => c.peer(),
            Io::Tls(s) => s.get_ref().0.peer(),
        }
    }
}

impl AsyncRead for Io {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match self.get_mut() {
            Io::Plain(c) => Pin::new(c).poll_read(cx, buf),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_read(cx, buf),
        }
    }
}

impl AsyncWrite for Io {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        match self.get_mut() {
            Io::Plain(c) => Pin::new(c).poll_write(cx, buf),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_write(cx, buf),
        }
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match self.get_mut() {
            Io::Plain(c) => Pin::new(c).poll_flush(cx),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_flush(cx),
        }
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match self.get_mut() {
            Io::Plain(c) => Pin::new(c).poll_shutdown(cx),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_shutdown(cx),
        }
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        match self.get_mut() {
            Io::Plain(c) => Pin::new(c).poll_write_vectored(cx, bufs),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_write_vectored(cx, bufs),
        }
    }

    fn is_write_vectored(&self) -> bool {
        match self {
            Io::Plain(c) => c.is_write_vectored(),
            Io::Tls(s) => s.is_write_vectored(),
        }
    }
}

impl tonic::transport::server::Connected for Io {
    type ConnectInfo = tonic::transport::server::TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        match self {
            Io::Plain(c) => c.connect_info(),
            Io::Tls(s) => s.get_ref().0.connect_info(),
        }
    }
}

/// Turns accepted connections into (handshaken) ones: TLS handshakes run on their own tasks,
/// so a slow one delays no other connection. For tonic's `serve_with_incoming`.
pub fn incoming(
    acceptor: crate::server::conn::Acceptor,
    tls: Option<Arc<Tls>>,
    timeout: Duration,
) -> impl futures::Stream<Item = io::Result<Io>> {
    let (tx, rx) = tokio::sync::mpsc::channel::<io::Result<Io>>(64);
    tokio::spawn(async move {
        loop {
            let conn = tokio::select! {
                c = acceptor.accept() => c,
                // The server stopped taking connections: stop accepting.
                _ = tx.closed() => return,
            };
            match &tls {
                None => {
                    if tx.send(Ok(Io::Plain(conn))).await.is_err() {
                        return;
                    }
                }
                Some(tls) => {
                    let (tls, tx) = (tls.clone(), tx.clone());
                    tokio::spawn(async move {
                        if let Some(io) = tls.handshake(conn, Port::Grpc, timeout).await {
                            let _ = tx.send(Ok(io)).await;
                        }
                    });
                }
            }
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

/// Reloads when a file changes, until `stopped` resolves.
pub async fn watch(
    tls: Arc<Tls>,
    metrics: Arc<crate::server::metrics::Metrics>,
    stopped: impl std::future::Future<Output = ()>,
) {
    tokio::pin!(stopped);
    loop {
        tokio::select! {
            _ = tokio::time::sleep(POLL) => {}
            _ = &mut stopped => return,
        }
        if tls.changed() {
            reload(&tls, &metrics);
        }
    }
}

/// One reload, logged and counted.
pub fn reload(tls: &Tls, metrics: &crate::server::metrics::Metrics) {
    match tls.reload() {
        Ok(()) => {
            metrics.tls_reloads.with_label_values(&["ok"]).inc();
            tracing::info!("TLS certificate reloaded");
        }
        Err(e) => {
            metrics.tls_reloads.with_label_values(&["failed"]).inc();
            tracing::error!(error = %e, "TLS reload failed; the certificate in force stays");
        }
    }
}
