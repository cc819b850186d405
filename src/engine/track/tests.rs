use super::*;

fn obj(class: &str, score: f32, p: Point) -> WorldObject {
    WorldObject {
        class: class.into(),
        score,
        sources: vec![("FV".into(), 0)],
        position: p,
        contact: p,
        distance_m: range(p),
        footprint: vec![[p[0], p[1] - 0.2], p, [p[0], p[1] + 0.2]],
    }
}

const DT_NS: i64 = 100_000_000;

fn confirmed(tracks: &[Track]) -> Vec<&Track> {
    tracks
        .iter()
        .filter(|t| t.state == TrackState::Confirmed)
        .collect()
}

#[test]
fn two_people_walking_past_each_other_keep_their_ids_and_speeds() {
    let mut tr = Tracker::new(TrackerConfig::default());
    let mut ids = None;
    for k in 0..40 {
        let t = k as f64 * 0.1;
        let a = [5.0, -3.0 + 1.5 * t];
        let b = [6.2, 3.0 - 1.5 * t];
        let out = tr
            .update(
                k * DT_NS,
                None,
                &[obj("pedestrian", 0.9, a), obj("pedestrian", 0.8, b)],
            )
            .unwrap();
        let c = confirmed(&out);
        if k < 2 {
            assert!(c.is_empty(), "confirmed after {} sets", k + 1);
            continue;
        }
        assert_eq!(c.len(), 2, "set {k}");
        let id_a = c
            .iter()
            .find(|t| (t.position[0] - 5.0).abs() < 0.5)
            .unwrap()
            .id;
        let id_b = c
            .iter()
            .find(|t| (t.position[0] - 6.2).abs() < 0.5)
            .unwrap()
            .id;
        match ids {
            None => ids = Some((id_a, id_b)),
            Some(prev) => assert_eq!(prev, (id_a, id_b), "an identity switch at set {k}"),
        }
        if k > 15 {
            let va = c.iter().find(|t| t.id == id_a).unwrap().velocity;
            assert!((va[1] - 1.5).abs() < 0.2 && va[0].abs() < 0.2, "{va:?}");
        }
    }
}

#[test]
fn a_hidden_person_coasts_and_is_found_again_then_deleted_when_gone() {
    let cfg = TrackerConfig::default();
    let mut tr = Tracker::new(cfg.clone());
    let at = |k: i64| [4.0, -2.0 + 0.1 * k as f64];
    let mut id = 0;
    for k in 0..10 {
        let out = tr
            .update(k * DT_NS, None, &[obj("pedestrian", 0.9, at(k))])
            .unwrap();
        id = out[0].id;
    }
    // Hidden for 0.5 s (a camera seam): it coasts, lost.
    for k in 10..15 {
        let out = tr.update(k * DT_NS, None, &[]).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].state, TrackState::Lost);
        assert!(out[0].sources.is_empty());
        assert!(
            (out[0].position[1] - at(k)[1]).abs() < 0.2,
            "coasting on its velocity"
        );
    }
    let out = tr
        .update(15 * DT_NS, None, &[obj("pedestrian", 0.9, at(15))])
        .unwrap();
    assert_eq!((out[0].id, out[0].state), (id, TrackState::Confirmed));
    // Gone for longer than max_coast_s: deleted.
    let mut k = 16;
    while (k - 15) as f64 * 0.1 <= cfg.max_coast_s {
        assert_eq!(tr.update(k * DT_NS, None, &[]).unwrap().len(), 1);
        k += 1;
    }
    assert!(tr.update(k * DT_NS, None, &[]).unwrap().is_empty());
}

