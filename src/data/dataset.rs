//! The internal instance dataset: images with their instance masks and classes. Read from a
//! COCO file (`DIR/annotations.json`, as `fisheyedet synth` and the WoodScape import write it);
//! evaluation and training both read this one format.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::data::DataError;
use crate::data::coco::{
    CocoAnnotation, CocoCategory, CocoFile, CocoImage, CocoSegmentation, RleCounts,
};
use crate::geometry::mask::{CocoRle, Rle, rasterize};

#[derive(Debug, Clone, PartialEq)]
pub struct ImageInfo {
    pub id: u64,
    /// Relative to the dataset folder (or absolute).
    pub file_name: String,
    pub width: u32,
    pub height: u32,
    /// FV, MVL, MVR or RV when known.
    pub camera: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    pub id: u64,
    pub image_id: u64,
    pub category_id: u64,
    pub iscrowd: bool,
    pub mask: Rle,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dataset {
    pub root: PathBuf,
    /// id → name.
    pub categories: BTreeMap<u64, String>,
    pub images: Vec<ImageInfo>,
    pub annotations: Vec<Annotation>,
}

impl Dataset {
    /// Reads `DIR/annotations.json`. Segmentations may be RLE (compressed or not) or polygons;
    /// polygons are rasterised with the service's rule (pixel centres, even-odd).
    pub fn load(dir: &Path) -> Result<Dataset, DataError> {
        Dataset::load_with_coco(dir).map(|(ds, _)| ds)
    }

    /// [`Dataset::load`], also giving the COCO file as read (with the fields the dataset drops:
    /// scenes, poses, slots), from one read of it.
    pub fn load_with_coco(dir: &Path) -> Result<(Dataset, CocoFile), DataError> {
        let path = dir.join("annotations.json");
        let text = std::fs::read(&path).map_err(|source| DataError::Io {
            path: path.clone(),
            source,
        })?;
        let coco: CocoFile =
            serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut ds = Dataset::from_coco(&coco).map_err(|e| format!("{}: {e}", path.display()))?;
        ds.root = dir.to_path_buf();
        Ok((ds, coco))
    }

    pub fn from_coco(coco: &CocoFile) -> Result<Dataset, DataError> {
        let categories = coco
            .categories
            .iter()
            .map(|c| (c.id, c.name.clone()))
            .collect();
        let mut images = Vec::with_capacity(coco.images.len());
        for i in &coco.images {
            if i.width == 0 || i.height == 0 {
                return Err(format!("image {} has no positive width and height", i.id).into());
            }
            images.push(ImageInfo {
                id: i.id,
                file_name: i.file_name.clone(),
                width: i.width,
                height: i.height,
                camera: i.camera.clone(),
            });
        }
        let sizes: BTreeMap<u64, (u32, u32)> =
            images.iter().map(|i| (i.id, (i.width, i.height))).collect();
        let mut annotations = Vec::with_capacity(coco.annotations.len());
        for a in &coco.annotations {
            let &(w, h) = sizes.get(&a.image_id).ok_or(format!(
                "annotation {}: image {} is not in `images`",
                a.id, a.image_id
            ))?;
            let mask = segmentation_mask(&a.segmentation, w, h)
                .map_err(|e| format!("annotation {}: {e}", a.id))?;
            annotations.push(Annotation {
                id: a.id,
                image_id: a.image_id,
                category_id: a.category_id,
                iscrowd: a.iscrowd != 0,
                mask,
            });
        }
        Ok(Dataset {
            root: PathBuf::new(),
            categories,
            images,
            annotations,
        })
    }

