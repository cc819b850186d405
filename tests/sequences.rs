//! `synth --scenario sequence` and `eval tracks --data`: moving scenes written as a user gets
//! them (the binary, files on disk), their ground truth checked for motion that agrees with
//! its velocities and ego poses, and the tracker run over them with ground-truth detections
//! and with the bundled polygon24 graph; the tracks it saves re-scored by motmetrics.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use serde_json::Value;

fn fisheyedet(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(args)
        .output()
        .unwrap()
}

/// Two sequences of 8 frame sets at 10 fps (the first with the car still, the second driving
/// at 2 m/s), at 480×362.
fn render(dir: &Path) -> Value {
    let o = fisheyedet(&[
        "synth",
        "--scenario",
        "sequence",
        "--scenes",
        "16",
        "--frames",
        "8",
        "--fps",
        "10",
        "--seed",
        "4",
        "--width",
        "480",
        "--height",
        "362",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&std::fs::read(dir.join("annotations.json")).unwrap()).unwrap()
}

#[test]
fn sequences_move_as_their_truth_says_and_are_tracked() {
    let dir = tempfile::tempdir().unwrap();
    let coco = render(dir.path());
    let seqs = coco["info"]["sequences"].as_array().unwrap();
    assert_eq!(seqs.len(), 2);
    assert_eq!(seqs[0]["ego_speed_mps"], 0.0);
    assert_eq!(seqs[1]["ego_speed_mps"], 2.0);
    assert_eq!(seqs[1]["first_scene"], 8);

    // Per image: its sequence, time (0.1 s apart) and ego pose (2 m/s along x).
    let images: BTreeMap<u64, &Value> = coco["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| (i["id"].as_u64().unwrap(), i))
        .collect();
    assert_eq!(images.len(), 64);
    for i in images.values() {
        let scene = i["scene"].as_u64().unwrap();
        assert_eq!(i["sequence"].as_u64().unwrap(), scene / 8);
        assert_eq!(
            i["timestamp_ns"].as_i64().unwrap(),
            (scene % 8) as i64 * 100_000_000
        );
        let pose = i["ego_pose"].as_array().unwrap();
        let speed = if scene >= 8 { 2.0 } else { 0.0 };
        assert!((pose[0].as_f64().unwrap() - speed * (scene % 8) as f64 * 0.1).abs() < 1e-9);
    }

    // Each track's centre, taken into the ground frame by the ego pose, moves between frames
    // by its velocity (the mean of both ends': cars pulling out accelerate).
    // track → scene → (centre, velocity) in the ground frame.
    type Moves = BTreeMap<u64, ([f64; 2], [f64; 2])>;
    let mut by_track: BTreeMap<u64, Moves> = BTreeMap::new();
    for a in coco["annotations"].as_array().unwrap() {
        let img = images[&a["image_id"].as_u64().unwrap()];
        let p: Vec<f64> = img["ego_pose"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let c = &a["pose"]["centre"];
        let (x, y) = (c[0].as_f64().unwrap(), c[1].as_f64().unwrap());
        let v = &a["velocity"];
        let (vx, vy) = (v[0].as_f64().unwrap(), v[1].as_f64().unwrap());
        let (s, co) = p[2].sin_cos();
        by_track
            .entry(a["track_id"].as_u64().unwrap())
            .or_default()
            .insert(
                img["scene"].as_u64().unwrap(),
                (
                    [p[0] + co * x - s * y, p[1] + s * x + co * y],
                    [co * vx - s * vy, s * vx + co * vy],
                ),
            );
    }
    let (mut checked, mut moving) = (0, 0);
    for frames in by_track.values() {
        for ((s0, (p0, v0)), (s1, (p1, v1))) in frames.iter().zip(frames.iter().skip(1)) {
            if s1 - s0 != 1 {
                continue;
            }
            for k in 0..2 {
                let want = (v0[k] + v1[k]) / 2.0 * 0.1;
                assert!(
                    (p1[k] - p0[k] - want).abs() < 0.02,
                    "{p0:?} → {p1:?}, v {v0:?}"
                );
            }
            checked += 1;
            moving += usize::from(v0[0].hypot(v0[1]) > 0.5);
        }
    }
    assert!(
        checked > 100 && moving > 30,
        "{checked} steps, {moving} moving"
    );

    // The tracker on ground-truth detections: most objects followed, few switches.
    let data = dir.path().to_str().unwrap();
    let saved = dir.path().join("tracks.json");
    let o = fisheyedet(&[
        "eval",
        "tracks",
        "--data",
        data,
        "--ground-truth",
        "--json",
        "--save-tracks",
        saved.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc: Value = serde_json::from_slice(&o.stdout).unwrap();
    let all = &doc["all"];
    assert!(all["mota"].as_f64().unwrap() > 0.5, "{all}");
    assert!(all["idf1"].as_f64().unwrap() > 0.6, "{all}");
    assert!(all["num_switches"].as_u64().unwrap() <= 3, "{all}");
    let people = &doc["pedestrian"];
    assert!(people["speed_pairs"].as_u64().unwrap() > 10, "{people}");
    assert!(
        people["median_speed_error_mps"].as_f64().unwrap() < 0.5,
        "{people}"
    );

    // motmetrics on the saved tracks, with one gate for all (1 m): the same counts as ours.
    let truth = dir.path().join("tracks.truth.json");
    let want: Value = serde_json::from_str(&common::run_python(
        "motmetrics_check.py",
        &[Path::new("score"), &truth, &saved, Path::new("1.0")],
    ))
    .unwrap();
    let o = fisheyedet(&[
        "eval",
        "tracks",
        "--truth",
        truth.to_str().unwrap(),
        "--tracks",
        saved.to_str().unwrap(),
        "--max-distance-m",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got: Value = serde_json::from_slice(&o.stdout).unwrap();
    for (name, w) in want.as_object().unwrap() {
        let (w, g) = (w.as_f64().unwrap(), got["all"][name].as_f64().unwrap());
        assert!(
            (w - g).abs() <= 1e-9 * w.abs().max(1.0),
            "{name}: {g} vs motmetrics {w}"
        );
    }

    // The bundled polygon24 graph over the same frames: it finds and follows objects.
    let model = common::root().join("models/polygon24.onnx");
    let o = fisheyedet(&[
        "eval",
        "tracks",
        "--data",
        data,
        "--model",
        model.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        doc["all"]["num_matches"].as_u64().unwrap() > 20,
        "{}",
        doc["all"]
    );
}

#[test]
fn bad_sequence_arguments_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    for (args, says) in [
        (vec!["--fps", "0"], "--fps 0"),
        (vec!["--frames", "0"], "--frames 0"),
        (vec!["--style", "sunny"], "classic style only"),
    ] {
        let mut a = vec![
            "synth",
            "--scenario",
            "sequence",
            "--out",
            out,
            "--scenes",
            "1",
        ];
        a.extend(args);
        let o = fisheyedet(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(says), "{a:?}: {err}");
    }
    // eval tracks --data on a dataset without sequences says so.
    let o = fisheyedet(&[
        "synth", "--scenes", "1", "--width", "320", "--height", "242", "--out", out,
    ]);
    assert!(o.status.success());
    let o = fisheyedet(&["eval", "tracks", "--data", out, "--ground-truth"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no sequences"), "{err}");
    let o = fisheyedet(&["eval", "tracks", "--data", out]);
    assert!(!o.status.success());
}

/// `process --world --track` over a sequence's image folder: each track follows one object
/// (by the instance masks under its detections), some across two cameras; a tracker per chunk
/// makes two shards give the tracks of one run.
#[test]
fn process_tracks_follow_one_object_each_and_shards_agree() {
    let dir = tempfile::tempdir().unwrap();
    render(dir.path());
    let images = dir.path().join("images");
    let run = |out: &Path, extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
            .arg("process")
            .arg("--model")
            .arg(common::root().join("models/polygon24.onnx"))
            .arg(&images)
            .arg("--out")
            .arg(out)
            .args([
                "--world",
                "--track",
                "--folder-fps",
                "10",
                "--chunk-sets",
                "8",
            ])
            .args(["--intra-threads", "1", "--no-annotations"])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let script = common::root().join("tests/crosscheck/drive_mcap.py");
        let got: Value = serde_json::from_str(&common::run_python_file(
            &script,
            &[Path::new("read"), Path::new("--out"), out],
        ))
        .unwrap();
        let mut rows = got["rows"].as_array().unwrap().clone();
        rows.sort_by_key(|r| {
            (
                r["frame_set"].as_u64().unwrap(),
                r["camera"].as_str().unwrap().to_string(),
                r["detection"].as_u64().unwrap(),
            )
        });
        rows
    };
    let whole = run(&dir.path().join("whole"), &[]);
    let mut halves = run(&dir.path().join("a"), &["--shard", "0/2"]);
    halves.extend(run(&dir.path().join("b"), &["--shard", "1/2"]));
    halves.sort_by_key(|r| {
        (
            r["frame_set"].as_u64().unwrap(),
            r["camera"].as_str().unwrap().to_string(),
            r["detection"].as_u64().unwrap(),
        )
    });
    let ids = |rows: &[Value]| rows.iter().map(|r| r["track"].clone()).collect::<Vec<_>>();
    assert_eq!(ids(&whole), ids(&halves));

    // Each confirmed track's rows: the instance under its box centre, per row.
    let mut tracks: BTreeMap<u64, Vec<(u16, String)>> = BTreeMap::new();
    for r in whole.iter().filter(|r| r["track_state"] == "confirmed") {
        let (set, cam) = (
            r["frame_set"].as_u64().unwrap(),
            r["camera"].as_str().unwrap(),
        );
        let mask = image::open(dir.path().join(format!("masks/{set:05}_{cam}.png")))
            .unwrap()
            .into_luma16();
        let (x, y) = (
            (r["x1"].as_f64().unwrap() + r["x2"].as_f64().unwrap()) / 2.0,
            (r["y1"].as_f64().unwrap() + r["y2"].as_f64().unwrap()) / 2.0,
        );
        let id = mask.get_pixel(x as u32, y as u32).0[0];
        tracks
            .entry(r["track"].as_u64().unwrap())
            .or_default()
            .push((id, cam.to_string()));
        assert!(r["track_vx"].as_f64().is_some());
    }
    assert!(tracks.len() >= 5, "{} confirmed tracks", tracks.len());
    let (mut rows, mut pure, mut two_cameras) = (0, 0, 0);
    for v in tracks.values() {
        let mut count: BTreeMap<u16, usize> = BTreeMap::new();
        for (id, _) in v.iter().filter(|(id, _)| *id != 0) {
            *count.entry(*id).or_default() += 1;
        }
        rows += v.len();
        pure += count.values().max().copied().unwrap_or(0);
        let mut cams: Vec<&String> = v.iter().map(|(_, c)| c).collect();
        cams.dedup();
        two_cameras += usize::from(cams.len() > 1);
    }
    assert!(
        pure * 10 >= rows * 8,
        "{pure} of {rows} rows on their track's object"
    );
    assert!(two_cameras >= 1, "no track seen by two cameras");
}
