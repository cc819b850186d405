//! Instance masks: a shape rasterised at the original image's resolution, as COCO RLE.
//!
//! A pixel (x, y) belongs to the mask when its centre (x + 0.5, y + 0.5) lies inside the
//! outline (even-odd rule; a centre exactly on a left/top edge is inside, on a right/bottom
//! edge outside). COCO RLE runs go down each column, then the next column (column-major),
//! starting with a run of zeros, so the rasteriser walks columns and emits runs directly:
//! no h×w bitmap is ever allocated. The string form is pycocotools' `rleToString`.
//! Written here because no maintained Rust crate produces pycocotools-compatible RLE.

use serde::{Deserialize, Serialize};

use crate::geometry::shape::Point;

/// COCO RLE with the counts in pycocotools' compressed string form.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CocoRle {
    /// [height, width]
    pub size: [u32; 2],
    pub counts: String,
}

/// A COCO RLE whose counts do not decode or do not cover its size (says which).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidRle(pub String);

/// Uncompressed run lengths (column-major, zeros first).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rle {
    pub height: u32,
    pub width: u32,
    pub counts: Vec<u32>,
}

impl Rle {
    /// Number of pixels set.
    pub fn area(&self) -> u64 {
        self.counts
            .iter()
            .skip(1)
            .step_by(2)
            .map(|c| *c as u64)
            .sum()
    }

    pub fn to_coco(&self) -> CocoRle {
        CocoRle {
            size: [self.height, self.width],
            counts: encode_counts(&self.counts),
        }
    }

    pub fn from_coco(rle: &CocoRle) -> Result<Self, InvalidRle> {
        let counts = decode_counts(&rle.counts).map_err(InvalidRle)?;
        let total: u64 = counts.iter().map(|c| *c as u64).sum();
        let want = rle.size[0] as u64 * rle.size[1] as u64;
        if total != want {
            return Err(InvalidRle(format!(
                "RLE counts cover {total} pixels, size says {want}"
            )));
        }
        Ok(Rle {
            height: rle.size[0],
            width: rle.size[1],
            counts,
        })
    }

    /// The RLE of the pixels where `inside(x, y)` holds (walked column by column, as COCO's
    /// order is).
    pub fn from_fn(width: u32, height: u32, mut inside: impl FnMut(u32, u32) -> bool) -> Rle {
        let mut counts = Vec::new();
        let (mut value, mut run) = (false, 0u32);
        for x in 0..width {
            for y in 0..height {
                let v = inside(x, y);
                if v != value {
                    counts.push(run);
                    value = v;
                    run = 0;
                }
                run += 1;
            }
        }
        counts.push(run);
        Rle {
            height,
            width,
            counts,
        }
    }

    /// Pixels set in both masks (of the same size), from the runs: pycocotools' `rleIou`
    /// without decoding either mask.
    pub fn intersection_area(&self, other: &Rle) -> u64 {
        let mut n = 0u64;
        merge_runs(&self.counts, &other.counts, |a, b, len| {
            if a && b {
                n += len as u64;
            }
        });
        n
    }

    /// The union of two masks of the same size.
    pub fn union(&self, other: &Rle) -> Rle {
        self.combine(other, |a, b| a || b)
    }

    /// The pixels of `self` not in `other` (same size).
    pub fn minus(&self, other: &Rle) -> Rle {
        self.combine(other, |a, b| a && !b)
    }

    /// The mask of `op(a, b)` per pixel, from the runs.
    fn combine(&self, other: &Rle, op: impl Fn(bool, bool) -> bool) -> Rle {
        let mut counts = Vec::new();
        let (mut value, mut run) = (false, 0u32);
        merge_runs(&self.counts, &other.counts, |a, b, len| {
            let v = op(a, b);
            if v != value {
                counts.push(run);
                value = v;
                run = 0;
            }
            run += len;
        });
        counts.push(run);
        Rle {
            height: self.height,
            width: self.width,
            counts,
        }
    }

    /// The mask as a row-major bitmap (for tests and drawing; the hot path never needs it).
    pub fn to_bitmap(&self) -> Vec<bool> {
        let (h, w) = (self.height as usize, self.width as usize);
        let mut out = vec![false; h * w];
        let mut pos = 0usize;
        for (i, c) in self.counts.iter().enumerate() {
            for k in pos..pos + *c as usize {
                if i % 2 == 1 {
                    let (x, y) = (k / h, k % h);
                    out[y * w + x] = true;
                }
            }
            pos += *c as usize;
        }
        out
    }
}

/// Walks two run-length lists together, calling `f(a, b, len)` for each stretch where both
/// values are constant.
fn merge_runs(a: &[u32], b: &[u32], mut f: impl FnMut(bool, bool, u32)) {
    let (mut i, mut j) = (0usize, 0usize);
    let (mut ra, mut rb) = (
        a.first().copied().unwrap_or(0),
        b.first().copied().unwrap_or(0),
    );
    loop {
        while ra == 0 && i < a.len() {
            i += 1;
            ra = a.get(i).copied().unwrap_or(0);
        }
        while rb == 0 && j < b.len() {
            j += 1;
            rb = b.get(j).copied().unwrap_or(0);
        }
        if i >= a.len() || j >= b.len() {
            return;
        }
        let len = ra.min(rb);
        f(i % 2 == 1, j % 2 == 1, len);
        ra -= len;
        rb -= len;
    }
}

