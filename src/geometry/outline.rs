//! Mask → polygon outlines: one closed ring per 4-connected part of a mask, on pixel corners, so
//! that [`rasterize`](crate::geometry::mask::rasterize) (pixel-centre rule, even-odd) gives the
//! part's pixels back exactly. Written for WoodScape export (`data::woodscape::export`), whose
//! instance files hold one `[[x, y], …]` polygon per object part and no holes.
//!
//! Written here rather than taken from a crate: contour tracers (imageproc's Suzuki–Abe, OpenCV's
//! findContours) put vertices on pixel centres, which loses half a pixel all round and is not
//! exact under the pixel-centre rule; this traces the cracks between pixels instead.
//!
//! A hole is joined to its part's outer ring by a bridge along grid lines (out along a row line,
//! then up or down a column line, and back the same way). The bridge's two passes cancel under
//! the even-odd and non-zero rules alike and pass through no pixel centre, so the ring is exact;
//! it touches itself along the bridge, as rings with holes cut open do.

use std::collections::HashMap;

use crate::geometry::mask::Rle;

/// The outline rings of a mask's 4-connected parts, in image coordinates (pixel (x, y) is the
/// square [x, x+1] × [y, y+1]); largest part first. Collinear vertices are dropped.
pub fn mask_outlines(mask: &Rle) -> Vec<Vec<[f64; 2]>> {
    let Some(grid) = Grid::of(mask) else {
        return Vec::new();
    };
    let mut parts = grid.parts();
    parts.sort_by_key(|p| std::cmp::Reverse(p.len()));
    parts
        .iter()
        .map(|pixels| {
            ring_of(&grid, pixels)
                .into_iter()
                .map(|[x, y]| [(x + grid.x0) as f64, (y + grid.y0) as f64])
                .collect()
        })
        .collect()
}

/// The mask's bounding box as a row-major bitmap with a one-pixel empty border.
struct Grid {
    x0: i64,
    y0: i64,
    w: i64,
    h: i64,
    set: Vec<bool>,
}

impl Grid {
    fn of(mask: &Rle) -> Option<Grid> {
        let h = mask.height as u64;
        if h == 0 {
            return None;
        }
        // Set runs as (first, end) positions in column-major order.
        let mut runs = Vec::new();
        let mut pos = 0u64;
        for (i, c) in mask.counts.iter().enumerate() {
            if i % 2 == 1 && *c > 0 {
                runs.push((pos, pos + *c as u64));
            }
            pos += *c as u64;
        }
        let (first, last) = (runs.first()?.0, runs.last()?.1 - 1);
        let (x_min, x_max) = ((first / h) as i64, (last / h) as i64);
        let (mut y_min, mut y_max) = (i64::MAX, i64::MIN);
        for &(a, b) in &runs {
            if b - a >= h || a / h != (b - 1) / h {
                // A run over a column boundary covers the whole height somewhere.
                y_min = 0;
                y_max = h as i64 - 1;
            } else {
                y_min = y_min.min((a % h) as i64);
                y_max = y_max.max(((b - 1) % h) as i64);
            }
        }
        let (x0, y0) = (x_min - 1, y_min - 1);
        let (w, gh) = (x_max - x_min + 3, y_max - y_min + 3);
        let mut set = vec![false; (w * gh) as usize];
        for (a, b) in runs {
            for k in a..b {
                let (x, y) = ((k / h) as i64 - x0, (k % h) as i64 - y0);
                set[(y * w + x) as usize] = true;
            }
        }
        Some(Grid {
            x0,
            y0,
            w,
            h: gh,
            set,
        })
    }

    fn get(&self, x: i64, y: i64) -> bool {
        x >= 0 && y >= 0 && x < self.w && y < self.h && self.set[(y * self.w + x) as usize]
    }

    /// The 4-connected parts, each a list of its pixels.
    fn parts(&self) -> Vec<Vec<[i64; 2]>> {
        let mut seen = vec![false; self.set.len()];
        let mut parts = Vec::new();
        for start in 0..self.set.len() {
            if !self.set[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            let mut stack = vec![start];
            let mut pixels = Vec::new();
            while let Some(i) = stack.pop() {
                let (x, y) = ((i as i64) % self.w, (i as i64) / self.w);
                pixels.push([x, y]);
                for (nx, ny) in [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)] {
                    if self.get(nx, ny) {
                        let j = (ny * self.w + nx) as usize;
                        if !seen[j] {
                            seen[j] = true;
                            stack.push(j);
                        }
                    }
                }
            }
            parts.push(pixels);
        }
        parts
    }
}

