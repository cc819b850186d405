//! Tiled detection (slicing, as SAHI does for small objects): a frame goes through the model
//! whole and as a grid of overlapping windows, each resized to the model input, so that small
//! objects (people on a pavement at the side of a front camera's frame) reach the network with
//! 1.75× (2x2) to 3.25× (4x4) the pixels. Each window's candidates are mapped to the frame,
//! and three rules, each measured on the held-out street sets (docs/tiles.md), decide what is
//! kept:
//!
//! - a candidate that touches an edge the window shares with the inside of the frame (an object
//!   the window cuts) is dropped: the whole frame or a neighbouring window holds it whole;
//! - a window's candidate is kept only where the whole frame has evidence of it: a candidate of
//!   its class with box IoU ≥ [`EVIDENCE_IOU`] scoring at least [`EVIDENCE_SCORE`], far below
//!   any threshold a client sets (without it, windows report more street furniture);
//! - after one NMS over all, a candidate lying mostly inside a better one of its class
//!   ([`FRAGMENT_COVER`]) is dropped (a window's view of part of a person or a car).
//!
//! Written here rather than taken from a crate: it is this pipeline's own resize, transforms and
//! exact-shape NMS, on all four representations.

use std::fmt;
use std::str::FromStr;

use crate::engine::decode::Candidate;
use crate::engine::error::{Error, Result};
use crate::geometry::iou::{Prepared, box_iou, intersection_area};
use crate::geometry::shape::{Envelope, Transform};

/// Most columns or rows a grid may have (4×4 runs 17 model inputs per frame).
pub const MAX_TILES_SIDE: u32 = 4;
/// How much neighbouring windows overlap, as a share of a window's side: an object up to a
/// quarter of a window wide lies whole in at least one of them.
pub const TILE_OVERLAP: f64 = 0.25;
/// A window's candidate is dropped when its box comes this close (model-input pixels) to an
/// inner edge of the window.
pub const EDGE_MARGIN_PX: f64 = 1.5;

/// A grid of `cols`×`rows` windows, run beside the whole frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tiling {
    pub cols: u32,
    pub rows: u32,
}

impl Tiling {
    pub fn new(cols: u32, rows: u32) -> Result<Self> {
        let ok = 1..=MAX_TILES_SIDE;
        if !ok.contains(&cols) || !ok.contains(&rows) || cols * rows < 2 {
            return Err(Error::InvalidParameter(format!(
                "tiles must be COLSxROWS with each in 1..={MAX_TILES_SIDE} and at least two windows, not {cols}x{rows}"
            )));
        }
        Ok(Tiling { cols, rows })
    }

    /// Model inputs one frame takes: the whole frame and each window.
    pub fn inputs(&self) -> usize {
        1 + (self.cols * self.rows) as usize
    }
}

impl fmt::Display for Tiling {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.cols, self.rows)
    }
}

impl Tiling {
    /// A grid, or no tiling: "none" (any case) or empty. The one reading of `tiles` that the
    /// server's flag and every request share.
    pub fn parse_or_none(s: &str) -> Result<Option<Tiling>> {
        let s = s.trim();
        if s.is_empty() || s.eq_ignore_ascii_case("none") {
            return Ok(None);
        }
        s.parse().map(Some)
    }
}

impl FromStr for Tiling {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        let bad = || {
            Error::InvalidParameter(format!(
                "tiles must be COLSxROWS (e.g. 2x2), not {:?}",
                s.chars().take(32).collect::<String>()
            ))
        };
        let (c, r) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let (c, r) = (
            c.trim().parse::<u32>().map_err(|_| bad())?,
            r.trim().parse::<u32>().map_err(|_| bad())?,
        );
        Tiling::new(c, r)
    }
}

/// One model input's part of a frame, in the frame's pixels, and which of its edges lie inside
/// the frame (where it cuts objects).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub x: f64,
    pub y: f64,
    pub width: f64,
    pub height: f64,
    /// Left, top, right, bottom: whether that edge is inside the frame.
    pub inner: [bool; 4],
}

impl Window {
    /// The whole frame.
    pub fn whole(width: u32, height: u32) -> Self {
        Window {
            x: 0.0,
            y: 0.0,
            width: width as f64,
            height: height as f64,
            inner: [false; 4],
        }
    }
}

