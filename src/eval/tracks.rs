//! Tracking metrics: CLEAR MOT (MOTA, MOTP; matches, misses, false positives, identity
//! switches) and the identity measures (IDF1, IDTP/IDFP/IDFN), computed the way `motmetrics`
//! (the reference implementation, `tests/crosscheck/motmetrics_check.py`) computes them, on
//! ground-plane positions: a truth object and a track may pair within `max_distance_m`.
//! Besides, identity switches at a camera hand-over (the object's camera changed since its
//! last frame) are counted apart.
//!
//! Per frame: pairs of the previous frame that are still within reach stay paired; the rest
//! are paired by the Hungarian method (as many pairs as possible, then the least distance); a
//! truth object paired to another track than before is a switch. IDF1 pairs truth and track
//! identities once for the whole sequence, maximising the frames they share within reach.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use pathfinding::kuhn_munkres::{kuhn_munkres, kuhn_munkres_min};
use pathfinding::matrix::Matrix;
use serde::{Deserialize, Serialize};

/// One object (truth) or track (hypothesis) in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackPoint {
    pub frame: u64,
    pub id: u64,
    pub x: f64,
    pub y: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<String>,
    /// The camera that sees it (truth): for hand-over switches.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<String>,
    /// Velocity (m/s), when known: the speed errors of matched pairs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vy: Option<f64>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MotMetrics {
    pub num_frames: u64,
    pub num_objects: u64,
    pub num_predictions: u64,
    pub num_matches: u64,
    pub num_switches: u64,
    pub num_false_positives: u64,
    pub num_misses: u64,
    pub mota: f64,
    /// Mean distance of the matched pairs (m).
    pub motp: f64,
    pub idtp: u64,
    pub idfp: u64,
    pub idfn: u64,
    pub idf1: f64,
    /// Times a truth object's camera changed between two of its frames.
    pub handovers: u64,
    /// Switches at such a change.
    pub handover_switches: u64,
}

const SCALE: f64 = 1e6;

/// The metrics of `tracks` against `truth`.
pub fn mot(truth: &[TrackPoint], tracks: &[TrackPoint], max_distance_m: f64) -> MotMetrics {
    mot_with(truth, tracks, |_| max_distance_m, |_, _| {})
}

/// [`mot`] with each truth object's reach given by `gate`, calling `matched` with every
/// pair of a frame (switches included).
pub fn mot_with(
    truth: &[TrackPoint],
    tracks: &[TrackPoint],
    gate: impl Fn(&TrackPoint) -> f64,
    mut matched: impl FnMut(&TrackPoint, &TrackPoint),
) -> MotMetrics {
    let mut by_frame: BTreeMap<u64, (Vec<&TrackPoint>, Vec<&TrackPoint>)> = BTreeMap::new();
    for t in truth {
        by_frame.entry(t.frame).or_default().0.push(t);
    }
    for h in tracks {
        by_frame.entry(h.frame).or_default().1.push(h);
    }
    let mut m = MotMetrics {
        num_frames: by_frame.len() as u64,
        num_objects: truth.len() as u64,
        num_predictions: tracks.len() as u64,
        ..MotMetrics::default()
    };
    let mut paired: HashMap<u64, u64> = HashMap::new(); // truth id → its last track
    let mut last_camera: HashMap<u64, Option<&str>> = HashMap::new();
    let mut shared: HashMap<(u64, u64), u64> = HashMap::new(); // frames within reach
    let mut dist_sum = 0.0;
    for (objs, hyps) in by_frame.values() {
        let d: Vec<Vec<Option<f64>>> = objs
            .iter()
            .map(|o| {
                hyps.iter()
                    .map(|h| {
                        let d = (o.x - h.x).hypot(o.y - h.y);
                        (d <= gate(o)).then_some(d)
                    })
                    .collect()
            })
            .collect();
        for (i, o) in objs.iter().enumerate() {
            for (j, h) in hyps.iter().enumerate() {
                if d[i][j].is_some() {
                    *shared.entry((o.id, h.id)).or_default() += 1;
                }
            }
        }
        let mut o_used = vec![false; objs.len()];
        let mut h_used = vec![false; hyps.len()];
        // 1. Pairs that are still within reach stay.
        for (i, o) in objs.iter().enumerate() {
            let Some(&hprev) = paired.get(&o.id) else {
                continue;
            };
            if let Some(j) = (0..hyps.len()).find(|&j| !h_used[j] && hyps[j].id == hprev)
                && let Some(dij) = d[i][j]
            {
                o_used[i] = true;
                h_used[j] = true;
                m.num_matches += 1;
                dist_sum += dij;
                matched(o, hyps[j]);
            }
        }
        // 2. The rest: as many pairs as possible, then the least distance.
        let rows: Vec<usize> = (0..objs.len()).filter(|&i| !o_used[i]).collect();
        let cols: Vec<usize> = (0..hyps.len()).filter(|&j| !h_used[j]).collect();
        for (i, j) in least_distance_pairs(&d, &rows, &cols) {
            let (o, h) = (objs[i], hyps[j]);
            let cam = o.camera.as_deref();
            if paired.get(&o.id).is_some_and(|&p| p != h.id) {
                m.num_switches += 1;
                if last_camera.get(&o.id).is_some_and(|&c| c != cam) {
                    m.handover_switches += 1;
                }
            } else {
                m.num_matches += 1;
            }
            dist_sum += d[i][j].unwrap_or(0.0);
            matched(o, h);
            o_used[i] = true;
            h_used[j] = true;
            paired.insert(o.id, h.id);
        }
        m.num_misses += o_used.iter().filter(|u| !**u).count() as u64;
        m.num_false_positives += h_used.iter().filter(|u| !**u).count() as u64;
        for o in objs {
            let cam = o.camera.as_deref();
            if let Some(&prev) = last_camera.get(&o.id)
                && prev != cam
            {
                m.handovers += 1;
            }
            last_camera.insert(o.id, cam);
        }
    }
    let detections = m.num_matches + m.num_switches;
    m.mota = if m.num_objects == 0 {
        f64::NAN
    } else {
        1.0 - (m.num_misses + m.num_switches + m.num_false_positives) as f64 / m.num_objects as f64
    };
    m.motp = if detections == 0 {
        f64::NAN
    } else {
        dist_sum / detections as f64
    };
    m.idtp = identity_matches(truth, tracks, &shared);
    m.idfn = m.num_objects - m.idtp;
    m.idfp = m.num_predictions - m.idtp;
    let denom = (m.num_objects + m.num_predictions) as f64;
    m.idf1 = if denom == 0.0 {
        f64::NAN
    } else {
        2.0 * m.idtp as f64 / denom
    };
    m
}

