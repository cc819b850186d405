//! Objects followed over time, on the ground around the car: one tracker per stream of frame
//! sets, fed each set's merged world objects ([`crate::engine::world`]).
//!
//! - Each track is a constant-velocity Kalman filter in the vehicle frame ([`kalman`]), with
//!   per-class noise. Before a set is taken in, every track is moved into the set's vehicle
//!   frame by the ego motion the client sent (none: the car stood still), then predicted to
//!   the set's time: the client's stamps, never the server's clock.
//! - Association in two stages, as ByteTrack does: objects scoring at least
//!   [`TrackerConfig::high_score`] against every track, then the weaker ones (down to
//!   `low_score`) against the confirmed and lost tracks left. A pair's cost mixes the
//!   Mahalanobis distance of the object from the track's prediction (gated at
//!   [`TrackerConfig::gate_chi2`]) with how much of its footprint lies near the track's last
//!   footprint carried forward; the Hungarian method picks the pairs ([`assign`]). Only
//!   objects of the track's class match.
//! - Lifecycle: an unmatched strong object starts a *tentative* track; `min_hits` matches make
//!   it *confirmed*; a confirmed track that misses is *lost* and coasts on its prediction
//!   (through occlusions and camera seams) until `max_coast_s` passes, then it is deleted; a
//!   tentative one that misses is deleted at once. At most `max_tracks` live at a time. An
//!   object near a live track of its class (within its gate and 0.7 m for people, 1.5 m for
//!   vehicles) starts none: a second view of an object the world map left unmerged.

pub mod assign;
pub mod kalman;

use serde::Serialize;

use crate::engine::world::{WorldObject, is_vehicle};
use crate::geometry::shape::Point;

use kalman::Kalman;

/// How the tracker behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    pub high_score: f32,
    pub low_score: f32,
    /// A new track needs an object scoring at least this.
    pub birth_score: f32,
    /// Matches that confirm a track.
    pub min_hits: u32,
    /// A lost track is deleted once it has not been matched for this long (s).
    pub max_coast_s: f64,
    /// Tracks alive at most (births past it are refused).
    pub max_tracks: usize,
    /// The Mahalanobis gate (χ², 2 degrees of freedom; 13.8 keeps 99.9 % of true matches).
    pub gate_chi2: f64,
    /// A time gap past which the stream starts over (s).
    pub max_gap_s: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            high_score: 0.5,
            low_score: 0.1,
            birth_score: 0.6,
            min_hits: 3,
            max_coast_s: 1.0,
            max_tracks: 256,
            gate_chi2: 13.8,
            max_gap_s: 5.0,
        }
    }
}

/// The car's motion since the previous set, as the client measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EgoMotion {
    /// Speed (m/s, forward) and yaw rate (rad/s, left positive), held over the interval.
    Twist { speed_mps: f64, yaw_rate_rps: f64 },
    /// The car's pose in a fixed odometry frame: x, y (m) and yaw (rad).
    Pose { x: f64, y: f64, yaw: f64 },
}

/// Per-class noise: measurement (m, one sigma, at the car and per metre of range),
/// acceleration (m/s²) and the unknown birth velocity (m/s).
fn noise(class: &str) -> (f64, f64, f64, f64) {
    if is_vehicle(class) {
        (0.3, 0.04, 3.0, 4.0)
    } else {
        (0.15, 0.03, 1.5, 1.5)
    }
}

/// How near (m, and within the gate) a live track of its class an object may come and still
/// start a track: two people side by side are further apart than this, and so are two
/// parked cars' footprints.
fn birth_clearance(class: &str) -> f64 {
    if is_vehicle(class) { 1.5 } else { 0.7 }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackState {
    Tentative,
    Confirmed,
    Lost,
}

/// One track as a stream answer shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Track {
    pub id: u64,
    pub class: String,
    pub state: TrackState,
    /// Vehicle frame (x forward, y left), m and m/s; the velocity is over the ground when the
    /// client sends the ego motion.
    pub position: Point,
    pub velocity: Point,
    pub position_cov: [[f64; 2]; 2],
    pub velocity_cov: [[f64; 2]; 2],
    /// The footprint of the object it was last matched to.
    pub footprint: Vec<Point>,
    /// `(camera, detection index)` of this set's detections it was made from (empty when it
    /// coasts).
    pub sources: Vec<(String, usize)>,
    pub score: f32,
    /// Seconds since its birth, and its matches.
    pub age_s: f64,
    pub hits: u32,
}

struct Live {
    id: u64,
    class: String,
    state: TrackState,
    kf: Kalman,
    footprint: Vec<Point>,
    sources: Vec<(String, usize)>,
    score: f32,
    born_ns: i64,
    last_hit_ns: i64,
    hits: u32,
}

