//! The recordings of a run and their frame sets: MCAP files (one recording each) and image
//! folders (`NNNNN_FV.png`, …; a WoodScape root's `rgb_images/`, one recording per folder).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::drive::DriveError;
use crate::drive::matcher::{Frame, MatchedSet, Matcher, Payload};
use crate::drive::mcap_in::{self, ReadReport, TopicMap};
use crate::drive::store::{self, Store};

/// One recording to process.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Its name in the outputs: the file's stem or the folder's name (unique in a run).
    pub name: String,
    pub kind: Kind,
}

#[derive(Debug, Clone)]
pub enum Kind {
    Mcap(PathBuf),
    /// An `.mcap` object in object storage (downloaded into the cache before it is read).
    Remote {
        store: Arc<Store>,
        key: String,
        size: u64,
    },
    /// A folder of `<stem>_<CAMERA>.<png|jpg|jpeg>`; sets in the order of their stems.
    Folder(PathBuf),
}

/// The recordings of `inputs`: an `.mcap` file; a folder holding `.mcap` files (each one); a
/// WoodScape root (its `rgb_images/`) or a folder of images (one recording); an object-storage
/// URL (every `.mcap` object under it). Sorted by name.
pub fn recordings(inputs: &[String]) -> Result<Vec<Recording>, DriveError> {
    let mut out = Vec::new();
    for input in inputs {
        if store::is_url(input) {
            let st = Arc::new(Store::open(input)?);
            let before = out.len();
            for (key, size) in st.list("")? {
                if key.ends_with(".mcap") {
                    out.push(Recording {
                        name: stem(Path::new(&key)),
                        kind: Kind::Remote {
                            store: st.clone(),
                            key,
                            size,
                        },
                    });
                }
            }
            if out.len() == before {
                return Err(DriveError::Input(format!(
                    "{input}: no .mcap objects there"
                )));
            }
            continue;
        }
        let input = &PathBuf::from(input);
        if input.is_file() {
            out.push(Recording {
                name: stem(input),
                kind: Kind::Mcap(input.clone()),
            });
            continue;
        }
        if !input.is_dir() {
            return Err(DriveError::Input(format!(
                "{}: no such file or folder",
                input.display()
            )));
        }
        let mut mcaps: Vec<PathBuf> = list(input)?
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "mcap") && p.is_file())
            .collect();
        mcaps.sort();
        if !mcaps.is_empty() {
            out.extend(mcaps.into_iter().map(|p| Recording {
                name: stem(&p),
                kind: Kind::Mcap(p),
            }));
            continue;
        }
        let images = input.join("rgb_images");
        let dir = if images.is_dir() {
            images
        } else {
            input.clone()
        };
        let name = input
            .canonicalize()
            .ok()
            .as_deref()
            .map(stem)
            .unwrap_or_else(|| stem(input));
        out.push(Recording {
            name,
            kind: Kind::Folder(dir),
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    if let Some(w) = out.windows(2).find(|w| w[0].name == w[1].name) {
        return Err(DriveError::Input(format!(
            "two recordings are named {:?}; rename one (names key the outputs)",
            w[0].name
        )));
    }
    Ok(out)
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .or(p.file_name())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".into())
}

fn list(dir: &Path) -> Result<Vec<PathBuf>, DriveError> {
    std::fs::read_dir(dir)
        .map_err(|e| DriveError::io(dir, e))?
        .map(|e| e.map(|e| e.path()).map_err(|e| DriveError::io(dir, e)))
        .collect()
}

/// How frames become sets.
#[derive(Debug, Clone)]
pub struct SetOptions {
    pub topics: TopicMap,
    /// Frames of one set are at most this far from its first (MCAP).
    pub tolerance_ns: i64,
    /// The frame rate that numbers a folder's sets in time (`timestamp = index / fps`).
    pub folder_fps: f64,
    /// Where a recording in object storage is downloaded to be read (and removed after).
    pub cache: PathBuf,
}

/// What reading a recording found, besides its sets.
#[derive(Debug, Clone, Default)]
pub struct SourceReport {
    pub read: ReadReport,
    /// Frames that found no set, by camera.
    pub unmatched: Vec<u64>,
}

/// The bytes a run of `rec` reads (its file, or its folder's images): a progress bar's length.
pub fn size(rec: &Recording, cameras: &[String]) -> u64 {
    match &rec.kind {
        Kind::Mcap(p) => std::fs::metadata(p).map(|m| m.len()).unwrap_or(0),
        Kind::Remote { size, .. } => *size,
        Kind::Folder(d) => folder_stems(d, cameras)
            .map(|s| {
                s.values()
                    .flatten()
                    .map(|(_, p)| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0))
                    .sum()
            })
            .unwrap_or(0),
    }
}

