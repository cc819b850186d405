//! `synth --scenario sequence`: moving scenes, one frame set per frame of a sequence, with
//! the identities, positions and velocities a tracker is measured by.
//!
//! A sequence is a world (fixed ground frame: the vehicle frame at its first frame) with
//! actors that keep their identity from frame to frame:
//! - parked vehicles beside the road;
//! - vehicles pulling out: parked, then from a moment of the sequence accelerating along
//!   their heading (a few degrees toward the road) up to a top speed;
//! - pedestrians walking across the car's surroundings roughly tangentially (so most pass
//!   from one camera's view into the next one's), and a few standing.
//!
//! The ego car drives at a speed and yaw rate fixed per sequence, cycling through still,
//! 2 m/s and 4 m/s, straight or turning. Each frame renders the world seen from the ego car's
//! pose at that time: every object moved into the vehicle frame, the ground's markings drawn
//! at their world place. No actor comes within 0.2 m of another or of the ego car at any
//! frame.

use std::f64::consts::{FRAC_PI_2, PI};

use crate::data::synth::scene::{Category, Object, Part, Rng, pedestrian, vehicle};
use crate::geometry::camera::Vec3;

/// How an actor moves in the world frame.
#[derive(Debug, Clone, Copy)]
enum Motion {
    Still,
    /// Constant velocity (m/s).
    Walk {
        v: [f64; 2],
    },
    /// Still until `start_s`, then accelerating along `heading` at `accel` up to `top`.
    PullOut {
        start_s: f64,
        accel: f64,
        top: f64,
        heading: f64,
    },
}

impl Motion {
    /// Displacement from its start and velocity at `t` seconds.
    fn at(self, t: f64) -> ([f64; 2], [f64; 2]) {
        match self {
            Motion::Still => ([0.0; 2], [0.0; 2]),
            Motion::Walk { v } => ([v[0] * t, v[1] * t], v),
            Motion::PullOut {
                start_s,
                accel,
                top,
                heading,
            } => {
                let tau = (t - start_s).max(0.0);
                let ramp = top / accel; // time to reach the top speed
                let (s, speed) = if tau < ramp {
                    (0.5 * accel * tau * tau, accel * tau)
                } else {
                    (0.5 * accel * ramp * ramp + top * (tau - ramp), top)
                };
                let (sn, cs) = heading.sin_cos();
                ([s * cs, s * sn], [speed * cs, speed * sn])
            }
        }
    }
}

struct Actor {
    /// The object placed at its world pose at t = 0.
    object: Object,
    motion: Motion,
}

/// The ego car's motion over a sequence: constant speed and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoPath {
    pub speed_mps: f64,
    pub yaw_rate_rps: f64,
}

impl EgoPath {
    /// The vehicle frame's pose in the world frame at `t`: x, y, yaw.
    pub fn pose(self, t: f64) -> [f64; 3] {
        let (v, w) = (self.speed_mps, self.yaw_rate_rps);
        let th = w * t;
        if w.abs() < 1e-12 {
            [v * t, 0.0, 0.0]
        } else {
            [v / w * th.sin(), v / w * (1.0 - th.cos()), th]
        }
    }
}

/// One moving world.
pub struct Sequence {
    pub ego: EgoPath,
    actors: Vec<Actor>,
}

/// One object at one frame, in the vehicle frame of that frame.
pub struct Placed {
    pub object: Object,
    /// Its velocity over the ground, in the vehicle frame's axes (m/s).
    pub velocity: [f64; 2],
}

/// The ego speeds and yaw rates sequences cycle through.
const EGO_PATHS: [(f64, f64); 6] = [
    (0.0, 0.0),
    (2.0, 0.0),
    (4.0, 0.0),
    (0.0, 0.0),
    (2.0, 0.15),
    (4.0, -0.1),
];

/// Circles that cover an object's footprint: (centre, radius); for the spacing checks.
fn circles(o: &Object) -> Vec<([f64; 2], f64)> {
    let (c, [l, w, _]) = ([o.centre[0], o.centre[1]], o.size);
    if o.category == Category::Pedestrian {
        return vec![(c, w / 2.0)];
    }
    let (s, co) = o.yaw.sin_cos();
    let step = (l - w) / 2.0;
    [-1.0, 0.0, 1.0]
        .into_iter()
        .map(|k| ([c[0] + k * step * co, c[1] + k * step * s], w / 2.0 * 1.15))
        .collect()
}