/// The whole frame, then the grid's windows row by row. Every window keeps the frame's aspect
/// (it is resized to the model input as the whole frame is, only larger) and has the size that
/// `max(cols, rows)` windows overlapping by [`TILE_OVERLAP`] take to span the frame; along the
/// axis with fewer, the windows form a band with the same overlap, centred (2x1: two windows
/// side by side across the middle of the frame, where a camera's horizon and pavements are).
pub fn windows(width: u32, height: u32, t: Tiling) -> Vec<Window> {
    let n = t.cols.max(t.rows) as f64;
    let zoom = n - (n - 1.0) * TILE_OVERLAP;
    let axis = |len: f64, count: u32| {
        let side = len / zoom;
        let step = side * (1.0 - TILE_OVERLAP);
        let band = side + step * (count as f64 - 1.0);
        let start = ((len - band) / 2.0).max(0.0);
        (0..count)
            .map(|i| {
                let x = if i + 1 == count && count as f64 == n {
                    len - side // exactly to the border, whatever the rounding
                } else {
                    start + i as f64 * step
                };
                (x, side, x > 1e-9, x + side < len - 1e-9)
            })
            .collect::<Vec<_>>()
    };
    let (xs, ys) = (axis(width as f64, t.cols), axis(height as f64, t.rows));
    let mut out = vec![Window::whole(width, height)];
    for &(y, h, top, bottom) in &ys {
        for &(x, w, left, right) in &xs {
            out.push(Window {
                x,
                y,
                width: w,
                height: h,
                inner: [left, top, right, bottom],
            });
        }
    }
    out
}

/// A candidate that lies over this share of its own area inside a better one of its class is
/// a fragment (a window's view of part of an object seen whole elsewhere): dropped.
pub const FRAGMENT_COVER: f64 = 0.6;
/// The whole frame's candidates from this score on are the evidence windows need.
pub const EVIDENCE_SCORE: f32 = 0.02;
/// A window's candidate needs a whole-frame one of its class at this box IoU or more.
pub const EVIDENCE_IOU: f64 = 0.3;

/// What the whole frame saw (its candidates in the frame's pixels, down to
/// [`EVIDENCE_SCORE`]): class and box of each.
pub fn evidence(whole: &[Candidate]) -> Vec<(usize, Envelope)> {
    whole
        .iter()
        .filter(|c| c.score >= EVIDENCE_SCORE)
        .map(|c| (c.class_id, c.shape.envelope()))
        .collect()
}

/// A window's candidates (in the frame's pixels) that the whole frame has evidence of.
pub fn confirmed(cands: Vec<Candidate>, evidence: &[(usize, Envelope)]) -> Vec<Candidate> {
    cands
        .into_iter()
        .filter(|c| {
            let e = c.shape.envelope();
            evidence
                .iter()
                .any(|(id, f)| *id == c.class_id && box_iou(&e, f) >= EVIDENCE_IOU)
        })
        .collect()
}

/// Of candidates kept by NMS (best first), drops each lying mostly inside a better kept one of
/// its class ([`FRAGMENT_COVER`]).
pub fn drop_fragments(kept: Vec<Candidate>) -> Vec<Candidate> {
    let mut out: Vec<(Candidate, Prepared)> = Vec::with_capacity(kept.len());
    for c in kept {
        let p = Prepared::new(&c.shape);
        let inside = out.iter().any(|(d, q)| {
            d.class_id == c.class_id
                && p.area > 0.0
                && intersection_area(&p, q) > FRAGMENT_COVER * p.area
        });
        if inside {
            continue;
        }
        out.push((c, p));
    }
    out.into_iter().map(|(c, _)| c).collect()
}

/// The transform from model pixels to the frame's, given the one to the window's pixels.
pub fn to_frame(to_window: &Transform, w: &Window) -> Transform {
    Transform {
        ox: to_window.ox + w.x,
        oy: to_window.oy + w.y,
        ..*to_window
    }
}

