//! Where a run reads recordings and writes its outputs: a local folder, or object storage
//! (`s3://`, `gs://`, `az://` / `abfs://`) through the `object_store` crate, with credentials
//! and endpoints from the usual environment (`AWS_ACCESS_KEY_ID`, `AWS_ENDPOINT`,
//! `GOOGLE_SERVICE_ACCOUNT`, `AZURE_STORAGE_ACCOUNT_NAME`, …).
//!
//! The run's stages are threads, not tasks: this wraps the async store in a small runtime of
//! its own and blocks on it. A put is whole or absent (object stores by nature; the local
//! store writes a temporary file and renames it), which is what resuming relies on.

use std::path::Path as FsPath;
use std::sync::Arc;

use futures::TryStreamExt;
use object_store::path::Path;
use object_store::{ObjectStore, ObjectStoreExt, PutPayload};

use crate::drive::DriveError;

/// A location: a store and a prefix in it.
pub struct Store {
    rt: tokio::runtime::Runtime,
    inner: Arc<dyn ObjectStore>,
    prefix: Path,
    /// As given (for messages).
    pub url: String,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Store({})", self.url)
    }
}

/// Whether `s` names object storage rather than a local path.
pub fn is_url(s: &str) -> bool {
    [
        "s3://", "s3a://", "gs://", "az://", "abfs://", "abfss://", "azure://",
    ]
    .iter()
    .any(|p| s.starts_with(p))
}

impl Store {
    /// Opens `location`: an object-storage URL, or a local folder (created if missing).
    pub fn open(location: &str) -> Result<Store, DriveError> {
        let bad = |e: object_store::Error| DriveError::Input(format!("{location}: {e}"));
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("object-store")
            .enable_all()
            .build()
            .map_err(|e| DriveError::Output(format!("cannot start the storage runtime: {e}")))?;
        let (inner, prefix): (Arc<dyn ObjectStore>, Path) = if is_url(location) {
            // HTTPS through reqwest's rustls needs a process-wide provider: ring, as the server's
            // TLS uses (an error only says one is installed already). Deprecated only for its
            // lack of post-quantum key exchange (see server/tls.rs).
            #[allow(deprecated)]
            let _ = rustls::crypto::ring::default_provider().install_default();
            let url = url::Url::parse(location)
                .map_err(|e| DriveError::Input(format!("{location}: {e}")))?;
            let prefix = Path::from_url_path(url.path()).map_err(|e| bad(e.into()))?;
            let store: Arc<dyn ObjectStore> = match url.scheme() {
                "s3" | "s3a" => Arc::new(
                    object_store::aws::AmazonS3Builder::from_env()
                        .with_url(location)
                        .build()
                        .map_err(bad)?,
                ),
                "gs" => Arc::new(
                    object_store::gcp::GoogleCloudStorageBuilder::from_env()
                        .with_url(location)
                        .build()
                        .map_err(bad)?,
                ),
                _ => Arc::new(
                    object_store::azure::MicrosoftAzureBuilder::from_env()
                        .with_url(location)
                        .build()
                        .map_err(bad)?,
                ),
            };
            (store, prefix)
        } else {
            let dir = FsPath::new(location);
            std::fs::create_dir_all(dir).map_err(|e| DriveError::io(dir, e))?;
            let local = object_store::local::LocalFileSystem::new_with_prefix(dir).map_err(bad)?;
            (Arc::new(local), Path::default())
        };
        Ok(Store {
            rt,
            inner,
            prefix,
            url: location.to_string(),
        })
    }

    fn path(&self, rel: &str) -> Path {
        rel.split('/')
            .filter(|p| !p.is_empty())
            .fold(self.prefix.clone(), |p, part| p.join(part))
    }

    fn err(&self, rel: &str, e: object_store::Error) -> DriveError {
        DriveError::Output(format!("{}/{rel}: {e}", self.url.trim_end_matches('/')))
    }