/// The ego car's circles in its own frame (4.66 × 1.76 m from x = −0.93 to 3.73).
const EGO_CIRCLES: [([f64; 2], f64); 3] =
    [([-0.03, 0.0], 1.0), ([1.4, 0.0], 1.0), ([2.83, 0.0], 1.0)];

fn apart(a: &[([f64; 2], f64)], b: &[([f64; 2], f64)], margin: f64) -> bool {
    a.iter().all(|(p, r)| {
        b.iter()
            .all(|(q, s)| (p[0] - q[0]).hypot(p[1] - q[1]) > r + s + margin)
    })
}

/// Into the frame whose pose in the world is `pose`: a world point's coordinates there.
fn to_frame(p: [f64; 2], pose: [f64; 3]) -> [f64; 2] {
    let (s, c) = pose[2].sin_cos();
    let (dx, dy) = (p[0] - pose[0], p[1] - pose[1]);
    [c * dx + s * dy, -s * dx + c * dy]
}

impl Sequence {
    /// Sequence `index` of `seed`, lasting `duration_s`; `times` are the frame times checked
    /// for clearances.
    pub fn new(seed: u64, index: u64, times: &[f64]) -> Sequence {
        let mut rng = Rng::new(seed ^ 0x5E0_0E4CE, index);
        let (speed_mps, yaw_rate_rps) = EGO_PATHS[(index % EGO_PATHS.len() as u64) as usize];
        let ego = EgoPath {
            speed_mps,
            yaw_rate_rps,
        };
        let mut seq = Sequence {
            ego,
            actors: Vec::new(),
        };
        let mid = ego.pose(times.last().copied().unwrap_or(0.0) / 2.0);
        let side = |rng: &mut Rng| {
            if rng.next().is_multiple_of(2) {
                1.0
            } else {
                -1.0
            }
        };
        let n_parked = 2 + (rng.next() % 3) as usize;
        let n_pulling = 1 + (rng.next() % 2) as usize;
        let n_walking = 3 + (rng.next() % 4) as usize;
        let n_standing = (rng.next() % 3) as usize;
        for k in 0..n_parked + n_pulling + n_walking + n_standing {
            for _attempt in 0..60 {
                let id = seq.actors.len() as u16 + 1;
                let actor = if k < n_parked + n_pulling {
                    let sd = side(&mut rng);
                    let x = mid[0] + rng.uniform(-12.0, 16.0);
                    let y = sd * rng.uniform(3.6, 5.5);
                    let back = if rng.next().is_multiple_of(2) {
                        0.0
                    } else {
                        PI
                    };
                    if k < n_parked {
                        let yaw = back + rng.uniform(-0.1, 0.1);
                        Actor {
                            object: vehicle(id, x, y, yaw, &mut rng),
                            motion: Motion::Still,
                        }
                    } else {
                        // Toward the road: heading turned by up to 0.15 rad toward y = 0.
                        let toward = -sd * if back == 0.0 { 1.0 } else { -1.0 };
                        let yaw = back + toward * rng.uniform(0.05, 0.15);
                        let motion = Motion::PullOut {
                            start_s: rng.uniform(0.0, 1.0),
                            accel: rng.uniform(1.0, 2.0),
                            top: rng.uniform(2.0, 4.0),
                            heading: yaw,
                        };
                        Actor {
                            object: vehicle(id, x, y, yaw, &mut rng),
                            motion,
                        }
                    }
                } else {
                    // Around the car's mid-sequence pose: 0.8–8 m out from its outline.
                    let az = rng.uniform(-PI, PI);
                    let gap = rng.uniform(0.8, 8.0);
                    let (s, c) = az.sin_cos();
                    let edge = (2.35 / c.abs().max(1e-9)).min(0.9 / s.abs().max(1e-9));
                    let local = [1.4 + (edge + gap) * c, (edge + gap) * s];
                    let (ms, mc) = mid[2].sin_cos();
                    let at_mid = [
                        mid[0] + mc * local[0] - ms * local[1],
                        mid[1] + ms * local[0] + mc * local[1],
                    ];
                    let walking = k < n_parked + n_pulling + n_walking;
                    let (motion, yaw, start) = if walking {
                        let dir = az + mid[2] + side(&mut rng) * FRAC_PI_2 + rng.uniform(-0.5, 0.5);
                        let speed = rng.uniform(0.8, 1.8);
                        let v = [speed * dir.cos(), speed * dir.sin()];
                        let half = times.last().copied().unwrap_or(0.0) / 2.0;
                        let start = [at_mid[0] - v[0] * half, at_mid[1] - v[1] * half];
                        (Motion::Walk { v }, dir, start)
                    } else {
                        (Motion::Still, rng.uniform(-PI, PI), at_mid)
                    };
                    Actor {
                        object: pedestrian(id, start[0], start[1], yaw, &mut rng),
                        motion,
                    }
                };
                if seq.clear(&actor, times) {
                    seq.actors.push(actor);
                    break;
                }
            }
        }
        seq
    }