/// One ring for a part: its boundary cracks chained into loops (clockwise on screen around the
/// part, the other way around holes), the loops joined by grid-line bridges.
fn ring_of(grid: &Grid, pixels: &[[i64; 2]]) -> Vec<[i64; 2]> {
    // Directed cracks with the part on their right (y down): start vertex → ends.
    let mut out: HashMap<[i64; 2], Vec<[i64; 2]>> = HashMap::new();
    for &[x, y] in pixels {
        let mut add = |a: [i64; 2], b: [i64; 2]| out.entry(a).or_default().push(b);
        if !grid.get(x, y - 1) {
            add([x, y], [x + 1, y]);
        }
        if !grid.get(x + 1, y) {
            add([x + 1, y], [x + 1, y + 1]);
        }
        if !grid.get(x, y + 1) {
            add([x + 1, y + 1], [x, y + 1]);
        }
        if !grid.get(x - 1, y) {
            add([x, y + 1], [x, y]);
        }
    }
    // Every vertex has as many cracks in as out, so walking unused cracks from a start vertex
    // always comes back to it. Loops start at their smallest vertex, so the result does not
    // depend on the map's order.
    let mut starts: Vec<[i64; 2]> = out.keys().copied().collect();
    starts.sort_by_key(|v| (v[1], v[0]));
    let mut loops: Vec<Vec<[i64; 2]>> = Vec::new();
    for s in starts {
        while out.get(&s).is_some_and(|v| !v.is_empty()) {
            let mut lp = vec![s];
            let mut at = s;
            while let Some(next) = out.get_mut(&at).and_then(Vec::pop) {
                if next == s {
                    break;
                }
                lp.push(next);
                at = next;
            }
            loops.push(simplify(lp));
        }
    }
    let mut loops = loops.into_iter();
    let mut ring = loops.next().unwrap_or_default();
    let Some(&p) = ring.first() else {
        return ring;
    };
    for lp in loops {
        let q = lp[0];
        let corner = [q[0], p[1]];
        ring.push(p);
        ring.push(corner);
        ring.extend_from_slice(&lp);
        ring.push(q);
        ring.push(corner);
    }
    ring
}

/// Drops vertices where the outline goes straight on.
fn simplify(lp: Vec<[i64; 2]>) -> Vec<[i64; 2]> {
    let n = lp.len();
    if n < 4 {
        return lp;
    }
    (0..n)
        .filter(|&i| {
            let (a, b, c) = (lp[(i + n - 1) % n], lp[i], lp[(i + 1) % n]);
            (b[0] - a[0]) * (c[1] - b[1]) != (b[1] - a[1]) * (c[0] - b[0])
        })
        .map(|i| lp[i])
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use crate::geometry::mask::{Rle, rasterize};
    use crate::geometry::outline::mask_outlines;

    fn round_trip(mask: &Rle) -> Rle {
        let rings = mask_outlines(mask);
        rings
            .iter()
            .map(|r| rasterize(r, mask.width, mask.height))
            .fold(
                Rle::from_fn(mask.width, mask.height, |_, _| false),
                |a, b| a.union(&b),
            )
    }

    #[test]
    fn a_rectangle_is_four_corners() {
        let m = Rle::from_fn(20, 10, |x, y| (3..7).contains(&x) && (2..5).contains(&y));
        let rings = mask_outlines(&m);
        assert_eq!(
            rings,
            vec![vec![[3.0, 2.0], [7.0, 2.0], [7.0, 5.0], [3.0, 5.0]]]
        );
        assert_eq!(round_trip(&m), m);
    }

    #[test]
    fn rings_give_back_every_pixel_of_holes_parts_and_diagonals() {
        // A frame with two holes (one with an island inside), a part touching the image edge,
        // pixels meeting only at corners, and random noise: exact round trips.
        let frame = |x: u32, y: u32| {
            let outer = (2..30).contains(&x) && (2..20).contains(&y);
            let hole1 = (5..12).contains(&x) && (5..15).contains(&y);
            let island = (7..9).contains(&x) && (8..10).contains(&y);
            let hole2 = (15..18).contains(&x) && (4..6).contains(&y);
            (outer && !hole1 && !hole2) || island
        };
        let m = Rle::from_fn(40, 30, |x, y| {
            frame(x, y) || (x >= 35 && y < 3) || (x == 33 && y == 25) || (x == 34 && y == 26)
        });
        let rings = mask_outlines(&m);
        // The frame (with its holes), the island, the edge part and the two diagonal pixels.
        assert_eq!(rings.len(), 5);
        assert_eq!(round_trip(&m), m);
        // Each ring alone gives its own part, disjoint from the others.
        let total: u64 = rings.iter().map(|r| rasterize(r, 40, 30).area()).sum();
        assert_eq!(total, m.area());
        let mut state = 7u64;
        for _ in 0..20 {
            let m = Rle::from_fn(33, 17, |_, _| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 60) < 7
            });
            assert_eq!(round_trip(&m), m);
        }
        assert!(mask_outlines(&Rle::from_fn(5, 5, |_, _| false)).is_empty());
        let full = Rle::from_fn(5, 4, |_, _| true);
        assert_eq!(round_trip(&full), full);
    }
}
