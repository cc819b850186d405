//! Average precision at one IoU threshold, two ways:
//!
//! - **COCO 101-point** exactly as pycocotools' `COCOeval` (`evaluateImg` + `accumulate`): per
//!   image, detections by score (stable), at most `max_dets`; each takes the unmatched ground
//!   truth of highest IoU ≥ the threshold (crowd regions may match many and are ignored); over
//!   images, detections merged by score (stable, image order), precision made monotone and read at
//!   recall 0, 0.01, …, 1. A category without ground truth has no AP (−1 in pycocotools) and is
//!   left out of the mean.
//! - **VOC all-point** as PASCAL VOC 2010+ (and WoodScape's evaluation): detections of all images by
//!   score; each is a true positive when its best-IoU ground truth has IoU > the threshold and
//!   was not taken yet (else a false positive); AP is the area under the monotone
//!   precision envelope. Crowd regions play VOC's "difficult": neither positive nor negative.
//!
//! Written here because AP over arbitrary shape IoUs (rotated boxes, ellipses, polygons) is what
//! no evaluation crate offers; the COCO path is checked against pycocotools in
//! `tests/crosscheck/coco_eval.py`.

/// One image's detections and ground truths of one category.
#[derive(Debug, Clone, Default)]
pub struct ImageCase {
    pub scores: Vec<f32>,
    pub crowd: Vec<bool>,
    /// ious[d][g]: detection d against ground truth g.
    pub ious: Vec<Vec<f64>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    Coco101,
    VocAllPoint,
}

/// Sorts indices by descending score, ties in input order (numpy's mergesort of −score).
fn by_score(scores: &[f32]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|a, b| scores[*b].total_cmp(&scores[*a]));
    idx
}

/// AP over the images of one category; None when it has no (non-crowd) ground truth.
pub fn average_precision(
    images: &[ImageCase],
    threshold: f64,
    interp: Interpolation,
    max_dets: usize,
) -> Option<f64> {
    match interp {
        Interpolation::Coco101 => coco(images, threshold, max_dets),
        Interpolation::VocAllPoint => voc(images, threshold),
    }
}

fn coco(images: &[ImageCase], threshold: f64, max_dets: usize) -> Option<f64> {
    let mut scored: Vec<(f32, bool)> = Vec::new(); // (score, true positive) of counted dets
    let mut npig = 0usize;
    for img in images {
        // Ground truths: non-crowd first (stable), as pycocotools sorts by its ignore flag.
        let mut gts: Vec<usize> = (0..img.crowd.len()).collect();
        gts.sort_by_key(|g| img.crowd[*g]);
        npig += img.crowd.iter().filter(|c| !**c).count();
        let mut taken = vec![false; img.crowd.len()];
        for d in by_score(&img.scores).into_iter().take(max_dets) {
            let mut best = threshold.min(1.0 - 1e-10);
            let mut m: Option<usize> = None;
            for &g in &gts {
                if taken[g] && !img.crowd[g] {
                    continue;
                }
                if m.is_some_and(|m| !img.crowd[m]) && img.crowd[g] {
                    break;
                }
                let iou = img.ious[d][g];
                if iou < best {
                    continue;
                }
                best = iou;
                m = Some(g);
            }
            match m {
                Some(g) if img.crowd[g] => {} // matched a crowd region: ignored
                Some(g) => {
                    taken[g] = true;
                    scored.push((img.scores[d], true));
                }
                None => scored.push((img.scores[d], false)),
            }
        }
    }
    if npig == 0 {
        return None;
    }
    let order = by_score(&scored.iter().map(|s| s.0).collect::<Vec<_>>());
    let (mut tp, mut fp) = (0.0f64, 0.0f64);
    let mut recall = Vec::with_capacity(order.len());
    let mut precision = Vec::with_capacity(order.len());
    for i in order {
        if scored[i].1 {
            tp += 1.0;
        } else {
            fp += 1.0;
        }
        recall.push(tp / npig as f64);
        precision.push(tp / (tp + fp + f64::EPSILON));
    }
    for i in (1..precision.len()).rev() {
        if precision[i] > precision[i - 1] {
            precision[i - 1] = precision[i];
        }
    }
    let mut sum = 0.0;
    for k in 0..=100 {
        let r = k as f64 / 100.0;
        // searchsorted(recall, r, side='left'): the first index with recall >= r.
        let at = recall.partition_point(|x| *x < r);
        if at < precision.len() {
            sum += precision[at];
        }
    }
    Some(sum / 101.0)
}