/// One stream's tracks.
pub struct Tracker {
    config: TrackerConfig,
    tracks: Vec<Live>,
    next_id: u64,
    last_ns: Option<i64>,
    last_pose: Option<[f64; 3]>,
}

/// Why a set was not taken in.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    #[error("frame set time {now} ns is before the previous set's {last} ns")]
    TimeBackwards { now: i64, last: i64 },
}

impl Tracker {
    pub fn new(config: TrackerConfig) -> Tracker {
        Tracker {
            config,
            tracks: Vec::new(),
            next_id: 1,
            last_ns: None,
            last_pose: None,
        }
    }

    /// Tracks alive now.
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// Takes in one frame set's objects at `t_ns` (the client's time of the set) and returns
    /// every live track.
    pub fn update(
        &mut self,
        t_ns: i64,
        ego: Option<EgoMotion>,
        objects: &[WorldObject],
    ) -> Result<Vec<Track>, TrackError> {
        let dt = match self.last_ns {
            Some(last) if t_ns < last => return Err(TrackError::TimeBackwards { now: t_ns, last }),
            Some(last) => (t_ns - last) as f64 * 1e-9,
            None => 0.0,
        };
        if dt > self.config.max_gap_s {
            self.tracks.clear();
            self.last_pose = None;
        }
        self.last_ns = Some(t_ns);
        self.move_frame(dt, ego);
        for t in &mut self.tracks {
            t.kf.predict(dt, noise(&t.class).2);
        }
        let cfg = self.config.clone();
        let strong: Vec<usize> = (0..objects.len())
            .filter(|&i| objects[i].score >= cfg.high_score)
            .collect();
        let weak: Vec<usize> = (0..objects.len())
            .filter(|&i| objects[i].score >= cfg.low_score && objects[i].score < cfg.high_score)
            .collect();
        let all: Vec<usize> = (0..self.tracks.len()).collect();
        let first = self.associate(&all, &strong, objects);
        let matched_tracks: Vec<usize> = first.iter().map(|p| p.0).collect();
        let left: Vec<usize> = all
            .iter()
            .copied()
            .filter(|t| {
                !matched_tracks.contains(t) && self.tracks[*t].state != TrackState::Tentative
            })
            .collect();
        let second = self.associate(&left, &weak, objects);
        let mut hit = vec![false; self.tracks.len()];
        let mut used = vec![false; objects.len()];
        for &(t, o) in first.iter().chain(&second) {
            hit[t] = true;
            used[o] = true;
            let obj = &objects[o];
            let tr = &mut self.tracks[t];
            let (r0, r1, _, _) = noise(&tr.class);
            tr.kf.update(obj.position, r0 + r1 * range(obj.position));
            tr.footprint.clone_from(&obj.footprint);
            tr.sources.clone_from(&obj.sources);
            tr.score = obj.score;
            tr.last_hit_ns = t_ns;
            tr.hits += 1;
            if tr.hits >= cfg.min_hits {
                tr.state = TrackState::Confirmed;
            }
        }
        for (t, tr) in self.tracks.iter_mut().enumerate() {
            if !hit[t] {
                tr.sources.clear();
                if tr.state == TrackState::Confirmed {
                    tr.state = TrackState::Lost;
                }
            }
        }
        let coast_ns = (cfg.max_coast_s * 1e9) as i64;
        let mut k = 0;
        self.tracks.retain(|tr| {
            let keep =
                hit[k] || (tr.state != TrackState::Tentative && t_ns - tr.last_hit_ns <= coast_ns);
            k += 1;
            keep
        });
        for &o in &strong {
            if used[o] || objects[o].score < cfg.birth_score || self.tracks.len() >= cfg.max_tracks
            {
                continue;
            }
            let obj = &objects[o];
            let (r0, r1, _, v0) = noise(&obj.class);
            // Within the gate of a track of its class (one matched in this set, or born from
            // another object of it): a second view of that object, whose footprints the
            // world map did not merge (two cameras' contact lines of one person, each a
            // little off), not a new one.
            let r = r0 + r1 * range(obj.position);
            let near = birth_clearance(&obj.class);
            if self.tracks.iter().any(|t| {
                let p = t.kf.position();
                t.class == obj.class
                    && (p[0] - obj.position[0]).hypot(p[1] - obj.position[1]) <= near
                    && t.kf.mahalanobis2(obj.position, r) <= cfg.gate_chi2
            }) {
                continue;
            }
            self.tracks.push(Live {
                id: self.next_id,
                class: obj.class.clone(),
                state: if cfg.min_hits <= 1 {
                    TrackState::Confirmed
                } else {
                    TrackState::Tentative
                },
                kf: Kalman::new(obj.position, r0 + r1 * range(obj.position), v0),
                footprint: obj.footprint.clone(),
                sources: obj.sources.clone(),
                score: obj.score,
                born_ns: t_ns,
                last_hit_ns: t_ns,
                hits: 1,
            });
            self.next_id += 1;
        }
        Ok(self.tracks.iter().map(|t| t.view(t_ns)).collect())
    }

