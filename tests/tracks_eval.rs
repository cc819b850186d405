//! `eval tracks` (src/eval/tracks.rs) against motmetrics, the reference implementation of
//! CLEAR MOT and IDF1: 20 random sequences with noise, misses, false positives and identity
//! changes scored by both (tests/crosscheck/motmetrics_check.py); every count equal, every
//! ratio within 1e-9.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use fisheyedet::eval::tracks::{TrackPoint, mot};

#[test]
fn clear_mot_and_idf1_equal_motmetrics() {
    let out = common::run_python("motmetrics_check.py", &[std::path::Path::new("20")]);
    let cases: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    assert_eq!(cases.len(), 20);
    let mut switches = 0.0;
    for (k, c) in cases.iter().enumerate() {
        let truth: Vec<TrackPoint> = serde_json::from_value(c["truth"].clone()).unwrap();
        let tracks: Vec<TrackPoint> = serde_json::from_value(c["tracks"].clone()).unwrap();
        let m = serde_json::to_value(mot(&truth, &tracks, c["max_distance_m"].as_f64().unwrap()))
            .unwrap();
        let want = c["expected"].as_object().unwrap();
        for (name, w) in want {
            let (w, g) = (w.as_f64().unwrap(), m[name].as_f64().unwrap());
            assert!(
                (w - g).abs() <= 1e-9 * w.abs().max(1.0),
                "case {k}: {name} {g} vs motmetrics {w}"
            );
        }
        switches += want["num_switches"].as_f64().unwrap();
    }
    assert!(switches > 10.0, "the cases hardly switch ({switches})");

    // The command line gives the same numbers, and a table per class.
    let dir = tempfile::tempdir().unwrap();
    let mut truth = cases[0]["truth"].clone();
    for t in truth.as_array_mut().unwrap() {
        t["class"] = "pedestrian".into();
    }
    let mut tracks = cases[0]["tracks"].clone();
    for t in tracks.as_array_mut().unwrap() {
        t["class"] = "pedestrian".into();
    }
    std::fs::write(dir.path().join("t.json"), truth.to_string()).unwrap();
    std::fs::write(dir.path().join("h.json"), tracks.to_string()).unwrap();
    let run = |json: bool| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_fisheyedet"));
        c.args(["eval", "tracks", "--max-distance-m", "1"])
            .arg("--truth")
            .arg(dir.path().join("t.json"))
            .arg("--tracks")
            .arg(dir.path().join("h.json"));
        if json {
            c.arg("--json");
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stdout).unwrap()
    };
    let doc: serde_json::Value = serde_json::from_str(&run(true)).unwrap();
    let want = cases[0]["expected"]["mota"].as_f64().unwrap();
    for class in ["all", "pedestrian"] {
        assert!((doc[class]["mota"].as_f64().unwrap() - want).abs() < 1e-9);
    }
    assert!(run(false).contains("| pedestrian |"));
}