/// Streams the frame sets of `rec` into `on_set`, in order, until it returns false;
/// `bytes_read` counts the bytes read (a folder's images as their sets pass).
pub fn frame_sets(
    rec: &Recording,
    opts: &SetOptions,
    bytes_read: &AtomicU64,
    mut on_set: impl FnMut(MatchedSet, &Matcher) -> bool,
) -> Result<SourceReport, DriveError> {
    let cams = opts.topics.cameras.len();
    let mut go = true;
    match &rec.kind {
        Kind::Remote { store, key, .. } => {
            std::fs::create_dir_all(&opts.cache).map_err(|e| DriveError::io(&opts.cache, e))?;
            let local = opts.cache.join(format!("{}.mcap", rec.name));
            store.download(key, &local)?;
            let local_rec = Recording {
                name: rec.name.clone(),
                kind: Kind::Mcap(local.clone()),
            };
            let r = frame_sets(&local_rec, opts, bytes_read, on_set);
            let _ = std::fs::remove_file(&local);
            r
        }
        Kind::Mcap(path) => {
            let mut m = Matcher::new(cams, opts.tolerance_ns);
            let read = mcap_in::read(path, &opts.topics, bytes_read, |f| {
                for s in m.push(f) {
                    go = go && on_set(s, &m);
                }
                go
            })?;
            for s in m.finish() {
                go = go && on_set(s, &m);
            }
            Ok(SourceReport {
                read,
                unmatched: m.unmatched.clone(),
            })
        }
        Kind::Folder(dir) => {
            // Every frame of a stem has the same time: tolerance 0 makes each stem a set.
            let mut m = Matcher::new(cams, 0);
            let period = 1e9 / opts.folder_fps.max(1e-3);
            let stems = folder_stems(dir, &opts.topics.cameras)?;
            for (i, files) in stems.values().enumerate() {
                if !go {
                    break;
                }
                let t = (i as f64 * period).round() as i64;
                for (camera, path) in files {
                    let len = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
                    bytes_read.fetch_add(len, Ordering::Relaxed);
                    let f = Frame {
                        camera: *camera,
                        timestamp_ns: t,
                        payload: Payload::File(path.clone()),
                    };
                    for s in m.push(f) {
                        go = go && on_set(s, &m);
                    }
                }
            }
            for s in m.finish() {
                go = go && on_set(s, &m);
            }
            Ok(SourceReport {
                read: ReadReport::default(),
                unmatched: m.unmatched.clone(),
            })
        }
    }
}

/// The images of a folder by stem: `<stem>_<CAMERA>.<png|jpg|jpeg>` for the given cameras.
pub fn folder_stems(
    dir: &Path,
    cameras: &[String],
) -> Result<BTreeMap<String, Vec<(usize, PathBuf)>>, DriveError> {
    let mut stems: BTreeMap<String, Vec<(usize, PathBuf)>> = BTreeMap::new();
    for p in list(dir)? {
        let Some(name) = p.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some((base, ext)) = name.rsplit_once('.') else {
            continue;
        };
        if !matches!(ext.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg") {
            continue;
        }
        let Some((stem, cam)) = base.rsplit_once('_') else {
            continue;
        };
        if let Some(c) = cameras.iter().position(|c| c == cam) {
            stems.entry(stem.to_string()).or_default().push((c, p));
        }
    }
    for files in stems.values_mut() {
        files.sort();
    }
    Ok(stems)
}
