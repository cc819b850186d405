//! The internal instance dataset: images with their instance masks and classes. Read from a
//! COCO file (`DIR/annotations.json`, as `fisheyedet synth` and the WoodScape import write it);
//! evaluation and training both read this one format.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::data::DataError;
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
        let path = dir.join("annotations.json");
        let text = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let coco: Value =
            serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut ds = Dataset::from_coco(&coco).map_err(|e| format!("{}: {e}", path.display()))?;
        ds.root = dir.to_path_buf();
        Ok(ds)
    }

    pub fn from_coco(coco: &Value) -> Result<Dataset, DataError> {
        let list = |key: &str| {
            coco[key]
                .as_array()
                .ok_or_else(|| format!("no `{key}` list"))
        };
        let mut categories = BTreeMap::new();
        for c in list("categories")? {
            let id = c["id"].as_u64().ok_or("a category has no integer id")?;
            let name = c["name"]
                .as_str()
                .ok_or(format!("category {id} has no name"))?;
            categories.insert(id, name.to_string());
        }
        let mut images = Vec::new();
        for i in list("images")? {
            let id = i["id"].as_u64().ok_or("an image has no integer id")?;
            let dim = |k: &str| {
                i[k].as_u64()
                    .and_then(|v| u32::try_from(v).ok())
                    .filter(|v| *v > 0)
                    .ok_or(format!("image {id} has no positive `{k}`"))
            };
            images.push(ImageInfo {
                id,
                file_name: i["file_name"]
                    .as_str()
                    .ok_or(format!("image {id} has no file_name"))?
                    .to_string(),
                width: dim("width")?,
                height: dim("height")?,
                camera: i["camera"].as_str().map(str::to_string),
            });
        }
        let sizes: BTreeMap<u64, (u32, u32)> =
            images.iter().map(|i| (i.id, (i.width, i.height))).collect();
        let mut annotations = Vec::new();
        for a in list("annotations")? {
            let id = a["id"].as_u64().ok_or("an annotation has no integer id")?;
            let image_id = a["image_id"]
                .as_u64()
                .ok_or(format!("annotation {id} has no image_id"))?;
            let &(w, h) = sizes.get(&image_id).ok_or(format!(
                "annotation {id}: image {image_id} is not in `images`"
            ))?;
            let category_id = a["category_id"]
                .as_u64()
                .ok_or(format!("annotation {id} has no category_id"))?;
            let mask = segmentation_mask(&a["segmentation"], w, h)
                .map_err(|e| format!("annotation {id}: {e}"))?;
            annotations.push(Annotation {
                id,
                image_id,
                category_id,
                iscrowd: a["iscrowd"].as_u64().unwrap_or(0) != 0,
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
    pub fn to_coco(&self) -> Value {
        json!({
            "categories": self.categories.iter().map(|(id, n)| json!({"id": id, "name": n})).collect::<Vec<_>>(),
            "images": self.images.iter().map(|i| {
                let mut v = json!({"id": i.id, "file_name": i.file_name, "width": i.width, "height": i.height});
                if let Some(c) = &i.camera { v["camera"] = json!(c); }
                v
            }).collect::<Vec<_>>(),
            "annotations": self.annotations.iter().map(|a| json!({
                "id": a.id, "image_id": a.image_id, "category_id": a.category_id,
                "iscrowd": a.iscrowd as u8, "segmentation": a.mask.to_coco(),
                "area": a.mask.area(), "bbox": rle_bbox(&a.mask),
            })).collect::<Vec<_>>(),
        })
    }

    pub fn category_id(&self, name: &str) -> Option<u64> {
        self.categories
            .iter()
            .find(|(_, n)| n.as_str() == name)
            .map(|(id, _)| *id)
    }
}

/// A COCO segmentation (compressed RLE, uncompressed RLE, or polygons) as an RLE of w×h.
pub fn segmentation_mask(seg: &Value, w: u32, h: u32) -> Result<Rle, DataError> {
    match seg {
        Value::Object(o) => {
            let size: [u32; 2] = serde_json::from_value(o.get("size").cloned().unwrap_or_default())
                .map_err(|_| "segmentation RLE has no [height, width] size")?;
            if size != [h, w] {
                return Err(
                    format!("segmentation size {size:?} is not the image's [{h}, {w}]").into(),
                );
            }
            match o.get("counts") {
                Some(Value::String(s)) => Ok(Rle::from_coco(&CocoRle {
                    size,
                    counts: s.clone(),
                })?),
                Some(Value::Array(c)) => {
                    let counts: Vec<u32> = c
                        .iter()
                        .map(|v| v.as_u64().and_then(|v| u32::try_from(v).ok()))
                        .collect::<Option<_>>()
                        .ok_or("segmentation counts are not non-negative integers")?;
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
                        counts,
                    })
                }
                _ => Err("segmentation RLE has no counts".into()),
            }
        }
        Value::Array(polys) => {
            let mut outlines = Vec::new();
            for p in polys {
                let xs: Vec<f64> = p
                    .as_array()
                    .ok_or("a segmentation polygon is not a list")?
                    .iter()
                    .map(Value::as_f64)
                    .collect::<Option<_>>()
                    .ok_or("a segmentation polygon has a non-number")?;
                if xs.len() < 6 || !xs.len().is_multiple_of(2) {
                    return Err("a segmentation polygon needs ≥ 3 [x, y] pairs".into());
                }
                outlines.push(xs.chunks_exact(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>());
            }
            Ok(union_of(&outlines, w, h))
        }
        _ => Err("segmentation is neither RLE nor polygons".into()),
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