    /// Whether `new` keeps 0.2 m from every actor and from the ego car at every time.
    fn clear(&self, new: &Actor, times: &[f64]) -> bool {
        times.iter().all(|&t| {
            let mine = circles(&moved(&new.object, new.motion.at(t).0));
            let pose = self.ego.pose(t);
            let ego: Vec<([f64; 2], f64)> =
                mine.iter().map(|(p, r)| (to_frame(*p, pose), *r)).collect();
            apart(&ego, &EGO_CIRCLES, 0.2)
                && self
                    .actors
                    .iter()
                    .all(|a| apart(&mine, &circles(&moved(&a.object, a.motion.at(t).0)), 0.2))
        })
    }

    /// The objects at `t` s, in the vehicle frame of that time.
    pub fn at(&self, t: f64) -> Vec<Placed> {
        let pose = self.ego.pose(t);
        let (s, c) = pose[2].sin_cos();
        self.actors
            .iter()
            .map(|a| {
                let (d, v) = a.motion.at(t);
                let world = moved(&a.object, d);
                Placed {
                    object: rigid(&world, pose),
                    velocity: [c * v[0] + s * v[1], -s * v[0] + c * v[1]],
                }
            })
            .collect()
    }
}

/// The object shifted by `d` on the ground.
fn moved(o: &Object, d: [f64; 2]) -> Object {
    let shift = |p: Vec3| [p[0] + d[0], p[1] + d[1], p[2]];
    let mut out = o.clone();
    out.centre = shift(o.centre);
    out.bound = (shift(o.bound.0), o.bound.1);
    out.parts = o.parts.iter().map(|p| part_map(p, &shift, 0.0)).collect();
    out
}

/// The object (world frame) in the frame whose world pose is `pose`.
fn rigid(o: &Object, pose: [f64; 3]) -> Object {
    let (s, c) = pose[2].sin_cos();
    let map = |p: Vec3| {
        let (dx, dy) = (p[0] - pose[0], p[1] - pose[1]);
        [c * dx + s * dy, -s * dx + c * dy, p[2]]
    };
    let mut out = o.clone();
    out.centre = map(o.centre);
    out.yaw = crate::geometry::shape::wrap_angle(o.yaw - pose[2]);
    out.bound = (map(o.bound.0), o.bound.1);
    out.parts = o
        .parts
        .iter()
        .map(|p| part_map(p, &map, -pose[2]))
        .collect();
    out
}

