//! Operating it on a fleet: keys, TLS, the admin port, CORS, reloads.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use crate::server::error::StartError;

/// Operating it on a fleet: keys, TLS, the admin port, CORS, reloads.
#[derive(Debug, Clone, Args)]
pub struct OpsArgs {
    /// A file of API keys, one per line (# starts a comment). When set, every call but the
    /// health probes needs `Authorization: Bearer KEY` (HTTP) or `authorization` metadata
    /// (gRPC). Read again on SIGHUP.
    #[arg(long, env = "FISHEYEDET_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,
    /// PEM certificate chain: HTTPS and gRPC over TLS on both ports (with --tls-key). Read again
    /// on SIGHUP and when the files change.
    #[arg(long, env = "FISHEYEDET_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "FISHEYEDET_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA certificates: clients must present a certificate they signed (mutual TLS).
    #[arg(long, env = "FISHEYEDET_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// Admin listen address (e.g. 127.0.0.1:9090): `/metrics`, `POST /admin/reload` and
    /// `GET /admin/models`, with no key and no TLS. When set, the public port no longer serves
    /// `/metrics`. Off by default.
    #[arg(long, env = "FISHEYEDET_ADMIN")]
    pub admin: Option<SocketAddr>,
    /// Serve gRPC server reflection (grpcurl without .proto files).
    #[arg(long, env = "FISHEYEDET_GRPC_REFLECTION", default_value_t = true, action = clap::ArgAction::Set)]
    pub grpc_reflection: bool,
    /// A browser origin allowed to call the HTTP API (repeatable, or comma-separated in the
    /// variable; `*` for any). Off by default: no CORS headers, and a request whose `Origin`
    /// is not allowed is refused (403), so a web page cannot make a browser run inference.
    #[arg(
        long = "cors-origin",
        env = "FISHEYEDET_CORS_ORIGINS",
        value_delimiter = ','
    )]
    pub cors_origins: Vec<String>,
    /// Poll --models every --watch-interval-s and reload what was added, changed or removed.
    #[arg(long, env = "FISHEYEDET_WATCH_MODELS")]
    pub watch_models: bool,
    /// Seconds between polls of --watch-models.
    #[arg(long, env = "FISHEYEDET_WATCH_INTERVAL_S", default_value_t = 5.0)]
    pub watch_interval_s: f64,
}

/// [`OpsArgs`], validated.
#[derive(Debug, Clone, Default)]
pub struct OpsConfig {
    pub api_keys_file: Option<PathBuf>,
    pub tls: Option<TlsFiles>,
    pub admin: Option<SocketAddr>,
    pub grpc_reflection: bool,
    pub cors_origins: Vec<String>,
    /// Poll interval of --watch-models.
    pub watch_models: Option<Duration>,
}

/// The TLS files.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    pub client_ca: Option<PathBuf>,
}

impl OpsArgs {
    pub(super) fn validate(self) -> Result<OpsConfig, StartError> {
        let bad = |m: String| Err(StartError::Config(m));
        for o in &self.cors_origins {
            let ok = o == "*"
                || ((o.starts_with("http://") || o.starts_with("https://"))
                    && !o.ends_with('/')
                    && o.split("://")
                        .nth(1)
                        .is_some_and(|h| !h.is_empty() && !h.contains('/'))
                    && axum::http::HeaderValue::from_str(o).is_ok());
            if !ok {
                return bad(format!(
                    "--cors-origin {o:?} must be * or scheme://host[:port] (no path, no trailing /)"
                ));
            }
        }
        if !(self.watch_interval_s.is_finite() && (0.1..=3600.0).contains(&self.watch_interval_s)) {
            return bad(format!(
                "--watch-interval-s must be 0.1..=3600, got {}",
                self.watch_interval_s
            ));
        }
        let tls = match (self.tls_cert, self.tls_key) {
            (Some(cert), Some(key)) => Some(TlsFiles {
                cert,
                key,
                client_ca: self.tls_client_ca,
            }),
            _ => None,
        };
        Ok(OpsConfig {
            api_keys_file: self.api_keys_file,
            tls,
            admin: self.admin,
            grpc_reflection: self.grpc_reflection,
            cors_origins: self.cors_origins,
            watch_models: self
                .watch_models
                .then(|| Duration::from_secs_f64(self.watch_interval_s)),
        })
    }
}
