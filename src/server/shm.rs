//! System shared memory (the v2 protocol's `system_shared_memory` extension, as Triton has it):
//! a client on the same host puts its frames in a POSIX shared-memory object, registers it
//! under a name, and then names the region in its infer requests instead of sending the
//! bytes. Transport-neutral: `http/v2.rs` and `grpc/v2.rs` call [`SharedMemory`].
//!
//! - A key is a POSIX shm name (`/frames`, as tritonclient's `shared_memory` utilities make
//!   them): it is opened as `/dev/shm/frames`, read-only, never following a symbolic link, and
//!   only if it is a regular file. Keys with other slashes, `.` or `..` are refused.
//! - The registered part (offset, byte_size) must lie within the object; at most
//!   [`ShmLimits::max_regions`] regions and [`ShmLimits::max_bytes`] registered bytes in all.
//! - An input that names a region is read from the object with `pread` at the region's offset,
//!   bounds-checked on every request. Not a memory map: a client that truncates its object
//!   after registering it would make a read of a mapped page past the end raise SIGBUS and kill
//!   the server; a `pread` of a truncated object comes back short, and that request alone is
//!   refused. The cost is one copy of the frames, kept small: raw frames are read one at a
//!   time ([`ShmPart`]) on the thread that preprocesses them, right before, into a reused
//!   buffer ([`Pooled`]), so the copy is still in cache when it is read and no fresh pages are
//!   zeroed and faulted in for it (reading a four-camera set up front cost more than the
//!   preprocessing itself).
//! - Unregistering (or shutting down) closes the object; a request that has read its bytes
//!   goes on with them.

use std::collections::BTreeMap;
use std::os::unix::fs::{FileExt, OpenOptionsExt};
use std::sync::{Arc, Mutex};

use bytes::Bytes;

use crate::server::error::{ApiError, ErrorKind};

/// Where shared-memory objects live (Linux's tmpfs for `shm_open`).
pub const SHM_DIR: &str = "/dev/shm";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShmLimits {
    pub max_regions: usize,
    pub max_bytes: u64,
}

impl Default for ShmLimits {
    fn default() -> Self {
        ShmLimits {
            max_regions: 64,
            max_bytes: 4 << 30,
        }
    }
}

/// A registered region, as its status reports it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RegionStatus {
    pub name: String,
    pub key: String,
    pub offset: u64,
    pub byte_size: u64,
}

struct Region {
    status: RegionStatus,
    file: Arc<std::fs::File>,
}

#[derive(Default)]
pub struct SharedMemory {
    limits: ShmLimits,
    regions: Mutex<BTreeMap<String, Region>>,
}

fn err(kind: ErrorKind, message: String) -> ApiError {
    ApiError::new(kind, message)
}

fn short(s: &str) -> String {
    s.chars().take(64).collect()
}

/// A checked part of a registered region, read when its bytes are needed ([`ShmPart::read`]).
/// It holds the object open: unregistering the region does not cut a request short.
#[derive(Clone)]
pub struct ShmPart {
    region: String,
    file: Arc<std::fs::File>,
    start: u64,
    len: usize,
}

impl std::fmt::Debug for ShmPart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ShmPart({:?}, {}+{})", self.region, self.start, self.len)
    }
}

impl ShmPart {
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The `i`-th of `n` equal parts (`len` divisible by `n`, checked by the caller).
    pub fn split(&self, i: usize, n: usize) -> ShmPart {
        let len = self.len / n.max(1);
        ShmPart {
            start: self.start + (i * len) as u64,
            len,
            ..self.clone()
        }
    }

    /// Reads the part (one `pread`) into a reused buffer.
    pub fn read(&self) -> Result<Pooled, ApiError> {
        let mut buf = Pooled(take_buffer(self.len));
        self.read_into(&mut buf.0)?;
        Ok(buf)
    }

    fn read_into(&self, buf: &mut [u8]) -> Result<(), ApiError> {
        self.file.read_exact_at(buf, self.start).map_err(|e| {
            err(
                ErrorKind::InvalidRequest,
                format!(
                    "region {:?}: its object no longer holds bytes {}..{}: {e}",
                    short(&self.region),
                    self.start,
                    self.start + self.len as u64
                ),
            )
        })
    }
}

/// Buffers kept for [`ShmPart::read`]: at most this many, each at most [`POOL_MAX_BYTES`].
const POOL_BUFFERS: usize = 16;
const POOL_MAX_BYTES: usize = 32 << 20;
static POOL: Mutex<Vec<Vec<u8>>> = Mutex::new(Vec::new());

fn take_buffer(len: usize) -> Vec<u8> {
    let mut pool = POOL.lock().unwrap_or_else(|p| p.into_inner());
    // The smallest kept buffer that fits, else a new one.
    let best = (0..pool.len())
        .filter(|&i| pool[i].capacity() >= len)
        .min_by_key(|&i| pool[i].capacity());
    let mut buf = best.map(|i| pool.swap_remove(i)).unwrap_or_default();
    drop(pool);
    buf.resize(len, 0);
    buf
}

/// Bytes read from a region, in a buffer that goes back to the pool when dropped.
pub struct Pooled(Vec<u8>);