/// A part with its points mapped by `f`, a rigid motion that turns by `turn` about Z.
fn part_map(p: &Part, f: &impl Fn(Vec3) -> Vec3, turn: f64) -> Part {
    let (s, c) = turn.sin_cos();
    let axis = |u: Vec3| [c * u[0] - s * u[1], s * u[0] + c * u[1], u[2]];
    match *p {
        Part::Box { c: ctr, h, yaw } => Part::Box {
            c: f(ctr),
            h,
            yaw: yaw + turn,
        },
        Part::Cylinder { c: ctr, r, z0, z1 } => {
            let q = f([ctr[0], ctr[1], 0.0]);
            Part::Cylinder {
                c: [q[0], q[1]],
                r,
                z0,
                z1,
            }
        }
        Part::Sphere { c: ctr, r } => Part::Sphere { c: f(ctr), r },
        Part::Capsule { a, b, r } => Part::Capsule {
            a: f(a),
            b: f(b),
            r,
        },
        Part::Disc {
            c: ctr,
            axis: u,
            r,
            half,
        } => Part::Disc {
            c: f(ctr),
            axis: axis(u),
            r,
            half,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn times(n: usize, fps: f64) -> Vec<f64> {
        (0..n).map(|k| k as f64 / fps).collect()
    }

    #[test]
    fn objects_move_by_their_velocity_and_keep_clear_of_the_car() {
        let ts = times(30, 10.0);
        for index in 0..12 {
            let seq = Sequence::new(3, index, &ts);
            assert!(
                seq.actors.len() >= 6,
                "sequence {index}: {}",
                seq.actors.len()
            );
            let dt = 0.1;
            for k in 0..ts.len() - 1 {
                let (a, b) = (seq.at(ts[k]), seq.at(ts[k + 1]));
                let (pa, pb) = (seq.ego.pose(ts[k]), seq.ego.pose(ts[k + 1]));
                for (x, y) in a.iter().zip(&b) {
                    assert_eq!(x.object.id, y.object.id);
                    // Back into the world frame: the displacement over dt is the velocity's
                    // (the mean of both ends' for an accelerating car).
                    let w = |p: &Placed, pose: [f64; 3]| {
                        let (s, c) = pose[2].sin_cos();
                        let q = p.object.centre;
                        let v = p.velocity;
                        (
                            [pose[0] + c * q[0] - s * q[1], pose[1] + s * q[0] + c * q[1]],
                            [c * v[0] - s * v[1], s * v[0] + c * v[1]],
                        )
                    };
                    let ((p0, v0), (p1, v1)) = (w(x, pa), w(y, pb));
                    for i in 0..2 {
                        let moved = p1[i] - p0[i];
                        let expect = (v0[i] + v1[i]) / 2.0 * dt;
                        assert!(
                            (moved - expect).abs() < 0.03,
                            "sequence {index} frame {k} object {}: moved {moved}, expected {expect}",
                            x.object.id
                        );
                    }
                }
                // Clear of the ego car (its circles, 0.2 m apart) at every frame.
                for p in &a {
                    assert!(apart(&circles(&p.object), &EGO_CIRCLES, 0.19));
                }
            }
        }
    }

    #[test]
    fn a_still_object_seen_from_a_moving_car_moves_back_past_it() {
        let ts = times(11, 10.0);
        let seq = (0..6)
            .map(|i| Sequence::new(5, i, &ts))
            .find(|s| s.ego.speed_mps == 4.0 && s.ego.yaw_rate_rps == 0.0)
            .unwrap();
        let k = seq
            .actors
            .iter()
            .position(|a| {
                a.object.category == Category::Vehicle && matches!(a.motion, Motion::Still)
            })
            .unwrap();
        let parked = |t: f64| seq.at(t).swap_remove(k);
        let (a, b) = (parked(0.0), parked(1.0));
        assert!((a.object.centre[0] - b.object.centre[0] - 4.0).abs() < 1e-9);
        assert!((a.object.centre[1] - b.object.centre[1]).abs() < 1e-9);
        // Its parts moved with it: the first box's centre too.
        let Part::Box { c: ca, .. } = a.object.parts[0] else {
            panic!()
        };
        let Part::Box { c: cb, .. } = b.object.parts[0] else {
            panic!()
        };
        assert!((ca[0] - cb[0] - 4.0).abs() < 1e-9);
    }

    #[test]
    fn a_turning_car_turns_the_world_the_other_way() {
        let ego = EgoPath {
            speed_mps: 2.0,
            yaw_rate_rps: 0.15,
        };
        let pose = ego.pose(2.0);
        assert!((pose[2] - 0.3).abs() < 1e-12);
        // The arc's chord: 2 (v/ω) sin(θ/2) long, at θ/2.
        let chord = 2.0 * (2.0 / 0.15) * (0.15f64).sin();
        assert!((pose[0].hypot(pose[1]) - chord).abs() < 1e-9);
        assert!((pose[1].atan2(pose[0]) - 0.15).abs() < 1e-9);
    }
}