/// Rasterises a closed outline into an RLE of a `width`×`height` image.
pub fn rasterize(outline: &[Point], width: u32, height: u32) -> Rle {
    let (w, h) = (width as i64, height as i64);
    // A non-finite vertex has no pixels (found by fuzzing: a NaN axis gave an RLE covering
    // twice the image).
    let finite = outline.iter().flatten().all(|v| v.is_finite());
    if outline.len() < 3 || w == 0 || h == 0 || !finite {
        return Rle {
            height,
            width,
            counts: vec![(w * h) as u32],
        };
    }
    let env = crate::geometry::shape::envelope_of(outline);
    // Columns whose centre can fall inside: ceil(x1 − 0.5) ..= ceil(x2 − 0.5) − 1.
    let x_first = ((env[0] - 0.5).ceil() as i64).clamp(0, w);
    let x_end = ((env[2] - 0.5).ceil() as i64).clamp(x_first, w);
    let mut runs = Runs::default();
    runs.push(false, (x_first * h) as u64);
    let mut pending = column_edges(outline, x_first, x_end).into_iter().peekable();
    let mut active: Vec<Edge> = Vec::new();
    let mut ys: Vec<f64> = Vec::with_capacity(8);
    for x in x_first..x_end {
        let xc = x as f64 + 0.5;
        active.retain(|e| e.last_col >= x);
        while let Some((_, e)) = pending.next_if(|(first, _)| *first <= x) {
            active.push(e);
        }
        ys.clear();
        ys.extend(active.iter().map(|e| e.y0 + (xc - e.x0) * e.slope));
        ys.sort_unstable_by(f64::total_cmp);
        let mut y_pos: i64 = 0;
        for pair in ys.chunks_exact(2) {
            // Rows whose centre y + 0.5 is in [y0, y1).
            let r0 = ((pair[0] - 0.5).ceil() as i64).clamp(y_pos, h);
            let r1 = ((pair[1] - 0.5).ceil() as i64).clamp(r0, h);
            runs.push(false, (r0 - y_pos) as u64);
            runs.push(true, (r1 - r0) as u64);
            y_pos = r1;
        }
        runs.push(false, (h - y_pos) as u64);
    }
    runs.push(false, ((w - x_end) * h) as u64);
    Rle {
        height,
        width,
        counts: runs.finish(),
    }
}

/// COCO runs as they are built: the current run's value and length (u64 while building; a
/// 0-length first run of zeros is allowed by the format).
#[derive(Default)]
struct Runs {
    counts: Vec<u32>,
    value: bool,
    run: u64,
}

impl Runs {
    #[inline]
    fn push(&mut self, v: bool, len: u64) {
        if len == 0 {
            return;
        }
        if v != self.value {
            self.counts.push(self.run as u32);
            self.value = v;
            self.run = 0;
        }
        self.run += len;
    }

    fn finish(mut self) -> Vec<u32> {
        self.counts.push(self.run as u32);
        self.counts
    }
}

/// An outline edge as the column walk sees it: y at column centre xc is y0 + (xc − x0)·slope.
struct Edge {
    x0: f64,
    y0: f64,
    slope: f64,
    last_col: i64,
}

/// Edges that cross some column centre in `x_first..x_end`, with the first column they cross,
/// sorted by it. Edge (p, q) crosses the centre xc of column x when min(p.x, q.x) ≤ xc <
/// max(p.x, q.x) (half-open, so a vertex on the scan line counts once), i.e. for x in
/// ceil(min − 0.5) .. ceil(max − 0.5). Walking columns with an active-edge list makes the cost
/// the number of crossings, not columns × edges (a 128-vertex ellipse).
fn column_edges(outline: &[Point], x_first: i64, x_end: i64) -> Vec<(i64, Edge)> {
    let n = outline.len();
    let mut edges: Vec<(i64, Edge)> = Vec::with_capacity(n);
    for i in 0..n {
        let (p, q) = (outline[i], outline[(i + 1) % n]);
        if p[0] == q[0] {
            continue;
        }
        let (lo, hi) = if p[0] < q[0] { (p, q) } else { (q, p) };
        let first = ((lo[0] - 0.5).ceil() as i64).max(x_first);
        let end = ((hi[0] - 0.5).ceil() as i64).min(x_end);
        if first < end {
            edges.push((
                first,
                Edge {
                    x0: lo[0],
                    y0: lo[1],
                    slope: (hi[1] - lo[1]) / (hi[0] - lo[0]),
                    last_col: end - 1,
                },
            ));
        }
    }
    edges.sort_unstable_by_key(|e| e.0);
    edges
}