/// A window's candidates in the frame's pixels, without those its inner edges cut.
pub fn window_candidates(
    cands: Vec<Candidate>,
    to_frame: &Transform,
    w: &Window,
) -> Vec<Candidate> {
    let (mx, my) = (EDGE_MARGIN_PX * to_frame.sx, EDGE_MARGIN_PX * to_frame.sy);
    cands
        .into_iter()
        .map(|c| Candidate {
            shape: c.shape.transformed(to_frame),
            ..c
        })
        .filter(|c| {
            let e = c.shape.envelope();
            !((w.inner[0] && e[0] <= w.x + mx)
                || (w.inner[1] && e[1] <= w.y + my)
                || (w.inner[2] && e[2] >= w.x + w.width - mx)
                || (w.inner[3] && e[3] >= w.y + w.height - my))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::shape::Shape;

    #[test]
    fn parses_and_refuses() {
        assert_eq!(
            "2x2".parse::<Tiling>().unwrap(),
            Tiling { cols: 2, rows: 2 }
        );
        assert_eq!("3X1".parse::<Tiling>().unwrap().inputs(), 4);
        for bad in [
            "",
            "2",
            "2x",
            "x2",
            "0x2",
            "5x1",
            "1x1",
            "-1x2",
            "2x2x2",
            "99999999999x2",
        ] {
            let e = bad.parse::<Tiling>().unwrap_err();
            assert!(matches!(e, Error::InvalidParameter(_)), "{bad}: {e}");
        }
    }

    #[test]
    fn windows_cover_the_frame_or_its_middle_band() {
        for (w, h, t) in [
            (1280, 966, (2, 2)),
            (1280, 966, (3, 3)),
            (1280, 966, (2, 1)),
            (1280, 966, (3, 2)),
            (640, 480, (4, 4)),
            (7, 5, (3, 1)),
        ] {
            let t = Tiling::new(t.0, t.1).unwrap();
            let ws = windows(w, h, t);
            assert_eq!(ws.len(), t.inputs());
            assert_eq!(ws[0], Window::whole(w, h));
            let grid = &ws[1..];
            let n = t.cols.max(t.rows) as f64;
            for g in grid {
                assert!(g.x >= 0.0 && g.y >= 0.0);
                assert!(g.x + g.width <= w as f64 + 1e-9 && g.y + g.height <= h as f64 + 1e-9);
                // The frame's aspect, at the zoom max(cols, rows) windows take.
                assert!((g.width / g.height - w as f64 / h as f64).abs() < 1e-9);
                let zoom = w as f64 / g.width;
                assert!(
                    (zoom - (n - (n - 1.0) * TILE_OVERLAP)).abs() < 1e-9,
                    "{zoom}"
                );
                // Inner edges are exactly those not on the frame's border.
                assert_eq!(g.inner[0], g.x > 1e-9);
                assert_eq!(g.inner[1], g.y > 1e-9);
                assert_eq!(g.inner[2], g.x + g.width < w as f64 - 1e-9);
                assert_eq!(g.inner[3], g.y + g.height < h as f64 - 1e-9);
            }
            // Every pixel centre of the covered band lies in a window: the whole frame along
            // the axis with max(cols, rows) windows, a centred band along the other.
            let lo_x = grid.iter().map(|g| g.x).fold(f64::MAX, f64::min);
            let hi_x = grid.iter().map(|g| g.x + g.width).fold(0.0, f64::max);
            let lo_y = grid.iter().map(|g| g.y).fold(f64::MAX, f64::min);
            let hi_y = grid.iter().map(|g| g.y + g.height).fold(0.0, f64::max);
            if t.cols as f64 == n {
                assert!(lo_x < 1e-9 && hi_x > w as f64 - 1e-9);
            }
            if t.rows as f64 == n {
                assert!(lo_y < 1e-9 && hi_y > h as f64 - 1e-9);
            }
            assert!(((lo_y + hi_y) / 2.0 - h as f64 / 2.0).abs() < 1e-6 || t.rows as f64 == n);
            for py in 0..h {
                for px in 0..w {
                    let (x, y) = (px as f64 + 0.5, py as f64 + 0.5);
                    if x < lo_x || x > hi_x || y < lo_y || y > hi_y {
                        continue;
                    }
                    assert!(grid.iter().any(|g| x >= g.x
                        && x <= g.x + g.width
                        && y >= g.y
                        && y <= g.y + g.height));
                }
            }
            // Neighbours overlap by the stated share of a window.
            if t.cols > 1 {
                let (a, b) = (&grid[0], &grid[1]);
                let overlap = a.x + a.width - b.x;
                assert!((overlap / a.width - TILE_OVERLAP).abs() < 1e-9, "{overlap}");
            }
        }
    }

    #[test]
    fn window_candidates_move_to_the_frame_and_lose_cut_objects() {
        let t = Tiling::new(2, 1).unwrap();
        let ws = windows(1000, 500, t);
        let right = ws[2];
        assert_eq!(right.inner, [true, true, false, true]);
        // Model pixels are 2 window pixels; the window is 571.4 x 285.7 at (428.6, 107.1).
        let to = to_frame(
            &Transform {
                sx: 2.0,
                sy: 2.0,
                ox: 0.0,
                oy: 0.0,
            },
            &right,
        );
        let bx = |a: f64, b: f64| Candidate {
            class_id: 0,
            score: 0.9,
            shape: Shape::Box {
                x1: a,
                y1: 10.0,
                x2: b,
                y2: 20.0,
            },
        };
        // At 1 model px from the left (inner) edge: cut, dropped. At 3 px: kept. At the right
        // edge (the frame's border): kept.
        let out = window_candidates(
            vec![bx(1.0, 5.0), bx(3.0, 5.0), bx(280.0, 285.7)],
            &to,
            &right,
        );
        assert_eq!(out.len(), 2);
        let Shape::Box { x1, y1, .. } = out[0].shape else {
            panic!("{:?}", out[0].shape)
        };
        assert!((x1 - (right.x + 6.0)).abs() < 1e-9 && (y1 - (right.y + 20.0)).abs() < 1e-9);
    }

    fn bx(class_id: usize, score: f32, r: [f64; 4]) -> Candidate {
        Candidate {
            class_id,
            score,
            shape: Shape::Box {
                x1: r[0],
                y1: r[1],
                x2: r[2],
                y2: r[3],
            },
        }
    }

    #[test]
    fn a_window_candidate_needs_evidence_of_its_class_from_the_whole_frame() {
        let whole = [
            bx(1, 0.03, [100.0, 100.0, 120.0, 150.0]),
            bx(0, 0.9, [300.0, 100.0, 400.0, 160.0]),
            // Below the evidence score: no evidence.
            bx(1, 0.01, [500.0, 100.0, 520.0, 150.0]),
        ];
        let ev = evidence(&whole);
        assert_eq!(ev.len(), 2);
        let out = confirmed(
            vec![
                bx(1, 0.8, [102.0, 98.0, 122.0, 152.0]), // the faint person, seen better: kept
                bx(0, 0.8, [102.0, 98.0, 122.0, 152.0]), // same place, other class: dropped
                bx(1, 0.8, [500.0, 100.0, 520.0, 150.0]), // only a 0.01 whole candidate
                bx(1, 0.8, [100.0, 100.0, 120.0, 108.0]), // IoU 0.16 with the evidence
                bx(0, 0.5, [310.0, 100.0, 400.0, 160.0]), // IoU 0.9: kept
            ],
            &ev,
        );
        let kept: Vec<_> = out
            .iter()
            .map(|c| (c.class_id, c.shape.envelope()[0]))
            .collect();
        assert_eq!(kept, [(1, 102.0), (0, 310.0)]);
    }

    #[test]
    fn fragments_inside_a_better_candidate_of_their_class_go() {
        let kept = vec![
            bx(1, 0.9, [0.0, 0.0, 20.0, 60.0]),
            bx(1, 0.8, [2.0, 0.0, 18.0, 30.0]), // all inside the first: dropped
            bx(0, 0.7, [2.0, 0.0, 18.0, 30.0]), // other class: kept
            bx(1, 0.6, [10.0, 0.0, 30.0, 60.0]), // half inside (0.5 ≤ 0.6): kept
            bx(1, 0.5, [0.0, 0.0, 40.0, 80.0]), // contains the first, not inside it: kept
        ];
        let out = drop_fragments(kept);
        let scores: Vec<f32> = out.iter().map(|c| c.score).collect();
        assert_eq!(scores, [0.9, 0.7, 0.6, 0.5]);
    }
}