/// Hungarian pairs among `rows` × `cols` of `d` (None: out of reach): the most pairs, then
/// the least total distance. Returns (row, col) indices into `d`.
fn least_distance_pairs(
    d: &[Vec<Option<f64>>],
    rows: &[usize],
    cols: &[usize],
) -> Vec<(usize, usize)> {
    if rows.is_empty() || cols.is_empty() {
        return Vec::new();
    }
    let n = rows.len().max(cols.len());
    let finite: i64 = rows
        .iter()
        .flat_map(|&i| cols.iter().filter_map(move |&j| d[i][j]))
        .map(|v| (v * SCALE).round() as i64)
        .sum();
    // Dearer than every finite pair together: a pair out of reach is never worth taking.
    let forbidden = 2 * finite + 1;
    let mut m = Matrix::new(n, n, forbidden);
    for (r, &i) in rows.iter().enumerate() {
        for (c, &j) in cols.iter().enumerate() {
            if let Some(v) = d[i][j] {
                m[(r, c)] = (v * SCALE).round() as i64;
            }
        }
    }
    let (_, assign) = kuhn_munkres_min(&m);
    let mut out: Vec<(usize, usize)> = assign
        .into_iter()
        .enumerate()
        .filter(|&(r, c)| r < rows.len() && c < cols.len() && m[(r, c)] < forbidden)
        .map(|(r, c)| (rows[r], cols[c]))
        .collect();
    out.sort_unstable();
    out
}

/// IDTP: truth and track identities paired once for the sequence, maximising the frames
/// each pair shares within reach.
fn identity_matches(
    truth: &[TrackPoint],
    tracks: &[TrackPoint],
    shared: &HashMap<(u64, u64), u64>,
) -> u64 {
    let oids: Vec<u64> = truth
        .iter()
        .map(|t| t.id)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let hids: Vec<u64> = tracks
        .iter()
        .map(|t| t.id)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    if oids.is_empty() || hids.is_empty() {
        return 0;
    }
    let n = oids.len().max(hids.len());
    let mut w = Matrix::new(n, n, 0i64);
    for (r, o) in oids.iter().enumerate() {
        for (c, h) in hids.iter().enumerate() {
            w[(r, c)] = shared.get(&(*o, *h)).copied().unwrap_or(0) as i64;
        }
    }
    let (total, _) = kuhn_munkres(&w);
    total.max(0) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(frame: u64, id: u64, x: f64, camera: &str) -> TrackPoint {
        TrackPoint {
            frame,
            id,
            x,
            y: 0.0,
            class: None,
            camera: Some(camera.into()),
            vx: None,
            vy: None,
        }
    }

    #[test]
    fn a_switch_at_a_hand_over_is_counted_as_one() {
        // One object walks from FV into MVL; the tracker changes its id when it crosses.
        let truth: Vec<_> = (0..6)
            .map(|f| p(f, 1, f as f64, if f < 3 { "FV" } else { "MVL" }))
            .collect();
        let tracks: Vec<_> = (0..6)
            .map(|f| p(f, if f < 3 { 7 } else { 8 }, f as f64 + 0.1, ""))
            .collect();
        let m = mot(&truth, &tracks, 1.0);
        assert_eq!(
            (
                m.num_matches,
                m.num_switches,
                m.num_misses,
                m.num_false_positives
            ),
            (5, 1, 0, 0)
        );
        assert_eq!((m.handovers, m.handover_switches), (1, 1));
        assert!((m.mota - (1.0 - 1.0 / 6.0)).abs() < 1e-12);
        assert!((m.motp - 0.1).abs() < 1e-9);
        assert_eq!((m.idtp, m.idfp, m.idfn), (3, 3, 3));
        assert!((m.idf1 - 0.5).abs() < 1e-12);
    }
}