    /// Writes `rel` whole.
    pub fn put(&self, rel: &str, bytes: Vec<u8>) -> Result<(), DriveError> {
        let p = self.path(rel);
        self.rt
            .block_on(self.inner.put(&p, PutPayload::from(bytes)))
            .map(|_| ())
            .map_err(|e| self.err(rel, e))
    }

    /// Reads `rel`; `None` when there is no such object.
    pub fn get(&self, rel: &str) -> Result<Option<Vec<u8>>, DriveError> {
        let p = self.path(rel);
        let r = self.rt.block_on(async {
            let g = self.inner.get(&p).await?;
            g.bytes().await
        });
        match r {
            Ok(b) => Ok(Some(b.to_vec())),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.err(rel, e)),
        }
    }

    /// The objects under `rel` (recursively), as paths relative to this location, with sizes.
    pub fn list(&self, rel: &str) -> Result<Vec<(String, u64)>, DriveError> {
        let p = self.path(rel);
        let metas: Vec<_> = self
            .rt
            .block_on(self.inner.list(Some(&p)).try_collect::<Vec<_>>())
            .or_else(|e| match e {
                object_store::Error::NotFound { .. } => Ok(Vec::new()),
                e => Err(self.err(rel, e)),
            })?;
        let base: Vec<_> = self.prefix.parts().collect();
        let mut out: Vec<(String, u64)> = metas
            .into_iter()
            .map(|m| {
                let parts: Vec<_> = m.location.parts().skip(base.len()).collect();
                let rel = parts
                    .iter()
                    .map(|p| p.as_ref())
                    .collect::<Vec<_>>()
                    .join("/");
                (rel, m.size)
            })
            .collect();
        out.sort();
        Ok(out)
    }

    /// Deletes every object under `rel`.
    pub fn delete_all(&self, rel: &str) -> Result<(), DriveError> {
        for (k, _) in self.list(rel)? {
            let p = self.path(&k);
            match self.rt.block_on(self.inner.delete(&p)) {
                Ok(()) | Err(object_store::Error::NotFound { .. }) => {}
                Err(e) => return Err(self.err(&k, e)),
            }
        }
        Ok(())
    }

    /// Streams `rel` into the local file `to` (a recording, before it is read).
    pub fn download(&self, rel: &str, to: &FsPath) -> Result<(), DriveError> {
        use std::io::Write;
        let p = self.path(rel);
        let mut f = std::fs::File::create(to).map_err(|e| DriveError::io(to, e))?;
        self.rt
            .block_on(async {
                let mut s = self.inner.get(&p).await?.into_stream();
                while let Some(chunk) = s.try_next().await? {
                    f.write_all(&chunk)
                        .map_err(|e| object_store::Error::Generic {
                            store: "local cache",
                            source: Box::new(e),
                        })?;
                }
                Ok(())
            })
            .map_err(|e| self.err(rel, e))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_local_store_puts_gets_lists_and_deletes() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path().to_str().unwrap()).unwrap();
        assert!(s.get("a/b.txt").unwrap().is_none());
        s.put("a/b.txt", b"hi".to_vec()).unwrap();
        s.put("a/c/d.txt", b"there".to_vec()).unwrap();
        assert_eq!(s.get("a/b.txt").unwrap().unwrap(), b"hi");
        assert_eq!(
            s.list("a").unwrap(),
            [("a/b.txt".to_string(), 2), ("a/c/d.txt".to_string(), 5)]
        );
        assert!(s.list("nothing").unwrap().is_empty());
        let to = dir.path().join("copy");
        s.download("a/c/d.txt", &to).unwrap();
        assert_eq!(std::fs::read(to).unwrap(), b"there");
        s.delete_all("a").unwrap();
        assert!(s.list("a").unwrap().is_empty());
        assert!(is_url("s3://bucket/x") && !is_url("/tmp/s3://"));
    }
}