fn voc(images: &[ImageCase], threshold: f64) -> Option<f64> {
    let npos: usize = images
        .iter()
        .map(|i| i.crowd.iter().filter(|c| !**c).count())
        .sum();
    if npos == 0 {
        return None;
    }
    let mut dets: Vec<(f32, usize, usize)> = Vec::new(); // (score, image, det)
    for (k, img) in images.iter().enumerate() {
        dets.extend(img.scores.iter().enumerate().map(|(d, s)| (*s, k, d)));
    }
    let order = by_score(&dets.iter().map(|d| d.0).collect::<Vec<_>>());
    let mut taken: Vec<Vec<bool>> = images.iter().map(|i| vec![false; i.crowd.len()]).collect();
    let (mut tp, mut fp) = (0.0f64, 0.0f64);
    let (mut rec, mut prec) = (vec![0.0], vec![0.0]);
    for i in order {
        let (_, k, d) = dets[i];
        let img = &images[k];
        let best = (0..img.crowd.len()).max_by(|a, b| img.ious[d][*a].total_cmp(&img.ious[d][*b]));
        match best {
            Some(g) if img.ious[d][g] > threshold => {
                if img.crowd[g] {
                    continue;
                }
                if taken[k][g] {
                    fp += 1.0;
                } else {
                    taken[k][g] = true;
                    tp += 1.0;
                }
            }
            _ => fp += 1.0,
        }
        rec.push(tp / npos as f64);
        prec.push(tp / (tp + fp).max(f64::EPSILON));
    }
    rec.push(1.0);
    prec.push(0.0);
    for i in (0..prec.len() - 1).rev() {
        prec[i] = prec[i].max(prec[i + 1]);
    }
    Some(
        (1..rec.len())
            .filter(|i| rec[*i] != rec[i - 1])
            .map(|i| (rec[i] - rec[i - 1]) * prec[i])
            .sum(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case(scores: &[f32], ious: &[&[f64]]) -> ImageCase {
        ImageCase {
            scores: scores.to_vec(),
            crowd: vec![false; ious.first().map_or(0, |r| r.len())],
            ious: ious.iter().map(|r| r.to_vec()).collect(),
        }
    }

    #[test]
    fn perfect_detections_score_one_and_misses_cost_recall() {
        let perfect = [case(&[0.9, 0.8], &[&[0.9, 0.0], &[0.0, 0.7]])];
        for interp in [Interpolation::Coco101, Interpolation::VocAllPoint] {
            assert_eq!(average_precision(&perfect, 0.5, interp, 100), Some(1.0));
        }
        // One of two objects found: VOC area 0.5; COCO reads precision 1 at recall 0…0.5.
        let half = [case(&[0.9], &[&[0.9, 0.0]])];
        assert_eq!(
            average_precision(&half, 0.5, Interpolation::VocAllPoint, 100),
            Some(0.5)
        );
        let coco = average_precision(&half, 0.5, Interpolation::Coco101, 100).unwrap();
        assert!((coco - 51.0 / 101.0).abs() < 1e-12, "{coco}");
    }

    #[test]
    fn a_duplicate_is_a_false_positive_and_no_ground_truth_means_no_ap() {
        // Two detections on one object, the better-scored one first: TP then FP.
        let dup = [case(&[0.9, 0.8], &[&[0.8], &[0.7]])];
        assert_eq!(
            average_precision(&dup, 0.5, Interpolation::VocAllPoint, 100),
            Some(1.0)
        );
        // A false positive ranked above the true one halves the precision at full recall.
        let fp_first = [case(&[0.9, 0.8], &[&[0.1], &[0.7]])];
        assert_eq!(
            average_precision(&fp_first, 0.5, Interpolation::VocAllPoint, 100),
            Some(0.5)
        );
        assert_eq!(
            average_precision(&[case(&[0.5], &[&[]])], 0.5, Interpolation::Coco101, 100),
            None
        );
        // COCO's per-image cap: with max_dets 1 the second (true) detection is never seen.
        let capped = average_precision(&fp_first, 0.5, Interpolation::Coco101, 1).unwrap();
        assert_eq!(capped, 0.0);
    }
}
