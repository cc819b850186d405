//! `fisheyedet process` on recorded drives, with independent parts on both sides: the MCAP
//! inputs are written by the official Python `mcap` writers (foxglove.CompressedImage over
//! protobuf, ROS 2 CompressedImage over CDR), the outputs read back with pyarrow, DuckDB and
//! the Python `mcap` reader, whose annotation messages must parse as Foxglove's own protobuf
//! types. The rows must be `/v1`'s answers on the same frames (a real server).

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

const CAMERAS: [&str; 4] = ["FV", "MVL", "MVR", "RV"];
const T0: i64 = 1_700_000_000_000_000_000;
const PERIOD: i64 = 100_000_000;

fn model() -> PathBuf {
    common::root().join("models/polygon24.onnx")
}

/// Writes a recording with the Python writers; its JPEGs go to `frames`.
fn write_mcap(kind: &str, sets: u32, out: &Path, frames: &Path, extra: &[&str]) {
    let script = common::root().join("tests/crosscheck/drive_mcap.py");
    let st = Command::new(common::python())
        .arg(script)
        .args(["write", "--kind", kind, "--sets", &sets.to_string()])
        .arg("--fixtures")
        .arg(common::root().join("tests/fixtures"))
        .arg("--out")
        .arg(out)
        .arg("--frames-dir")
        .arg(frames)
        .args(extra)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
}

/// The outputs of a run, read back by the Python side.
fn read_outputs(out: &Path) -> Value {
    let script = common::root().join("tests/crosscheck/drive_mcap.py");
    let o = Command::new(common::python())
        .arg(script)
        .arg("read")
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "read failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn process_cmd(inputs: &[&Path], out: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_fisheyedet"));
    c.arg("process")
        .arg("--model")
        .arg(model())
        .args(inputs)
        .arg("--out")
        .arg(out)
        .args(["--intra-threads", "1"])
        .args(args);
    c
}

fn process(inputs: &[&Path], out: &Path, args: &[&str]) -> String {
    let o = process_cmd(inputs, out, args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "process failed: {err}");
    err
}

/// Rows as comparable keys: (recording, set, camera, detection) → the row.
fn by_key(rows: &Value) -> std::collections::BTreeMap<(String, u64, String, u64), Value> {
    rows.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let k = (
                r["recording"].as_str().unwrap().to_string(),
                r["frame_set"].as_u64().unwrap(),
                r["camera"].as_str().unwrap().to_string(),
                r["detection"].as_u64().unwrap(),
            );
            (k, r.clone())
        })
        .collect()
}