    /// The COCO file for this dataset (RLE masks, bbox and area from the masks).
    pub fn to_coco(&self) -> CocoFile {
        CocoFile {
            info: None,
            categories: self
                .categories
                .iter()
                .map(|(id, name)| CocoCategory {
                    id: *id,
                    name: name.clone(),
                })
                .collect(),
            images: self
                .images
                .iter()
                .map(|i| CocoImage {
                    id: i.id,
                    file_name: i.file_name.clone(),
                    width: i.width,
                    height: i.height,
                    camera: i.camera.clone(),
                    scene: None,
                    sequence: None,
                    timestamp_ns: None,
                    ego_pose: None,
                    mask_file: None,
                    calibration_file: None,
                })
                .collect(),
            annotations: self
                .annotations
                .iter()
                .map(|a| CocoAnnotation {
                    id: a.id,
                    image_id: a.image_id,
                    category_id: a.category_id,
                    segmentation: a.mask.to_coco().into(),
                    iscrowd: a.iscrowd as u8,
                    area: Some(a.mask.area().into()),
                    bbox: Some(rle_bbox(&a.mask).map(Into::into)),
                    object_id: None,
                    pose: None,
                    track_id: None,
                    velocity: None,
                })
                .collect(),
        }
    }

    pub fn category_id(&self, name: &str) -> Option<u64> {
        self.categories
            .iter()
            .find(|(_, n)| n.as_str() == name)
            .map(|(id, _)| *id)
    }
}

/// A COCO segmentation (compressed RLE, uncompressed RLE, or polygons) as an RLE of w×h.
pub fn segmentation_mask(seg: &CocoSegmentation, w: u32, h: u32) -> Result<Rle, DataError> {
    match seg {
        CocoSegmentation::Rle { size, counts } => {
            if *size != [h, w] {
                return Err(
                    format!("segmentation size {size:?} is not the image's [{h}, {w}]").into(),
                );
            }
            match counts {
                RleCounts::Compressed(s) => Ok(Rle::from_coco(&CocoRle {
                    size: *size,
                    counts: s.clone(),
                })?),
                RleCounts::Runs(counts) => {
                    let total: u64 = counts.iter().map(|c| *c as u64).sum();
                    if total != w as u64 * h as u64 {
                        return Err(format!(
                            "RLE counts cover {total} pixels, not {}",
                            w as u64 * h as u64
                        )
                        .into());
                    }
                    Ok(Rle {
                        height: h,
                        width: w,
                        counts: counts.clone(),
                    })
                }
            }
        }
        CocoSegmentation::Polygons(polys) => {
            let mut outlines = Vec::with_capacity(polys.len());
            for xs in polys {
                if xs.len() < 6 || !xs.len().is_multiple_of(2) {
                    return Err("a segmentation polygon needs ≥ 3 [x, y] pairs".into());
                }
                outlines.push(xs.chunks_exact(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>());
            }
            Ok(union_of(&outlines, w, h))
        }
    }
}

/// The union of several outlines' masks.
pub fn union_of(outlines: &[Vec<[f64; 2]>], w: u32, h: u32) -> Rle {
    let mut acc: Option<Rle> = None;
    for o in outlines {
        let r = rasterize(o, w, h);
        acc = Some(match acc {
            None => r,
            Some(a) => a.union(&r),
        });
    }
    acc.unwrap_or(Rle {
        height: h,
        width: w,
        counts: vec![w * h],
    })
}

/// COCO bbox [x, y, w, h] of a mask (pixel squares), zeros when empty.
pub fn rle_bbox(m: &Rle) -> [u32; 4] {
    let h = m.height as u64;
    let (mut x0, mut y0, mut x1, mut y1) = (u64::MAX, u64::MAX, 0, 0);
    let mut pos = 0u64;
    for (i, c) in m.counts.iter().enumerate() {
        let c = *c as u64;
        if i % 2 == 1 && c > 0 {
            let (first, last) = (pos, pos + c - 1);
            let (xa, xb) = (first / h, last / h);
            x0 = x0.min(xa);
            x1 = x1.max(xb);
            if xa == xb {
                y0 = y0.min(first % h);
                y1 = y1.max(last % h);
            } else {
                // A run over two or more columns covers every row.
                y0 = 0;
                y1 = h - 1;
            }
        }
        pos += c;
    }
    if x0 == u64::MAX {
        return [0; 4];
    }
    [
        x0 as u32,
        y0 as u32,
        (x1 - x0 + 1) as u32,
        (y1 - y0 + 1) as u32,
    ]
}
