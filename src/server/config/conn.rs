//! Connection limits: the same for HTTP and gRPC.

use std::time::Duration;

use clap::Args;

use crate::server::error::StartError;
use crate::server::http::linger::Budget;

/// Limits on connections, the same for HTTP and gRPC. The defaults let a slow but honest
/// client pass (a 1.2 MB frame set over a 1 Mbit/s uplink takes 10 s) and close what only
/// holds a connection.
#[derive(Debug, Clone, Args)]
pub struct ConnArgs {
    /// Open connections per listener (HTTP, gRPC); more are closed at once.
    #[arg(long, env = "FISHEYEDET_MAX_CONNECTIONS", default_value_t = 1024)]
    pub max_connections: usize,
    /// A connection whose client sends nothing for this long is closed (gRPC clients answer
    /// the server's keepalive pings, so an open stream is never idle).
    #[arg(long, env = "FISHEYEDET_IDLE_TIMEOUT_S", default_value_t = 120.0)]
    pub idle_timeout_s: f64,
    /// An HTTP/1 request head (request line and headers) must arrive within this time.
    #[arg(long, env = "FISHEYEDET_HEADER_READ_TIMEOUT_S", default_value_t = 10.0)]
    pub header_read_timeout_s: f64,
    /// A request body must arrive in full within this time (408 request_timeout after it).
    #[arg(long, env = "FISHEYEDET_BODY_TIMEOUT_S", default_value_t = 60.0)]
    pub body_timeout_s: f64,
    /// Request bodies being received at once, in bytes, across all connections (a body counts
    /// its Content-Length, or --max-body-bytes when it has none); past it: 429 queue_full.
    #[arg(long, env = "FISHEYEDET_MAX_INFLIGHT_BODY_BYTES", default_value_t = 512 << 20)]
    pub max_inflight_body_bytes: usize,
    /// Concurrent HTTP/2 streams per connection (gRPC and h2c).
    #[arg(long, env = "FISHEYEDET_MAX_STREAMS", default_value_t = 64)]
    pub max_streams: u32,
    /// Seconds between HTTP/2 keepalive pings (a client that does not answer within 20 s is
    /// dropped).
    #[arg(long, env = "FISHEYEDET_KEEPALIVE_S", default_value_t = 30.0)]
    pub keepalive_s: f64,
    /// An HTTP/2 request refused before its body was read (401, 403, 404, 413, 429, 503) has
    /// up to this many bytes of its body read and discarded before the answer, so that curl
    /// and httpx, whose upload would be cut, receive it. A body declared larger is not read.
    #[arg(long, env = "FISHEYEDET_REFUSED_BODY_DRAIN_BYTES", default_value_t = 64 << 20)]
    pub refused_body_drain_bytes: u64,
    /// The longest a refused HTTP/2 body is read for (the answer goes out then).
    #[arg(long, env = "FISHEYEDET_REFUSED_BODY_DRAIN_S", default_value_t = 5.0)]
    pub refused_body_drain_s: f64,
}

/// [`ConnArgs`], validated.
#[derive(Debug, Clone, Copy)]
pub struct ConnConfig {
    pub max_connections: usize,
    pub idle_timeout: Duration,
    pub header_read_timeout: Duration,
    pub body_timeout: Duration,
    pub max_inflight_body_bytes: usize,
    pub max_streams: u32,
    pub keepalive: Duration,
    /// What a refused HTTP/2 body may cost ([`crate::server::http::linger`]).
    pub refused_body_drain: Budget,
}

impl ConnArgs {
    pub(super) fn validate(&self, max_body_bytes: usize) -> Result<ConnConfig, StartError> {
        let secs = |flag: &str, v: f64| {
            if v.is_finite() && v > 0.0 && v <= 86_400.0 {
                Ok(Duration::from_secs_f64(v))
            } else {
                Err(StartError::Config(format!(
                    "--{flag} must be in (0, 86400] seconds, got {v}"
                )))
            }
        };
        if self.max_connections == 0 {
            return Err(StartError::Config(
                "--max-connections must be positive".into(),
            ));
        }
        if self.max_inflight_body_bytes < max_body_bytes {
            return Err(StartError::Config(format!(
                "--max-inflight-body-bytes ({}) must be at least --max-body-bytes ({max_body_bytes})",
                self.max_inflight_body_bytes
            )));
        }
        if self.max_streams == 0 {
            return Err(StartError::Config("--max-streams must be positive".into()));
        }
        Ok(ConnConfig {
            max_connections: self.max_connections,
            idle_timeout: secs("idle-timeout-s", self.idle_timeout_s)?,
            header_read_timeout: secs("header-read-timeout-s", self.header_read_timeout_s)?,
            body_timeout: secs("body-timeout-s", self.body_timeout_s)?,
            max_inflight_body_bytes: self.max_inflight_body_bytes,
            max_streams: self.max_streams,
            keepalive: secs("keepalive-s", self.keepalive_s)?,
            refused_body_drain: Budget {
                bytes: self.refused_body_drain_bytes,
                time: secs("refused-body-drain-s", self.refused_body_drain_s)?,
            },
        })
    }
}
