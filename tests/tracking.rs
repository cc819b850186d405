//! Tracking on `StreamFrames` (a real server, the bundled polygon graph, the fixture frame
//! set sent again and again as a car standing still would see a still scene): tracks are born
//! tentative, confirmed after three sets with the same ids, still, made from the set's own
//! detections; a set going back in time or without world is refused alone and the stream and
//! its tracks go on; a stream without tracking has no tracks.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use futures::StreamExt;

use fisheyedet::engine::track::TrackerConfig;
use fisheyedet::server::grpc::pb;

const CAMERAS: [&str; 4] = ["FV", "MVL", "MVR", "RV"];

fn set(seq: u64, t_ns: i64, world: bool, tracking: bool) -> pb::DetectFramesRequest {
    pb::DetectFramesRequest {
        model: "polygon24".into(),
        frames: CAMERAS
            .iter()
            .map(|cam| pb::Frame {
                camera: cam.to_string(),
                image: common::synth_frame(cam).into(),
                raw: None,
            })
            .collect(),
        sequence: seq,
        world,
        tracking: tracking.then_some(pb::Tracking {
            enabled: true,
            ..Default::default()
        }),
        timestamp_ns: t_ns,
        ego: Some(pb::EgoMotion {
            motion: Some(pb::ego_motion::Motion::Twist(pb::Twist {
                speed_mps: 0.0,
                yaw_rate_rps: 0.0,
            })),
        }),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_with_tracking_follows_the_objects_of_its_sets() {
    let models = tempfile::tempdir().unwrap();
    std::fs::copy(
        common::root().join("models/polygon24.onnx"),
        models.path().join("polygon24.onnx"),
    )
    .unwrap();
    let path = models.path().to_path_buf();
    let (srv, _dir) = common::serve_fixtures(&[], move |c| {
        c.models = path;
        c.max_body_bytes = 8 << 20;
    })
    .await;
    let mut g = common::grpc_client(srv.grpc).await;

    let t = |k: i64| 1_000_000_000 + k * 100_000_000;
    let mut reqs = Vec::new();
    for k in 0..5 {
        reqs.push(set(k as u64, t(k), true, k == 0));
    }
    reqs.push(set(5, t(2), true, false)); // back in time
    reqs.push(set(6, t(6), false, false)); // no world
    reqs.push(set(7, t(7), true, false));
    let answers: Vec<pb::DetectFramesResponse> = g
        .stream_frames(futures::stream::iter(reqs))
        .await
        .unwrap()
        .into_inner()
        .map(|r| r.unwrap())
        .collect()
        .await;
    assert_eq!(answers.len(), 8);
    let objects = answers[0].world.as_ref().unwrap().objects.len();
    assert!(objects > 2, "{objects} objects");
    // Born tentative, confirmed at the third set, same ids from then on.
    let state = |a: &pb::DetectFramesResponse, s: pb::TrackState| {
        a.tracks.iter().filter(|t| t.state == s as i32).count()
    };
    assert_eq!(
        state(&answers[0], pb::TrackState::Tentative),
        answers[0].tracks.len()
    );
    // Tracks are born from the objects at or above the birth score, except where one stands
    // too near an older birth.
    let birth = TrackerConfig::default().birth_score;
    let confident = answers[0]
        .world
        .as_ref()
        .unwrap()
        .objects
        .iter()
        .filter(|o| o.score >= birth)
        .count();
    assert!(
        answers[0].tracks.len() >= confident / 2 && answers[0].tracks.len() <= confident,
        "{} tracks of {confident} objects at score >= {birth}",
        answers[0].tracks.len()
    );
    let ids = |a: &pb::DetectFramesResponse| {
        let mut v: Vec<u64> = a
            .tracks
            .iter()
            .filter(|t| t.state == pb::TrackState::Confirmed as i32)
            .map(|t| t.id)
            .collect();
        v.sort();
        v
    };
    assert!(!ids(&answers[2]).is_empty());
    assert_eq!(ids(&answers[2]), ids(&answers[4]));
    for tr in &answers[4].tracks {
        let v = tr.velocity.unwrap();
        assert!(v.x.hypot(v.y) < 0.2, "a still scene moves: {tr:?}");
        assert_eq!(tr.position_cov.len(), 4);
        // Made from this set's detections: each source names one of its cameras' detections.
        for s in &tr.sources {
            let cam = answers[4]
                .cameras
                .iter()
                .find(|c| c.camera == s.camera)
                .unwrap();
            assert!((s.detection as usize) < cam.detections.len());
        }
    }
    // Back in time, and no world: that set alone is refused.
    for (a, needle) in [(&answers[5], "before the previous"), (&answers[6], "world")] {
        let e = a.error.as_ref().unwrap();
        assert_eq!(e.code, "invalid_parameter");
        assert!(e.message.contains(needle), "{}", e.message);
    }
    // The stream and its tracks went on.
    assert!(answers[7].error.is_none());
    assert_eq!(ids(&answers[7]), ids(&answers[4]));

    // Without tracking in the first message: no tracks.
    let plain: Vec<_> = g
        .stream_frames(futures::stream::iter(vec![
            set(0, t(0), true, false),
            set(1, t(1), true, true),
        ]))
        .await
        .unwrap()
        .into_inner()
        .map(|r| r.unwrap())
        .collect()
        .await;
    assert!(
        plain
            .iter()
            .all(|a| a.tracks.is_empty() && a.error.is_none())
    );
    srv.shutdown().await;
}

/// A rendered sequence streamed as a car would: people walking across the camera seams keep
/// their track when the camera that sees them changes. Truth from the sequence's annotations;
/// tracks paired to it as `eval tracks` pairs them (motmetrics' rule).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn people_crossing_a_camera_seam_keep_their_track_over_a_stream() {
    use fisheyedet::eval::sequences::{gate, truth};
    use fisheyedet::eval::tracks::{TrackPoint, mot_with};
    let data = tempfile::tempdir().unwrap();
    // Two sequences of 10 sets (the car still, then at 2 m/s); seed 1 has people crossing
    // the seams near the car.
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args([
            "synth",
            "--scenario",
            "sequence",
            "--scenes",
            "20",
            "--frames",
            "10",
        ])
        .args(["--seed", "1", "--width", "640", "--height", "483", "--out"])
        .arg(data.path())
        .status()
        .unwrap();
    assert!(st.success());
    let coco: serde_json::Value =
        serde_json::from_slice(&std::fs::read(data.path().join("annotations.json")).unwrap())
            .unwrap();

    let models = tempfile::tempdir().unwrap();
    std::fs::copy(
        common::root().join("models/polygon24.onnx"),
        models.path().join("polygon24.onnx"),
    )
    .unwrap();
    let path = models.path().to_path_buf();
    let (srv, _dir) = common::serve_fixtures(&[], move |c| {
        c.models = path;
        c.max_body_bytes = 8 << 20;
    })
    .await;
    let mut g = common::grpc_client(srv.grpc).await;
    let mut hyps = Vec::new();
    for seq in coco["info"]["sequences"].as_array().unwrap() {
        let first = seq["first_scene"].as_u64().unwrap();
        let speed = seq["ego_speed_mps"].as_f64().unwrap();
        let yaw_rate = seq["ego_yaw_rate_rps"].as_f64().unwrap();
        let reqs: Vec<pb::DetectFramesRequest> = (first..first + seq["frames"].as_u64().unwrap())
            .map(|scene| pb::DetectFramesRequest {
                model: "polygon24".into(),
                frames: CAMERAS
                    .iter()
                    .map(|cam| pb::Frame {
                        camera: cam.to_string(),
                        image: std::fs::read(
                            data.path().join(format!("images/{scene:05}_{cam}.jpg")),
                        )
                        .unwrap()
                        .into(),
                        raw: None,
                    })
                    .collect(),
                sequence: scene,
                world: true,
                tracking: Some(pb::Tracking {
                    enabled: true,
                    ..Default::default()
                }),
                // The sequence's own clock, from 1 s (a stamp must be positive).
                timestamp_ns: 1_000_000_000 + (scene - first) as i64 * 100_000_000,
                ego: Some(pb::EgoMotion {
                    motion: Some(pb::ego_motion::Motion::Twist(pb::Twist {
                        speed_mps: speed,
                        yaw_rate_rps: yaw_rate,
                    })),
                }),
                ..Default::default()
            })
            .collect();
        let answers: Vec<pb::DetectFramesResponse> = g
            .stream_frames(futures::stream::iter(reqs))
            .await
            .unwrap()
            .into_inner()
            .map(|r| r.unwrap())
            .collect()
            .await;
        for a in answers {
            assert!(a.error.is_none(), "{:?}", a.error);
            for t in a
                .tracks
                .iter()
                .filter(|t| t.state == pb::TrackState::Confirmed as i32)
            {
                let (p, v) = (t.position.unwrap(), t.velocity.unwrap());
                hyps.push(TrackPoint {
                    frame: a.sequence,
                    id: first * 1000 + t.id,
                    x: p.x,
                    y: p.y,
                    class: Some(t.class_name.clone()),
                    camera: None,
                    vx: Some(v.x),
                    vy: Some(v.y),
                });
            }
        }
    }
    srv.shutdown().await;

    // Pairs per frame: (truth id, its camera, track id).
    let truth = truth(data.path()).unwrap();
    let mut pairs: std::collections::BTreeMap<(u64, u64), (String, u64)> = Default::default();
    let m = mot_with(&truth, &hyps, gate, |o, h| {
        pairs.insert((o.id, o.frame), (o.camera.clone().unwrap(), h.id));
    });
    assert!(m.num_matches > 100, "{m:?}");
    // A hand-over followed on both sides: the same truth in consecutive frames, paired in
    // both, its camera changed.
    let (mut handovers, mut kept) = (0, 0);
    for ((id, frame), (cam, track)) in &pairs {
        if let Some((next_cam, next_track)) = pairs.get(&(*id, frame + 1))
            && next_cam != cam
        {
            handovers += 1;
            kept += usize::from(next_track == track);
        }
    }
    eprintln!("{kept} of {handovers} hand-overs followed kept their track; {m:?}");
    assert!(handovers >= 4, "{handovers} hand-overs followed");
    assert!(
        kept * 10 >= handovers * 8,
        "{kept} of {handovers} hand-overs kept their track"
    );
}