fn close(a: &Value, b: &Value, tol: f64) -> bool {
    (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() <= tol
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn foxglove_mcap_rows_are_v1_answers_and_the_annotations_read_back_in_foxglove_types() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("drive-a.mcap");
    let frames = dir.path().join("frames");
    // 6 sets; set 2's MVR JPEG cut short; one lone FV frame between sets 0 and 1.
    write_mcap(
        "foxglove",
        6,
        &rec,
        &frames,
        &["--corrupt", "2:MVR", "--lone"],
    );
    let out = dir.path().join("out");
    let log = process(&[&rec], &out, &["--world", "--chunk-sets", "4"]);
    assert!(log.contains("1 frames skipped, 1 unmatched"), "{log}");
    let got = read_outputs(&out);

    // The run's summary: 6 sets in 2 chunks, the corrupt frame named with its time.
    let summary = &got["summaries"]["part-00000-of-00001.json"];
    let r = &summary["recordings"][0];
    assert_eq!(r["name"], "drive-a");
    assert_eq!(r["sets"], 6);
    assert_eq!(r["chunks"], 2);
    assert_eq!(r["frames"], 23);
    assert_eq!(r["unmatched"]["FV"], 1);
    let skipped = r["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 1);
    assert_eq!(skipped[0]["camera"], "MVR");
    assert_eq!(skipped[0]["frame_set"], 2);
    assert_eq!(skipped[0]["timestamp_ns"], T0 + 2 * PERIOD + 5_000_000);
    assert!(
        skipped[0]["reason"].as_str().unwrap().contains("truncated"),
        "{}",
        skipped[0]
    );
    assert_eq!(got["duplicates"], 0);
    assert_eq!(
        got["meta"]["part-00000-of-00001.parquet"]["fisheyedet.schema"],
        "fisheyedet.detections/2"
    );

    // The annotations: a channel per camera and the map, one message per answered frame / set,
    // logged at the camera's own stamp (the recording logged them 2 ms later).
    let topics = &got["topics"];
    for (cam, skew) in CAMERAS.iter().zip([0, 3_000_000, 5_000_000, 8_000_000]) {
        let t = &topics[format!("/fisheyedet/{cam}/annotations")];
        assert_eq!(t["schema"], "foxglove.ImageAnnotations");
        assert_eq!(t["encoding"], "json");
        let want = if *cam == "MVR" { 5 } else { 6 };
        assert_eq!(t["messages"], want, "{cam}");
        let first = t["log_times"][0].as_i64().unwrap();
        assert_eq!(first, T0 + skew, "{cam}");
    }
    assert_eq!(topics["/fisheyedet/map"]["schema"], "foxglove.SceneUpdate");
    assert_eq!(topics["/fisheyedet/map"]["messages"], 6);

    // The same frames through a real server's /v1 frames endpoint, world on.
    let models = tempfile::tempdir().unwrap();
    std::fs::copy(model(), models.path().join("polygon24.onnx")).unwrap();
    let path = models.path().to_path_buf();
    let (srv, _d) = common::serve_fixtures(&[], move |c| {
        c.models = path;
        c.max_body_bytes = 8 << 20;
    })
    .await;
    let client = reqwest::Client::new();
    let url = format!("http://{}/v1/models/polygon24/frames?world=true", srv.http);
    let rows = by_key(&got["rows"]);
    let mut compared = 0;
    for set in 0..6u64 {
        let mut form = reqwest::multipart::Form::new();
        let cams: Vec<&str> = CAMERAS
            .iter()
            .copied()
            .filter(|c| !(set == 2 && *c == "MVR"))
            .collect();
        for cam in &cams {
            let jpg = common::read(&frames.join(format!("{set:05}_{cam}.jpg")));
            form = form.part(
                cam.to_string(),
                reqwest::multipart::Part::bytes(jpg).file_name("f.jpg"),
            );
        }
        let body = common::send_json(client.post(&url).multipart(form)).await;
        for c in body["cameras"].as_array().unwrap() {
            let cam = c["camera"].as_str().unwrap();
            let dets = c["detections"].as_array().unwrap();
            let n = rows.keys().filter(|k| k.1 == set && k.2 == cam).count();
            assert_eq!(n, dets.len(), "set {set} {cam}: rows vs /v1");
            for (i, d) in dets.iter().enumerate() {
                let row = &rows[&("drive-a".to_string(), set, cam.to_string(), i as u64)];
                assert_eq!(row["class"], d["class"]);
                assert!(close(&row["score"], &d["score"], 1e-4), "{row} vs {d}");
                for (k, name) in ["x1", "y1", "x2", "y2"].iter().enumerate() {
                    assert!(
                        close(&row[*name], &d["bbox"][k], 1e-2),
                        "{name}: {row} vs {d}"
                    );
                }
                let poly = row["polygon"].as_array().unwrap();
                let verts = d["polygon"].as_array().unwrap();
                assert_eq!(poly.len(), 2 * verts.len());
                assert!(close(&poly[0], &verts[0][0], 1e-2));
                if d["ground"].is_null() {
                    // Not on the ground (e.g. above the horizon): no contact in either.
                    assert!(
                        row["contact_x"].is_null() && row["distance_m"].is_null(),
                        "{row}"
                    );
                } else {
                    assert!(close(&row["contact_x"], &d["ground"]["contact"][0], 1e-2));
                    assert!(close(&row["distance_m"], &d["ground"]["distance_m"], 1e-2));
                    let outline = d["ground"]["outline"].as_array().unwrap();
                    let fp = row["footprint"].as_array().unwrap();
                    assert_eq!(fp.len(), 2 * outline.len());
                    assert!(close(&fp[1], &outline[0][1], 1e-2));
                }
                assert_eq!(
                    row["frame_timestamp_ns"].as_i64().unwrap() / PERIOD,
                    T0 / PERIOD + set as i64
                );
                compared += 1;
            }
        }
        let objects = body["world"]["objects"].as_array().unwrap().len() as u64;
        let distinct: std::collections::BTreeSet<u64> = rows
            .iter()
            .filter(|(k, r)| k.1 == set && !r["object"].is_null())
            .map(|(_, r)| r["object"].as_u64().unwrap())
            .collect();
        assert_eq!(distinct.len() as u64, objects, "set {set}: merged objects");
    }
    assert!(compared > 50, "only {compared} detections compared");
    // DuckDB answers the README's question from the table.
    let near = got["people_within_5m"].as_array().unwrap();
    assert!(near.iter().all(|r| r[0] == "drive-a"));
    srv.shutdown().await;
}

fn wait_for_chunks(out: &Path, n: usize, limit: Duration) -> usize {
    let t0 = Instant::now();
    loop {
        let count = walk(out)
            .iter()
            .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
            .filter(|p| p.components().any(|c| c.as_os_str() == "_work"))
            .count();
        if count >= n || t0.elapsed() > limit {
            return count;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
    }
    out
}

#[test]
fn a_killed_run_resumes_to_the_rows_of_an_uninterrupted_one_and_shards_split_them() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("drive-b.mcap");
    let frames = dir.path().join("frames");
    write_mcap("ros2", 40, &rec, &frames, &[]);
    let args = ["--world", "--chunk-sets", "3"];

    let whole = dir.path().join("whole");
    process(&[&rec], &whole, &args);
    let want = read_outputs(&whole);
    let want_rows = by_key(&want["rows"]);
    assert_eq!(
        want["summaries"]["part-00000-of-00001.json"]["recordings"][0]["sets"],
        40
    );
    assert!(want_rows.len() > 100);

    // Killed (SIGKILL: nothing of it runs after) once three chunks are written, then again.
    let resumed = dir.path().join("resumed");
    let mut child = process_cmd(&[&rec], &resumed, &args)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let n = wait_for_chunks(&resumed, 3, Duration::from_secs(120));
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(n >= 3, "only {n} chunks before the limit");
    assert!(
        !resumed.join("summary").exists(),
        "the run finished before it was killed: make it longer"
    );
    let log = process(&[&rec], &resumed, &args);
    let got = read_outputs(&resumed);
    let s = &got["summaries"]["part-00000-of-00001.json"];
    let kept = s["resumed_chunks"].as_u64().unwrap();
    assert!(kept >= 3, "{kept} chunks resumed: {log}");
    assert!(s["frames_processed"].as_u64().unwrap() < 160, "{s}");
    assert_eq!(got["duplicates"], 0);
    assert_eq!(
        by_key(&got["rows"]),
        want_rows,
        "resumed rows differ from one run's"
    );
    assert!(!resumed.join("_work").exists());
    // A finished shard has nothing left to do.
    let again = process(&[&rec], &resumed, &args);
    assert!(again.contains("this run 0 frames"), "{again}");

    // Two shards into one output folder (as pods of an Indexed Job): disjoint, and together
    // the whole run.
    let sharded = dir.path().join("sharded");
    for k in 0..2 {
        let shard = format!("{k}/2");
        let mut a = args.to_vec();
        a.extend(["--shard", &shard]);
        process(&[&rec], &sharded, &a);
    }
    let got = read_outputs(&sharded);
    let per: Vec<u64> = ["part-00000-of-00002.json", "part-00001-of-00002.json"]
        .iter()
        .map(|p| {
            got["summaries"][p]["recordings"][0]["sets"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(per.iter().sum::<u64>(), 40);
    assert!(per.iter().all(|&n| n > 0), "{per:?}");
    assert_eq!(got["duplicates"], 0);
    assert_eq!(by_key(&got["rows"]), want_rows);
    assert_eq!(got["topics"]["/fisheyedet/map"]["messages"], 40);
}

#[test]
fn an_image_folder_is_a_recording_and_bad_arguments_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("drive-c");
    std::fs::create_dir_all(&frames).unwrap();
    for (i, cam) in CAMERAS.iter().enumerate() {
        std::fs::write(
            frames.join(format!("00000_{cam}.jpg")),
            common::synth_frame(cam),
        )
        .unwrap();
        if i < 3 {
            // Set 1 lacks RV: its three frames are unmatched.
            std::fs::write(
                frames.join(format!("00001_{cam}.jpg")),
                common::synth_frame(cam),
            )
            .unwrap();
        }
    }
    std::fs::write(frames.join("00002_FV.jpg"), b"not a jpeg").unwrap();
    for cam in &CAMERAS[1..] {
        std::fs::write(
            frames.join(format!("00002_{cam}.jpg")),
            common::synth_frame(cam),
        )
        .unwrap();
    }
    let out = dir.path().join("out");
    process(&[&frames], &out, &["--no-annotations"]);
    let got = read_outputs(&out);
    let r = &got["summaries"]["part-00000-of-00001.json"]["recordings"][0];
    assert_eq!(r["name"], "drive-c");
    assert_eq!(r["sets"], 2);
    assert_eq!(r["frames"], 7);
    assert_eq!(r["unmatched"]["FV"], 1);
    assert_eq!(r["unmatched"]["RV"], 0);
    assert_eq!(r["skipped"][0]["camera"], "FV");
    assert_eq!(r["skipped"][0]["timestamp_ns"], 200_000_000);
    assert!(got["topics"].as_object().unwrap().is_empty());
    // Without a rig the world columns are empty.
    let rows = got["rows"].as_array().unwrap();
    assert!(!rows.is_empty() && rows.iter().all(|r| r["distance_m"].is_null()));
    // Both sets of the same four images: the same detections.
    let of = |set: u64| {
        rows.iter()
            .filter(|r| r["frame_set"] == set && r["camera"] == "MVL")
            .map(|r| (r["class"].clone(), r["x1"].clone()))
            .collect::<Vec<_>>()
    };
    assert!(!of(0).is_empty());
    assert_eq!(of(0), of(1));

    for (args, needle) in [
        (vec!["--shard", "2/2"], "0 ≤ K < N"),
        (vec!["--batch", "0"], "--batch"),
        (vec!["--cameras", "FV,XX", "--world"], "XX"),
    ] {
        let o = process_cmd(&[&frames], &dir.path().join("bad"), &args)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

/// A local S3-compatible server (moto's, from PyPI) on a free loopback port.
struct Moto {
    child: std::process::Child,
    endpoint: String,
}

impl Moto {
    fn start() -> Moto {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let bin = common::python().with_file_name("moto_server");
        let child = Command::new(bin)
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let endpoint = format!("http://127.0.0.1:{port}");
        let t0 = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "moto_server did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Moto { child, endpoint }
    }

    fn python(&self, args: &[&str]) -> String {
        let script = common::root().join("tests/crosscheck/drive_mcap.py");
        let o = Command::new(common::python())
            .arg(script)
            .args(args)
            .args(["--endpoint", &self.endpoint, "--bucket", "fleet"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    }
}

impl Drop for Moto {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn recordings_and_results_on_s3_equal_a_local_run() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("drive-s.mcap");
    write_mcap("foxglove", 8, &rec, &dir.path().join("frames"), &[]);
    let local = dir.path().join("local");
    let args = ["--world", "--chunk-sets", "2"];
    process(&[&rec], &local, &args);

    let moto = Moto::start();
    // The bucket and the recording, made by boto3 (the object store's independent side).
    moto.python(&["s3-put", "--prefix", "recordings", rec.to_str().unwrap()]);
    let env = [
        ("AWS_ENDPOINT", moto.endpoint.as_str()),
        ("AWS_ALLOW_HTTP", "true"),
        ("AWS_ACCESS_KEY_ID", "test"),
        ("AWS_SECRET_ACCESS_KEY", "test"),
        ("AWS_REGION", "us-east-1"),
    ];
    for k in 0..2 {
        let shard = format!("{k}/2");
        let mut a = args.to_vec();
        a.extend(["--shard", &shard]);
        let cache = dir.path().join("cache");
        let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
            .arg("process")
            .arg("--model")
            .arg(model())
            .arg("s3://fleet/recordings/")
            .args(["--out", "s3://fleet/results/run-1", "--intra-threads", "1"])
            .arg("--cache")
            .arg(&cache)
            .args(&a)
            .envs(env)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // The downloaded recording does not stay in the cache.
        assert!(std::fs::read_dir(&cache).unwrap().next().is_none());
    }
    let fetched = dir.path().join("fetched");
    let keys: Vec<String> = serde_json::from_str(&moto.python(&[
        "s3-get",
        "--prefix",
        "results/run-1",
        "--to",
        fetched.to_str().unwrap(),
    ]))
    .unwrap();
    // One part per shard of each output, nothing left under _work/.
    assert_eq!(
        keys,
        [
            "annotations/drive-s.part-00000-of-00002.mcap",
            "annotations/drive-s.part-00001-of-00002.mcap",
            "detections/part-00000-of-00002.parquet",
            "detections/part-00001-of-00002.parquet",
            "summary/part-00000-of-00002.json",
            "summary/part-00001-of-00002.json",
        ]
    );
    let got = read_outputs(&fetched);
    let want = read_outputs(&local);
    assert_eq!(by_key(&got["rows"]), by_key(&want["rows"]));
    assert!(!by_key(&want["rows"]).is_empty());
    assert_eq!(got["topics"]["/fisheyedet/map"]["messages"], 8);
    // A bad object URL is a clear error, not a hang.
    let o = process_cmd(
        &[Path::new("s3://fleet/nothing-here/")],
        &dir.path().join("x"),
        &[],
    )
    .envs(env)
    .output()
    .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no .mcap objects"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn raw_nv12_recordings_skip_jpeg_and_equal_v1_raw_answers() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("drive-raw.mcap");
    let frames = dir.path().join("frames");
    write_mcap("foxglove-nv12", 2, &rec, &frames, &[]);
    let out = dir.path().join("out");
    process(&[&rec], &out, &["--no-annotations"]);
    let got = read_outputs(&out);
    let r = &got["summaries"]["part-00000-of-00001.json"]["recordings"][0];
    assert_eq!(r["sets"], 2);
    assert_eq!(r["frames"], 8);
    assert!(r["skipped"].as_array().unwrap().is_empty(), "{r}");
    let rows = by_key(&got["rows"]);

    let models = tempfile::tempdir().unwrap();
    std::fs::copy(model(), models.path().join("polygon24.onnx")).unwrap();
    let path = models.path().to_path_buf();
    let (srv, _d) = common::serve_fixtures(&[], move |c| {
        c.models = path;
        c.max_body_bytes = 8 << 20;
    })
    .await;
    let client = reqwest::Client::new();
    let url = format!(
        "http://{}/v1/models/polygon24/detect?format=NV12&width=1280&height=966",
        srv.http
    );
    let mut compared = 0;
    for set in 0..2u64 {
        for cam in CAMERAS {
            let buf = common::read(&frames.join(format!("{set:05}_{cam}.nv12")));
            let body = common::send_json(
                client
                    .post(&url)
                    .header("content-type", "application/octet-stream")
                    .body(buf),
            )
            .await;
            let dets = body["detections"].as_array().unwrap();
            let n = rows.keys().filter(|k| k.1 == set && k.2 == cam).count();
            assert_eq!(n, dets.len(), "set {set} {cam}");
            for (i, d) in dets.iter().enumerate() {
                let row = &rows[&("drive-raw".to_string(), set, cam.to_string(), i as u64)];
                assert_eq!(row["class"], d["class"]);
                assert!(close(&row["score"], &d["score"], 1e-4), "{row} vs {d}");
                assert!(close(&row["x1"], &d["bbox"][0], 1e-2));
                compared += 1;
            }
        }
    }
    assert!(compared > 10, "{compared}");
    srv.shutdown().await;
}

#[test]
fn a_recording_cut_short_is_processed_up_to_its_end_and_the_error_reported() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("drive-cut.mcap");
    write_mcap("foxglove", 6, &rec, &dir.path().join("frames"), &[]);
    let bytes = common::read(&rec);
    std::fs::write(&rec, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let out = dir.path().join("out");
    let log = process(&[&rec], &out, &["--masks", "rle"]);
    assert!(log.contains("the recording ends early"), "{log}");
    let got = read_outputs(&out);
    let r = &got["summaries"]["part-00000-of-00001.json"]["recordings"][0];
    let sets = r["sets"].as_u64().unwrap();
    assert!((1..6).contains(&sets), "{r}");
    assert!(!r["read_error"].is_null(), "{r}");
    // --masks rle: every row has its mask's counts.
    let rows = got["rows"].as_array().unwrap();
    assert!(!rows.is_empty());
    assert!(
        rows.iter()
            .all(|r| r["rle"].as_str().is_some_and(|c| !c.is_empty()))
    );
    // pycocotools' area of each mask within 5 % of shapely's area of its polygon (clipped to
    // the image; shapes over 400 px²).
    let worst = got["rle_vs_polygon"].as_f64().unwrap();
    assert!(worst < 0.05, "mask area off its polygon's by {worst}");
}

/// On a terminal (a pseudo-terminal made by util-linux `script`), the run draws its progress
/// bar: the share read, frames/s and the time left.
#[test]
fn a_run_on_a_terminal_shows_its_progress() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("drive-p.mcap");
    write_mcap("foxglove", 12, &rec, &dir.path().join("frames"), &[]);
    let cmd = format!(
        "{} process --model {} {} --out {} --intra-threads 1 --batch 4",
        env!("CARGO_BIN_EXE_fisheyedet"),
        model().display(),
        rec.display(),
        dir.path().join("out").display()
    );
    let o = Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let screen = String::from_utf8_lossy(&o.stdout);
    for needle in ["%", "frames/s", "left"] {
        assert!(
            screen.contains(needle),
            "no {needle:?} on the terminal: {screen}"
        );
    }
}

#[test]
fn tiled_processing_finds_what_tiled_detect_finds() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("drive-t");
    std::fs::create_dir_all(&frames).unwrap();
    let mut paths = Vec::new();
    for cam in CAMERAS {
        let p = frames.join(format!("00000_{cam}.jpg"));
        std::fs::write(&p, common::synth_frame(cam)).unwrap();
        paths.push(p);
    }
    let out = dir.path().join("out");
    process(&[&frames], &out, &["--no-annotations", "--tiles", "2x1"]);
    let rows = read_outputs(&out)["rows"].as_array().unwrap().clone();
    let detect = |tiles: &[&str]| -> Value {
        let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
            .args(["detect", "--model"])
            .arg(model())
            .args(["--intra-threads", "1"])
            .args(tiles)
            .args(&paths)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let doc = detect(&["--tiles", "2x1"]);
    let count = |d: &Value| -> usize {
        d["images"]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| i["detections"].as_array().unwrap().len())
            .sum()
    };
    for (cam, img) in CAMERAS.iter().zip(doc["images"].as_array().unwrap()) {
        let mut want: Vec<(String, f64)> = img["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                (
                    d["class"].as_str().unwrap().to_string(),
                    d["bbox"][0].as_f64().unwrap(),
                )
            })
            .collect();
        let mut got: Vec<(String, f64)> = rows
            .iter()
            .filter(|r| r["camera"] == *cam)
            .map(|r| {
                (
                    r["class"].as_str().unwrap().to_string(),
                    r["x1"].as_f64().unwrap(),
                )
            })
            .collect();
        want.sort_by(|a, b| a.1.total_cmp(&b.1));
        got.sort_by(|a, b| a.1.total_cmp(&b.1));
        assert_eq!(got.len(), want.len(), "{cam}: {got:?} vs {want:?}");
        for (g, w) in got.iter().zip(&want) {
            assert!(
                g.0 == w.0 && (g.1 - w.1).abs() < 1e-3,
                "{cam}: {g:?} vs {w:?}"
            );
        }
    }
    // And tiling changed what was found (the windows' finds, fewer nested duplicates).
    let untiled = detect(&[]);
    assert!(count(&doc) > 0);
    assert_ne!(doc["images"], untiled["images"]);
}
