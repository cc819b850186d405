//! API keys (`--api-keys-file`): one key per line; `Authorization: Bearer KEY` over HTTP, the
//! `authorization` metadata over gRPC. Only the keys' sha256 digests are kept, and a key is
//! compared with every digest in constant time (`subtle`), so neither a key's bytes nor its
//! length shows in the timing. Logs name a key by its fingerprint (the first 8 hex digits of
//! its digest), never the key. The file is read again on SIGHUP (key rotation without a
//! restart); a file that cannot be read then keeps the keys in force.
//!
//! Health probes stay open: Kubernetes calls them without keys.

use std::path::{Path, PathBuf};
use std::sync::RwLock;

use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use crate::server::error::{ApiError, ErrorKind};

/// Paths that need no key: the probes (HTTP, v2 REST, gRPC health, v2 gRPC liveness and
/// readiness), and the API description.
const OPEN_PATHS: &[&str] = &[
    "/health/live",
    "/health/ready",
    "/v2/health/live",
    "/v2/health/ready",
    "/openapi.json",
    "/grpc.health.v1.Health/Check",
    "/grpc.health.v1.Health/Watch",
    "/inference.GRPCInferenceService/ServerLive",
    "/inference.GRPCInferenceService/ServerReady",
];

/// Keys shorter than this are refused at start: a key is a secret, not a password.
const MIN_KEY_LEN: usize = 16;
/// Most keys in the file.
const MAX_KEYS: usize = 10_000;

/// Why a call was refused: the `reason` label of `fisheyedet_auth_failures_total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Missing,
    Wrong,
}

impl Refusal {
    pub fn label(self) -> &'static str {
        match self {
            Refusal::Missing => "missing",
            Refusal::Wrong => "wrong",
        }
    }

    pub fn error(self) -> ApiError {
        ApiError::new(
            ErrorKind::Unauthenticated,
            match self {
                Refusal::Missing => "this call needs an API key: send 'authorization: Bearer KEY'",
                Refusal::Wrong => "the API key is not valid",
            },
        )
    }
}

pub struct ApiKeys {
    path: PathBuf,
    digests: RwLock<Vec<[u8; 32]>>,
}

/// The first 8 hex digits of a key's sha256: how logs name it.
pub fn fingerprint(key: &str) -> String {
    hex8(&Sha256::digest(key.as_bytes()).into())
}

fn hex8(digest: &[u8; 32]) -> String {
    digest.iter().take(4).map(|b| format!("{b:02x}")).collect()
}

/// The keys' fingerprints, for the log.
fn fingerprints(digests: &[[u8; 32]]) -> String {
    digests.iter().map(hex8).collect::<Vec<_>>().join(",")
}

fn parse(path: &Path) -> Result<Vec<[u8; 32]>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("--api-keys-file {}: {e}", path.display()))?;
    let mut digests = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let key = line.trim();
        if key.is_empty() || key.starts_with('#') {
            continue;
        }
        if key.len() < MIN_KEY_LEN || !key.chars().all(|c| c.is_ascii_graphic()) {
            return Err(format!(
                "--api-keys-file {} line {}: a key is at least {MIN_KEY_LEN} printable ASCII characters without spaces",
                path.display(),
                i + 1
            ));
        }
        digests.push(Sha256::digest(key.as_bytes()).into());
    }
    if digests.is_empty() {
        return Err(format!(
            "--api-keys-file {} holds no keys (one per line; # starts a comment)",
            path.display()
        ));
    }
    if digests.len() > MAX_KEYS {
        return Err(format!(
            "--api-keys-file {} holds {} keys (at most {MAX_KEYS})",
            path.display(),
            digests.len()
        ));
    }
    Ok(digests)
}

impl ApiKeys {
    /// Reads the keys file; at start, an unreadable or empty file is an error.
    pub fn load(path: &Path) -> Result<ApiKeys, String> {
        let digests = parse(path)?;
        tracing::info!(keys = digests.len(), fingerprints = %fingerprints(&digests), file = %path.display(), "API keys loaded");
        Ok(ApiKeys {
            path: path.to_path_buf(),
            digests: RwLock::new(digests),
        })
    }

