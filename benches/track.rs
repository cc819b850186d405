//! The cost of tracking on a stream: one `Tracker::update` per frame set with 40 objects
//! around the car (people and vehicles on circles at 3–18 m, moving; the tracks confirmed
//! after a warm-up of 50 sets). Target: ≤ 1 ms per set (issue 26).
//!
//! Run: `cargo bench --bench track` (release; single-threaded).

#![allow(clippy::unwrap_used)] // bench code: a panic is a failed bench

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use fisheyedet::engine::track::{EgoMotion, Tracker, TrackerConfig};
use fisheyedet::engine::world::WorldObject;

const STEPS: usize = 600;
const DT_NS: i64 = 100_000_000;

/// Sets of 40 objects over one period of their circles (so the sequence repeats smoothly).
fn sets() -> Vec<Vec<WorldObject>> {
    (0..STEPS)
        .map(|k| {
            (0..40)
                .map(|i| {
                    let r = 3.0 + (i % 16) as f64;
                    let th = i as f64 * 0.157 + std::f64::consts::TAU * k as f64 / STEPS as f64;
                    let p = [r * th.cos(), r * th.sin()];
                    WorldObject {
                        class: if i % 3 == 0 { "vehicle" } else { "pedestrian" }.into(),
                        score: 0.6 + (i % 5) as f32 * 0.08,
                        sources: vec![("FV".into(), i)],
                        position: p,
                        contact: p,
                        distance_m: r,
                        footprint: (0..12)
                            .map(|j| [p[0] + 0.05 * j as f64, p[1] - 0.3 + 0.05 * j as f64])
                            .collect(),
                    }
                })
                .collect()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let sets = sets();
    // A twist message every set (a standing car: the objects' circles are in its frame).
    let ego = Some(EgoMotion::Twist {
        speed_mps: 0.0,
        yaw_rate_rps: 0.0,
    });
    let mut tracker = Tracker::new(TrackerConfig::default());
    let mut k = 0i64;
    let mut last = Vec::new();
    for s in sets.iter().take(50) {
        last = tracker.update(k * DT_NS, ego, s).unwrap();
        k += 1;
    }
    // The bench is of a tracker that follows its objects: one confirmed track each.
    let confirmed = last
        .iter()
        .filter(|t| t.state == fisheyedet::engine::track::TrackState::Confirmed)
        .count();
    assert_eq!(
        (confirmed, last.len()),
        (40, 40),
        "the warm-up did not confirm every object"
    );
    c.bench_function("track_update_40_objects", |b| {
        b.iter(|| {
            let s = &sets[k as usize % STEPS];
            let out = tracker.update(k * DT_NS, ego, black_box(s)).unwrap();
            k += 1;
            black_box(out)
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
