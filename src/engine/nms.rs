//! Class-aware greedy non-maximum suppression, one code path for every representation.
//!
//! Candidates are taken best score first; one is kept when its IoU with every kept candidate
//! of the same class is ≤ the threshold. The envelope pre-check inside [`crate::geometry::iou::iou`]
//! makes the usual case (far-apart objects) four comparisons.

use crate::engine::decode::Candidate;
pub use crate::engine::options::NmsOptions;
use crate::geometry::iou::{Prepared, iou_exceeds};

/// Returns the kept candidates, best score first.
pub fn nms(mut candidates: Vec<Candidate>, opts: &NmsOptions) -> Vec<Candidate> {
    let by_score = |a: &Candidate, b: &Candidate| b.score.total_cmp(&a.score);
    if candidates.len() > opts.max_candidates {
        if opts.max_candidates == 0 {
            return Vec::new();
        }
        candidates.select_nth_unstable_by(opts.max_candidates - 1, by_score);
        candidates.truncate(opts.max_candidates);
    }
    // Stable: equal scores keep decode order, so results are deterministic.
    candidates.sort_by(by_score);
    let mut kept: Vec<(usize, Prepared)> = Vec::new();
    let mut keep = vec![false; candidates.len()];
    for (i, c) in candidates.iter().enumerate() {
        if kept.len() >= opts.max_detections {
            break;
        }
        let p = Prepared::new(&c.shape);
        let suppressed = kept.iter().any(|(j, q)| {
            candidates[*j].class_id == c.class_id && iou_exceeds(&p, q, opts.iou_threshold)
        });
        if !suppressed {
            kept.push((i, p));
            keep[i] = true;
        }
    }
    let mut flags = keep.into_iter();
    candidates.retain(|_| flags.next().unwrap_or(false));
    candidates
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::shape::Shape;

    fn cand(class_id: usize, score: f32, x: f64) -> Candidate {
        Candidate {
            class_id,
            score,
            shape: Shape::Box {
                x1: x,
                y1: 0.0,
                x2: x + 10.0,
                y2: 10.0,
            },
        }
    }

    #[test]
    fn suppresses_same_class_overlaps_only() {
        let c = vec![
            cand(0, 0.5, 1.0), // IoU with the 0.9 box: 9/11 > 0.7 -> suppressed
            cand(0, 0.9, 0.0),
            cand(1, 0.8, 0.0),  // other class -> kept
            cand(0, 0.7, 50.0), // far away -> kept
            cand(0, 0.6, 4.0),  // IoU 6/14 -> kept
        ];
        let out = nms(c, &NmsOptions::default());
        let got: Vec<(usize, f32)> = out.iter().map(|c| (c.class_id, c.score)).collect();
        assert_eq!(got, vec![(0, 0.9), (1, 0.8), (0, 0.7), (0, 0.6)]);
    }

    #[test]
    fn caps_candidates_and_detections() {
        let c: Vec<Candidate> = (0..10)
            .map(|i| cand(0, i as f32 / 10.0, i as f64 * 100.0))
            .collect();
        let out = nms(
            c.clone(),
            &NmsOptions {
                max_detections: 3,
                ..Default::default()
            },
        );
        assert_eq!(
            out.iter().map(|c| c.score).collect::<Vec<_>>(),
            vec![0.9, 0.8, 0.7]
        );
        let out = nms(
            c,
            &NmsOptions {
                max_candidates: 2,
                ..Default::default()
            },
        );
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].score, 0.8);
    }
}