    /// Reads the file again; on error the keys in force stay.
    pub fn reload(&self) -> Result<usize, String> {
        let digests = parse(&self.path)?;
        let n = digests.len();
        tracing::info!(keys = n, fingerprints = %fingerprints(&digests), "API keys read again");
        *self.digests.write().unwrap_or_else(|p| p.into_inner()) = digests;
        Ok(n)
    }

    /// Checks an `authorization` value (`Bearer KEY`; the scheme in any case).
    pub fn check(&self, authorization: Option<&[u8]>) -> Result<(), Refusal> {
        let Some(value) = authorization else {
            return Err(Refusal::Missing);
        };
        let value = std::str::from_utf8(value)
            .map_err(|_| Refusal::Wrong)?
            .trim();
        let key = match value.split_once(' ') {
            Some((scheme, key)) if scheme.eq_ignore_ascii_case("bearer") => key.trim(),
            _ => return Err(Refusal::Missing),
        };
        let digest: [u8; 32] = Sha256::digest(key.as_bytes()).into();
        let digests = self.digests.read().unwrap_or_else(|p| p.into_inner());
        // Every digest is compared: the time does not tell which key (if any) matched.
        let mut found = subtle::Choice::from(0);
        for d in digests.iter() {
            found |= d.ct_eq(&digest);
        }
        if bool::from(found) {
            Ok(())
        } else {
            tracing::debug!(key = %fingerprint(key), "a call with an unknown API key");
            Err(Refusal::Wrong)
        }
    }
}

/// Whether a call to `path` needs a key.
pub fn needs_key(path: &str) -> bool {
    !OPEN_PATHS.contains(&path) && !crate::server::http::ui::is_page(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_checked_and_files_validated() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("keys");
        std::fs::write(
            &f,
            "# fleet\n0123456789abcdef-one\n\n  0123456789abcdef-two  \n",
        )
        .unwrap();
        let keys = ApiKeys::load(&f).unwrap();
        assert_eq!(keys.check(Some(b"Bearer 0123456789abcdef-one")), Ok(()));
        assert_eq!(keys.check(Some(b"bearer 0123456789abcdef-two")), Ok(()));
        assert_eq!(
            keys.check(Some(b"Bearer 0123456789abcdef-on")),
            Err(Refusal::Wrong)
        );
        assert_eq!(
            keys.check(Some(b"Basic 0123456789abcdef-one")),
            Err(Refusal::Missing)
        );
        assert_eq!(
            keys.check(Some(b"0123456789abcdef-one")),
            Err(Refusal::Missing)
        );
        assert_eq!(keys.check(None), Err(Refusal::Missing));
        assert_eq!(keys.check(Some(b"Bearer \xff\xfe")), Err(Refusal::Wrong));
        // Rotation: the old key stops working, the new one starts.
        std::fs::write(&f, "0123456789abcdef-three\n").unwrap();
        assert_eq!(keys.reload(), Ok(1));
        assert_eq!(
            keys.check(Some(b"Bearer 0123456789abcdef-one")),
            Err(Refusal::Wrong)
        );
        assert_eq!(keys.check(Some(b"Bearer 0123456789abcdef-three")), Ok(()));
        // A broken file keeps the keys in force.
        std::fs::write(&f, "short\n").unwrap();
        assert!(keys.reload().unwrap_err().contains("line 1"));
        assert_eq!(keys.check(Some(b"Bearer 0123456789abcdef-three")), Ok(()));
        std::fs::write(&f, "# nothing\n").unwrap();
        assert!(ApiKeys::load(&f).err().unwrap().contains("no keys"));
        assert_eq!(fingerprint("x").len(), 8);
        let digest: [u8; 32] = Sha256::digest(b"x").into();
        assert_eq!(fingerprints(&[digest]), fingerprint("x"));
        assert!(needs_key("/v1/models") && !needs_key("/health/ready"));
    }
}
