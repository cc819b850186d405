//! Accepted TCP connections, bounded: at most `--max-connections` open per listener (more are
//! closed at once and counted), and each closed once its client has sent nothing for
//! `--idle-timeout-s` (a connection that only holds a slot, or a socket buffer, is not a
//! client). Both servers accept through here: hyper for HTTP, tonic for gRPC.
//!
//! Written by hand because neither axum nor tonic offers a connection cap or a read-idle
//! timeout; the rest of each connection is theirs.

use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use prometheus::IntGauge;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};

use crate::server::metrics::{GaugeGuard, Metrics};

/// One accepted connection: its slot under the cap, and the idle timer of its reads.
pub struct Conn {
    stream: TcpStream,
    peer: SocketAddr,
    idle: Duration,
    timer: Pin<Box<Sleep>>,
    _slot: OwnedSemaphorePermit,
    _open: GaugeGuard,
}

impl Conn {
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }
}

/// Accepts connections under a cap of `max` open at once.
pub struct Acceptor {
    listener: TcpListener,
    slots: Arc<Semaphore>,
    idle: Duration,
    open: IntGauge,
    refused: prometheus::IntCounter,
}

impl Acceptor {
    pub fn new(
        listener: TcpListener,
        protocol: &str,
        max: usize,
        idle: Duration,
        metrics: &Metrics,
    ) -> Self {
        Acceptor {
            listener,
            slots: Arc::new(Semaphore::new(max)),
            idle,
            open: metrics.connections.with_label_values(&[protocol]),
            refused: metrics.connections_refused.with_label_values(&[protocol]),
        }
    }

    /// The next connection under the cap. Over the cap, a new connection is closed at once
    /// (the client sees a reset, as from a full backlog) and the next one is awaited.
    pub async fn accept(&self) -> Conn {
        loop {
            let (stream, peer) = match self.listener.accept().await {
                Ok(s) => s,
                Err(e) => {
                    // Out of file descriptors and the like: wait a little, keep serving.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    continue;
                }
            };
            let Ok(slot) = self.slots.clone().try_acquire_owned() else {
                self.refused.inc();
                drop(stream);
                continue;
            };
            let _ = stream.set_nodelay(true);
            return Conn {
                stream,
                peer,
                idle: self.idle,
                timer: Box::pin(tokio::time::sleep(self.idle)),
                _slot: slot,
                _open: GaugeGuard::hold(&self.open),
            };
        }
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.stream).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    let next = Instant::now() + self.idle;
                    self.timer.as_mut().reset(next);
                }
                Poll::Ready(r)
            }
            Poll::Pending => match self.timer.as_mut().poll(cx) {
                Poll::Ready(()) => Poll::Ready(Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "the client sent nothing for the idle timeout",
                ))),
                Poll::Pending => Poll::Pending,
            },
        }
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

impl tonic::transport::server::Connected for Conn {
    type ConnectInfo = tonic::transport::server::TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}