    /// Moves every track into the vehicle frame of this set.
    fn move_frame(&mut self, dt: f64, ego: Option<EgoMotion>) {
        let (dx, dy, dth) = match ego {
            None => (0.0, 0.0, 0.0),
            Some(EgoMotion::Twist {
                speed_mps,
                yaw_rate_rps,
            }) => {
                let th = yaw_rate_rps * dt;
                // The arc driven, as its chord at the mean heading.
                let d = speed_mps * dt;
                (d * (th / 2.0).cos(), d * (th / 2.0).sin(), th)
            }
            Some(EgoMotion::Pose { x, y, yaw }) => {
                let prev = self.last_pose.replace([x, y, yaw]);
                match prev {
                    None => (0.0, 0.0, 0.0),
                    Some([px, py, pyaw]) => {
                        // The new origin in the previous vehicle frame.
                        let (s, c) = (-pyaw).sin_cos();
                        let (wx, wy) = (x - px, y - py);
                        (c * wx - s * wy, s * wx + c * wy, yaw - pyaw)
                    }
                }
            }
        };
        if dx != 0.0 || dy != 0.0 || dth != 0.0 {
            for t in &mut self.tracks {
                t.kf.to_moved_frame(dx, dy, dth);
            }
        }
    }

    /// The `(track, object)` pairs among `tracks` × `objects`, of the same class and within
    /// the gate, of least total cost.
    fn associate(
        &self,
        tracks: &[usize],
        objects: &[usize],
        all: &[WorldObject],
    ) -> Vec<(usize, usize)> {
        if tracks.is_empty() || objects.is_empty() {
            return Vec::new();
        }
        let costs: Vec<Vec<Option<f64>>> = tracks
            .iter()
            .map(|&t| {
                let tr = &self.tracks[t];
                objects
                    .iter()
                    .map(|&o| {
                        let obj = &all[o];
                        if obj.class != tr.class {
                            return None;
                        }
                        let (r0, r1, _, _) = noise(&tr.class);
                        let d2 = tr
                            .kf
                            .mahalanobis2(obj.position, r0 + r1 * range(obj.position));
                        // NaN (a degenerate covariance) is outside the gate too.
                        if d2.is_nan() || d2 > self.config.gate_chi2 {
                            return None;
                        }
                        let overlap = footprint_overlap(tr, obj);
                        Some(0.7 * d2 / self.config.gate_chi2 + 0.3 * (1.0 - overlap))
                    })
                    .collect()
            })
            .collect();
        assign::assign(&costs)
            .into_iter()
            .map(|(r, c)| (tracks[r], objects[c]))
            .collect()
    }
}

/// How far a point is from the car's origin (m).
fn range(p: Point) -> f64 {
    p[0].hypot(p[1])
}

/// The share of `obj`'s footprint points within 0.3 m of the track's last footprint, moved to
/// the track's predicted position (1 when either is empty: no evidence either way).
fn footprint_overlap(tr: &Live, obj: &WorldObject) -> f64 {
    if tr.footprint.is_empty() || obj.footprint.is_empty() {
        return 1.0;
    }
    // The last footprint was in an earlier frame: re-anchor it on the prediction.
    let centroid = |f: &[Point]| {
        let n = f.len() as f64;
        let s = f.iter().fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
        [s[0] / n, s[1] / n]
    };
    let c = centroid(&tr.footprint);
    let p = tr.kf.position();
    let shift = [p[0] - c[0], p[1] - c[1]];
    let near = obj
        .footprint
        .iter()
        .filter(|q| {
            tr.footprint
                .iter()
                .any(|f| (f[0] + shift[0] - q[0]).hypot(f[1] + shift[1] - q[1]) <= 0.3)
        })
        .count();
    near as f64 / obj.footprint.len() as f64
}

impl Live {
    fn view(&self, t_ns: i64) -> Track {
        Track {
            id: self.id,
            class: self.class.clone(),
            state: self.state,
            position: self.kf.position(),
            velocity: self.kf.velocity(),
            position_cov: self.kf.cov(0),
            velocity_cov: self.kf.cov(2),
            footprint: self.footprint.clone(),
            sources: self.sources.clone(),
            score: self.score,
            age_s: (t_ns - self.born_ns) as f64 * 1e-9,
            hits: self.hits,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests;