/// pycocotools `rleToString`: deltas against the count two back (from the third on), each in
/// 5-bit groups, 0x20 = more groups follow, 0x10 in the last group = negative, + 48.
pub fn encode_counts(counts: &[u32]) -> String {
    let mut s = String::with_capacity(counts.len() * 2);
    for (i, c) in counts.iter().enumerate() {
        let mut x = *c as i64;
        if i > 2 {
            x -= counts[i - 2] as i64;
        }
        loop {
            let mut ch = x & 0x1f;
            x >>= 5;
            let more = if ch & 0x10 != 0 { x != -1 } else { x != 0 };
            if more {
                ch |= 0x20;
            }
            s.push((ch as u8 + 48) as char);
            if !more {
                break;
            }
        }
    }
    s
}

/// pycocotools `rleFrString`.
pub fn decode_counts(s: &str) -> Result<Vec<u32>, String> {
    let bytes = s.as_bytes();
    let mut counts: Vec<u32> = Vec::new();
    let mut p = 0usize;
    while p < bytes.len() {
        let mut x: i64 = 0;
        let mut k = 0u32;
        loop {
            let Some(b) = bytes.get(p) else {
                return Err("RLE string ends inside a value".into());
            };
            if !(48..48 + 64).contains(b) {
                return Err(format!(
                    "RLE string has an invalid character {:?}",
                    *b as char
                ));
            }
            // A u32 count takes at most 7 groups of 5 bits; 12 keeps every shift below 64
            // (the old bound of 55 groups let a long value overflow the shift: fuzzing).
            if k >= 12 {
                return Err("RLE value too long".into());
            }
            let c = (*b - 48) as i64;
            x |= (c & 0x1f) << (5 * k);
            p += 1;
            k += 1;
            if c & 0x20 == 0 {
                if c & 0x10 != 0 {
                    x |= -1i64 << (5 * k);
                }
                break;
            }
        }
        let i = counts.len();
        if i > 2 {
            x += counts[i - 2] as i64;
        }
        let v = u32::try_from(x).map_err(|_| format!("RLE count {x} out of range"))?;
        counts.push(v);
    }
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_intersection_and_union_match_the_bitmaps() {
        let a = Rle::from_fn(13, 7, |x, y| (x * 3 + y * 5) % 7 < 3);
        let b = Rle::from_fn(13, 7, |x, y| x > 4 && y < 5);
        let (ba, bb) = (a.to_bitmap(), b.to_bitmap());
        let inter = ba.iter().zip(&bb).filter(|(p, q)| **p && **q).count() as u64;
        assert_eq!(a.intersection_area(&b), inter);
        let u = a.union(&b);
        let want: Vec<bool> = ba.iter().zip(&bb).map(|(p, q)| *p || *q).collect();
        assert_eq!(u.to_bitmap(), want);
        assert_eq!(u, Rle::from_fn(13, 7, |x, y| want[(y * 13 + x) as usize]));
    }

    #[test]
    fn known_pycocotools_string() {
        // pycocotools: encode(asfortranarray(m)) for a 4x4 mask with m[1:3, 1:3] = 1 gives
        // counts [5, 2, 2, 2, 5] -> "52203".
        let outline = [[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, 3.0]];
        let rle = rasterize(&outline, 4, 4);
        assert_eq!(rle.counts, vec![5, 2, 2, 2, 5]);
        assert_eq!(rle.to_coco().counts, "52203");
        assert_eq!(rle.area(), 4);
    }

    #[test]
    fn counts_round_trip_including_negative_deltas() {
        // Regression (fuzzing, tests/fixtures/fuzz/rle-long-value.bin): a value of many
        // continuation groups is an error, not a shift overflow.
        let long = "o".repeat(40) + "0";
        assert!(decode_counts(&long).unwrap_err().contains("too long"));
        let counts = vec![0, 1000, 3, 70000, 2, 5, 123456, 1, 0];
        let s = encode_counts(&counts);
        assert_eq!(decode_counts(&s).unwrap(), counts);
        assert!(decode_counts("\u{7f}").is_err());
    }

    #[test]
    fn clipped_and_empty_shapes() {
        // Regression (fuzzing, tests/fixtures/fuzz/geometry-nan-axis.bin): non-finite
        // vertices give an empty mask of the right size.
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let r = rasterize(&[[1.0, 1.0], [bad, 2.0], [3.0, 4.0]], 3, 2);
            assert_eq!(r.counts, vec![6], "{bad}");
        }
        // Entirely outside: one run of zeros.
        let r = rasterize(&[[-10.0, -10.0], [-5.0, -10.0], [-5.0, -5.0]], 8, 6);
        assert_eq!(r.counts, vec![48]);
        // Covering everything: 0 zeros, then all ones.
        let r = rasterize(&[[-1.0, -1.0], [9.0, -1.0], [9.0, 7.0], [-1.0, 7.0]], 8, 6);
        assert_eq!(r.counts, vec![0, 48]);
        let back = Rle::from_coco(&r.to_coco()).unwrap();
        assert_eq!(back, r);
        assert!(back.to_bitmap().iter().all(|b| *b));
    }
}