#[test]
fn ego_motion_makes_a_standing_person_still_whichever_way_the_client_sends_it() {
    // The car drives at 5 m/s and turns at 0.1 rad/s; a person stands at (20, 2) in the
    // starting frame.
    for way in 0..3 {
        let mut tr = Tracker::new(TrackerConfig::default());
        let (v, w) = (5.0, 0.1);
        let mut last = None;
        for k in 0..30 {
            let t = k as f64 * 0.1;
            // The car's pose after t seconds on a circle of radius v / w.
            let yaw = w * t;
            let (cx, cy) = ((v / w) * yaw.sin(), (v / w) * (1.0 - yaw.cos()));
            let (s, c) = (-yaw).sin_cos();
            let (wx, wy) = (20.0 - cx, 2.0 - cy);
            let p = [c * wx - s * wy, s * wx + c * wy];
            let ego = match way {
                0 => Some(EgoMotion::Twist {
                    speed_mps: v,
                    yaw_rate_rps: w,
                }),
                // A pose in an odometry frame of its own (shifted, same heading).
                1 => Some(EgoMotion::Pose {
                    x: cx + 100.0,
                    y: cy - 50.0,
                    yaw,
                }),
                _ => None,
            };
            last = Some(
                tr.update(k * DT_NS, ego, &[obj("pedestrian", 0.9, p)])
                    .unwrap(),
            );
        }
        let t = &last.unwrap()[0];
        let speed = t.velocity[0].hypot(t.velocity[1]);
        if way < 2 {
            assert!(speed < 0.15, "way {way}: {:?}", t.velocity);
        } else {
            // Without ego motion the person seems to come at the car at its speed.
            assert!((speed - 5.0).abs() < 0.5, "{:?}", t.velocity);
        }
    }
}

#[test]
fn weak_objects_keep_a_confirmed_track_but_never_start_one() {
    let mut tr = Tracker::new(TrackerConfig::default());
    for k in 0..5 {
        tr.update(k * DT_NS, None, &[obj("vehicle", 0.9, [8.0, 1.0])])
            .unwrap();
    }
    for k in 5..15 {
        let out = tr
            .update(k * DT_NS, None, &[obj("vehicle", 0.3, [8.0, 1.0])])
            .unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(
            out[0].state,
            TrackState::Confirmed,
            "matched in the second stage"
        );
        assert_eq!(out[0].hits as i64, k + 1);
    }
    let mut fresh = Tracker::new(TrackerConfig::default());
    for k in 0..5 {
        assert!(
            fresh
                .update(k * DT_NS, None, &[obj("vehicle", 0.4, [8.0, 1.0])])
                .unwrap()
                .is_empty()
        );
    }
    // Another class at the same place is another track.
    let out = tr
        .update(
            15 * DT_NS,
            None,
            &[
                obj("vehicle", 0.9, [8.0, 1.0]),
                obj("pedestrian", 0.9, [8.0, 1.0]),
            ],
        )
        .unwrap();
    assert_eq!(out.len(), 2);
}

#[test]
fn a_stream_that_never_ends_stays_bounded() {
    let cfg = TrackerConfig {
        max_tracks: 64,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(cfg);
    let mut seed = 7u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut most = 0;
    for k in 0..300 {
        // 40 objects a set, everywhere, never the same twice: every one is a birth.
        let objs: Vec<_> = (0..40)
            .map(|_| {
                obj(
                    "pedestrian",
                    0.9,
                    [rnd() * 40.0 - 20.0, rnd() * 40.0 - 20.0],
                )
            })
            .collect();
        let out = tr.update(k * DT_NS, None, &objs).unwrap();
        assert!(out.len() <= 64 && tr.len() <= 64);
        most = most.max(tr.len());
    }
    assert!(most > 30, "{most}");
}

#[test]
fn time_going_back_is_refused_and_a_long_gap_starts_over() {
    let mut tr = Tracker::new(TrackerConfig::default());
    tr.update(10 * DT_NS, None, &[obj("pedestrian", 0.9, [3.0, 0.0])])
        .unwrap();
    assert_eq!(
        tr.update(9 * DT_NS, None, &[]),
        Err(TrackError::TimeBackwards {
            now: 9 * DT_NS,
            last: 10 * DT_NS
        })
    );
    assert_eq!(tr.len(), 1);
    let out = tr.update(10 * DT_NS + 6_000_000_000, None, &[]).unwrap();
    assert!(out.is_empty());
}

#[test]
fn a_second_view_of_one_person_starts_no_track_but_a_neighbour_does() {
    let mut tr = Tracker::new(TrackerConfig::default());
    for k in 0..6 {
        let x = 5.0 + 0.1 * k as f64;
        // Two cameras' footprints of one person, 0.4 m apart (not merged by the world map),
        // and a second person 1.2 m away.
        let out = tr
            .update(
                k * DT_NS,
                None,
                &[
                    obj("pedestrian", 0.9, [x, 2.0]),
                    obj("pedestrian", 0.8, [x + 0.4, 2.1]),
                    obj("pedestrian", 0.8, [x, 3.2]),
                ],
            )
            .unwrap();
        assert_eq!(out.len(), 2, "set {k}: {out:?}");
    }
}