impl std::fmt::Debug for Pooled {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Pooled({} bytes)", self.0.len())
    }
}

impl std::ops::Deref for Pooled {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.0
    }
}

impl Drop for Pooled {
    fn drop(&mut self) {
        let buf = std::mem::take(&mut self.0);
        if buf.capacity() <= POOL_MAX_BYTES {
            let mut pool = POOL.lock().unwrap_or_else(|p| p.into_inner());
            if pool.len() < POOL_BUFFERS {
                pool.push(buf);
            }
        }
    }
}

impl SharedMemory {
    pub fn new(limits: ShmLimits) -> SharedMemory {
        SharedMemory {
            limits,
            regions: Mutex::default(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, Region>> {
        // A panic while holding the lock leaves the map as it was: keep using it.
        self.regions.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Maps `byte_size` bytes at `offset` of the object `key` under `name`.
    pub fn register(
        &self,
        name: &str,
        key: &str,
        offset: u64,
        byte_size: u64,
    ) -> Result<(), ApiError> {
        let bad = |m: String| err(ErrorKind::InvalidParameter, m);
        if name.is_empty() || name.len() > 64 || !name.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(bad(format!(
                "region name {:?}: 1 to 64 printable ASCII characters",
                short(name)
            )));
        }
        let file = key.trim_start_matches('/');
        if file.is_empty()
            || file.len() > 255
            || file.contains('/')
            || file == "."
            || file == ".."
            || file.contains('\0')
        {
            return Err(bad(format!(
                "key {:?} is not a POSIX shared-memory name (\"/name\", no other slash)",
                short(key)
            )));
        }
        if byte_size == 0 {
            return Err(bad(format!("region {name:?}: byte_size must be positive")));
        }
        {
            let regions = self.lock();
            if regions.contains_key(name) {
                return Err(err(
                    ErrorKind::InvalidRequest,
                    format!("region {name:?} is already registered; unregister it first"),
                ));
            }
            let mapped: u64 = regions.values().map(|r| r.status.byte_size).sum();
            if regions.len() >= self.limits.max_regions
                || mapped.saturating_add(byte_size) > self.limits.max_bytes
            {
                return Err(err(
                    ErrorKind::QueueFull,
                    format!(
                        "shared memory is full: {} regions, {mapped} bytes registered (limits {} regions, {} bytes)",
                        regions.len(),
                        self.limits.max_regions,
                        self.limits.max_bytes
                    ),
                ));
            }
        }
        let path = std::path::Path::new(SHM_DIR).join(file);
        let f = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(&path)
            .map_err(|e| {
                bad(format!(
                    "key {key:?}: cannot open the shared-memory object: {e}"
                ))
            })?;
        let meta = f.metadata().map_err(|e| bad(format!("key {key:?}: {e}")))?;
        if !meta.is_file() {
            return Err(bad(format!("key {key:?} is not a shared-memory object")));
        }
        let end = offset.checked_add(byte_size).filter(|e| *e <= meta.len()).ok_or_else(|| {
            bad(format!(
                "region {name:?}: offset {offset} + byte_size {byte_size} is past the object's {} bytes",
                meta.len()
            ))
        })?;
        if usize::try_from(end - offset).is_err() {
            return Err(bad("byte_size is too large".into()));
        }
        let mut regions = self.lock();
        if regions.contains_key(name) {
            return Err(err(
                ErrorKind::InvalidRequest,
                format!("region {name:?} is already registered; unregister it first"),
            ));
        }
        regions.insert(
            name.to_string(),
            Region {
                status: RegionStatus {
                    name: name.to_string(),
                    key: key.to_string(),
                    offset,
                    byte_size,
                },
                file: Arc::new(f),
            },
        );
        Ok(())
    }

    /// Unregisters `name`, or every region when `name` is empty. Unknown names are not an
    /// error (as Triton does).
    pub fn unregister(&self, name: &str) {
        let mut regions = self.lock();
        if name.is_empty() {
            regions.clear();
        } else {
            regions.remove(name);
        }
    }

    /// The status of `name`, or of every region when `name` is empty.
    pub fn status(&self, name: &str) -> Result<Vec<RegionStatus>, ApiError> {
        let regions = self.lock();
        if name.is_empty() {
            return Ok(regions.values().map(|r| r.status.clone()).collect());
        }
        regions
            .get(name)
            .map(|r| vec![r.status.clone()])
            .ok_or_else(|| {
                err(
                    ErrorKind::NotFound,
                    format!("no shared-memory region {:?}", short(name)),
                )
            })
    }

    /// The part of region `name` at `offset` (relative to the region), `byte_size` long,
    /// checked against the region; its bytes are read later ([`ShmPart::read`]).
    pub fn part(&self, name: &str, offset: u64, byte_size: u64) -> Result<ShmPart, ApiError> {
        let regions = self.lock();
        let r = regions.get(name).ok_or_else(|| {
            err(
                ErrorKind::InvalidRequest,
                format!("no shared-memory region {:?} is registered", short(name)),
            )
        })?;
        let end = offset
            .checked_add(byte_size)
            .filter(|e| *e <= r.status.byte_size)
            .ok_or_else(|| {
                err(
                    ErrorKind::InvalidRequest,
                    format!(
                        "shared_memory_offset {offset} + shared_memory_byte_size {byte_size} is past region {name:?}'s {} bytes",
                        r.status.byte_size
                    ),
                )
            })?;
        let len = usize::try_from(end - offset).map_err(|_| {
            err(
                ErrorKind::InvalidRequest,
                "shared_memory_byte_size is too large".into(),
            )
        })?;
        Ok(ShmPart {
            region: name.to_string(),
            file: r.file.clone(),
            start: r.status.offset + offset,
            len,
        })
    }

    /// `byte_size` bytes at `offset` within region `name` (offsets relative to the region),
    /// read now.
    pub fn read(&self, name: &str, offset: u64, byte_size: u64) -> Result<Bytes, ApiError> {
        let part = self.part(name, offset, byte_size)?;
        let mut buf = vec![0u8; part.len];
        part.read_into(&mut buf)?;
        Ok(Bytes::from(buf))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use crate::server::shm::{SHM_DIR, SharedMemory, ShmLimits};

    #[test]
    fn regions_are_checked_when_registered_and_on_every_read() {
        let tag = std::process::id();
        let file = format!("fisheyedet_unit_{tag}");
        let path = std::path::Path::new(SHM_DIR).join(&file);
        std::fs::write(&path, (0..=255u8).cycle().take(10_000).collect::<Vec<u8>>()).unwrap();
        let link = std::path::Path::new(SHM_DIR).join(format!("fisheyedet_unit_link_{tag}"));
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink("/etc/hostname", &link).unwrap();
        let shm = SharedMemory::new(ShmLimits {
            max_regions: 2,
            max_bytes: 9_000,
        });
        let key = format!("/{file}");
        shm.register("a", &key, 100, 4000).unwrap();
        assert_eq!(&shm.read("a", 0, 3).unwrap()[..], &[100, 101, 102]);
        let refused = |name: &str, key: &str, offset: u64, size: u64| {
            shm.register(name, key, offset, size).unwrap_err().message
        };
        assert!(refused("a", &key, 0, 10).contains("already registered"));
        assert!(refused("b", &key, 9_000, 1_001).contains("past the object's 10000 bytes"));
        assert!(refused("b", &key, 0, 0).contains("positive"));
        assert!(refused("b", "/../etc/passwd", 0, 10).contains("not a POSIX shared-memory name"));
        assert!(refused("b", "/a/b", 0, 10).contains("not a POSIX shared-memory name"));
        assert!(refused("", &key, 0, 10).contains("region name"));
        let link_key = format!("/fisheyedet_unit_link_{tag}");
        assert!(
            refused("b", &link_key, 0, 1).contains("cannot open"),
            "a symbolic link is never followed"
        );
        assert!(refused("b", "/no_such_object_here", 0, 1).contains("cannot open"));
        assert!(refused("b", &key, 0, 6_000).contains("shared memory is full"));
        shm.register("b", &key, 0, 5_000).unwrap();
        assert!(refused("c", &key, 0, 1).contains("shared memory is full"));
        // Reads are bounded by the region, and bytes read outlive their region's unregistering.
        assert!(
            shm.read("a", 3_999, 2)
                .unwrap_err()
                .message
                .contains("past region")
        );
        assert!(
            shm.read("a", u64::MAX, 2)
                .unwrap_err()
                .message
                .contains("past region")
        );
        let held = shm.read("a", 10, 5).unwrap();
        // A part is read where it lies, into a reused buffer, and outlives its region too.
        let part = shm.part("a", 10, 10).unwrap();
        assert_eq!(
            &part.split(1, 2).read().unwrap()[..],
            &[115, 116, 117, 118, 119]
        );
        assert!(shm.part("a", 3_999, 2).is_err());
        shm.unregister("a");
        assert!(
            shm.read("a", 0, 1)
                .unwrap_err()
                .message
                .contains("no shared-memory region")
        );
        assert_eq!(&held[..], &[110, 111, 112, 113, 114]);
        assert_eq!(&part.read().unwrap()[..5], &[110, 111, 112, 113, 114]);
        // The client truncates its object under a registered region: that read is refused,
        // the server lives on (a memory map would have raised SIGBUS here).
        std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .unwrap()
            .set_len(100)
            .unwrap();
        let e = shm.read("b", 0, 5_000).unwrap_err().message;
        assert!(e.contains("no longer holds bytes 0..5000"), "{e}");
        // A part taken before the truncation, read after it (as a queued raw frame is): refused.
        let part = shm.part("b", 200, 50).unwrap();
        assert_eq!(part.split(1, 2).len(), 25);
        let e = part.split(1, 2).read().unwrap_err().message;
        assert!(e.contains("no longer holds bytes 225..250"), "{e}");
        assert_eq!(shm.status("").unwrap().len(), 1);
        assert!(shm.status("a").is_err());
        shm.unregister("");
        assert!(shm.status("").unwrap().is_empty());
        std::fs::remove_file(&path).unwrap();
        std::fs::remove_file(&link).unwrap();
    }
}
