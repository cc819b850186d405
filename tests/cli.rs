//! The `fisheyedet` binary as a user runs it: inspect, detect (JSON, masks, drawings) and the
//! errors a user sees for bad input or a missing ONNX Runtime.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::process::{Command, Output};

use common::fixture;
use serde_json::Value;

fn fisheyedet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(args)
        .output()
        .expect("binary runs")
}

fn model(name: &str) -> String {
    common::root()
        .join("models")
        .join(name)
        .display()
        .to_string()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn inspect_prints_the_metadata_and_graph_io() {
    let o = fisheyedet(&["inspect", &model("polygon24.onnx")]);
    assert!(o.status.success(), "{}", stderr(&o));
    let doc: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(doc["metadata"]["representation"], "polygon");
    assert_eq!(doc["metadata"]["rays"], 24);
    assert_eq!(doc["channels_per_anchor"], 5 + 2 + 24);
    assert_eq!(doc["inputs"][0]["name"], "images");
    assert_eq!(
        doc["inputs"][0]["shape"],
        serde_json::json!([-1, 3, 320, 416])
    );
    assert_eq!(doc["outputs"].as_array().unwrap().len(), 3);
}

#[test]
fn a_reader_that_goes_away_ends_the_command_without_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    let mut child = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["inspect", &model("polygon24.onnx")])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // `| head -0`: the reader closes before the graph is loaded and anything is printed.
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert_eq!(o.status.signal(), Some(libc::SIGPIPE), "{:?}", o.status);
}

#[test]
fn detect_prints_json_with_masks_and_draws_each_image() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("drawn.png");
    // A held-out synthetic frame (synth seed 4242, scene 3, FV): the trained graph finds objects.
    let sample = fixture("synth_fv_1280x966.jpg").display().to_string();
    let white = fixture("white.png").display().to_string();
    let o = fisheyedet(&[
        "detect",
        "--model",
        &model("ellipse.onnx"),
        &sample,
        &white,
        "--masks",
        "rle",
        "--draw",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let doc: Value = serde_json::from_slice(&o.stdout).unwrap();
    let images = doc["images"].as_array().unwrap();
    assert_eq!(images.len(), 2);
    assert_eq!(images[0]["width"], 1280);
    assert_eq!(images[0]["height"], 966);
    let dets = images[0]["detections"].as_array().unwrap();
    assert!(
        !dets.is_empty(),
        "the bundled model finds something on the sample"
    );
    for d in dets {
        assert!(d["ellipse"]["a"].as_f64().unwrap() > 0.0);
        assert_eq!(d["segmentation"]["size"], serde_json::json!([966, 1280]));
        assert!(!d["segmentation"]["counts"].as_str().unwrap().is_empty());
    }
    for (i, input) in [&sample, &white].iter().enumerate() {
        let drawn = image::open(dir.path().join(format!("drawn-{i}.png")))
            .unwrap()
            .to_rgb8();
        let orig = image::open(input).unwrap().to_rgb8();
        assert_eq!(drawn.dimensions(), orig.dimensions());
        if !images[i]["detections"].as_array().unwrap().is_empty() {
            assert_ne!(drawn.as_raw(), orig.as_raw(), "image {i}: nothing drawn");
        }
    }
}

#[test]
fn bad_inputs_exit_non_zero_with_one_clear_line() {
    let sample = fixture("sample_1280x966.jpg").display().to_string();
    let cases: [(Vec<String>, &str); 6] = [
        (
            vec![fixture("corrupt.png").display().to_string()],
            "corrupt.png",
        ),
        (
            vec![fixture("truncated.jpg").display().to_string()],
            "truncated.jpg",
        ),
        (
            vec![fixture("not_image.txt").display().to_string()],
            "not_image.txt",
        ),
        (vec![fixture("bomb.png").display().to_string()], "bomb.png"),
        (
            vec![sample.clone(), "/nonexistent/x.jpg".into()],
            "/nonexistent/x.jpg",
        ),
        (
            vec![sample.clone(), "--score-threshold".into(), "1.5".into()],
            "score",
        ),
    ];
    for (args, needle) in cases {
        let mut all = vec!["detect".to_string(), "--model".into(), model("box.onnx")];
        all.extend(args);
        let all: Vec<&str> = all.iter().map(String::as_str).collect();
        let o = fisheyedet(&all);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{all:?}: {err}");
        assert!(
            err.starts_with("error: ") && err.contains(needle),
            "{all:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    let o = fisheyedet(&[
        "inspect",
        &fixture("bad_channels.onnx").display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("bad_channels.onnx"), "{}", stderr(&o));
}

#[test]
fn a_missing_onnx_runtime_is_one_error_line_saying_what_to_run() {
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["inspect", &model("box.onnx")])
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so.1.31.1")
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("install-ort.sh") && err.contains("/nonexistent/libonnxruntime"),
        "{err}"
    );
    // A file that is not a shared library at all.
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["inspect", &model("box.onnx")])
        .env("ORT_DYLIB_PATH", fixture("not_image.txt"))
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("install-ort.sh") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn serve_stops_cleanly_on_sigterm() {
    use std::io::{BufRead, BufReader};
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(fixture("box.onnx"), dir.path().join("box.onnx")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args([
            "serve",
            "--http",
            "127.0.0.1:0",
            "--grpc",
            "127.0.0.1:0",
            "--log-format",
            "json",
            "--tiles",
            "2x1,bxo=none",
            "--models",
        ])
        .arg(dir.path())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    // The JSON log line that says where it listens (and how it tiles frames by default),
    // after a warning that a --tiles entry names no served model (a typo of box).
    let mut warned = false;
    let http = loop {
        let line = lines
            .next()
            .expect("serve exited before listening")
            .unwrap();
        let v: Value =
            serde_json::from_str(&line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
        if v["level"] == "WARN" && v["fields"]["model"] == "bxo" {
            warned = true;
        }
        if v["fields"]["message"] == "listening" {
            assert_eq!(v["fields"]["tiles"], "2x1,bxo=none", "{line}");
            assert!(warned, "no warning for --tiles bxo=none before {line}");
            break v["fields"]["http"].as_str().unwrap().to_string();
        }
    };
    let ready = || {
        let mut s = std::net::TcpStream::connect(&http).unwrap();
        use std::io::{Read, Write};
        write!(
            s,
            "GET /health/ready HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut buf = String::new();
        s.read_to_string(&mut buf).unwrap();
        buf.starts_with("HTTP/1.1 200")
    };
    let t0 = std::time::Instant::now();
    while !ready() {
        assert!(t0.elapsed().as_secs() < 30, "never ready");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let code = child.wait().unwrap();
    assert_eq!(code.code(), Some(0), "{rest:?}");
    assert!(rest.iter().any(|l| l.contains("stopped")), "{rest:?}");
}

/// `detect-frames` (issue 14): one frame set through the model, the world map from the
/// bundled rig folder equal to the built-in one, and the bird's-eye picture as a PNG.
#[test]
fn detect_frames_prints_the_world_and_writes_the_birds_eye_picture() {
    let dir = tempfile::tempdir().unwrap();
    let bev = dir.path().join("bev.png");
    let images: Vec<String> = ["fv", "mvl", "mvr", "rv"]
        .iter()
        .map(|c| {
            fixture(&format!("synth_{c}_1280x966.jpg"))
                .display()
                .to_string()
        })
        .collect();
    let m = model("polygon24.onnx");
    let rig = common::root().join("rigs/default").display().to_string();
    let mut args = vec![
        "detect-frames",
        "--model",
        &m,
        "--world",
        "--bev",
        bev.to_str().unwrap(),
        "--rig",
        &rig,
    ];
    args.extend(images.iter().map(String::as_str));
    let o = fisheyedet(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let doc: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(doc["rig"], "default");
    assert_eq!(doc["cameras"][3]["camera"], "RV");
    assert!(!doc["world"]["objects"].as_array().unwrap().is_empty());
    let grounded = doc["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|c| c["detections"].as_array().unwrap())
        .filter(|d| d["ground"]["contact"].is_array())
        .count();
    assert!(
        grounded > 10,
        "{grounded} detections with a ground footprint"
    );
    let png = image::open(&bev).unwrap();
    assert_eq!((png.width(), png.height()), (1124, 484));
    // The built-in rig gives the same map.
    let mut args2: Vec<&str> = vec!["detect-frames", "--model", &m, "--world"];
    args2.extend(images.iter().map(String::as_str));
    let o2 = fisheyedet(&args2);
    let doc2: Value = serde_json::from_slice(&o2.stdout).unwrap();
    assert_eq!(doc["world"]["occupancy"], doc2["world"]["occupancy"]);
    // One image per camera, and cameras the rig has.
    let o = fisheyedet(&["detect-frames", "--model", &m, &images[0]]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("1 images for 4 cameras"),
        "{}",
        stderr(&o)
    );
    let o = fisheyedet(&[
        "detect-frames",
        "--model",
        &m,
        "--world",
        "--cameras",
        "XX",
        &images[0],
    ]);
    assert!(stderr(&o).contains("no camera \"XX\""), "{}", stderr(&o));
}

#[test]
fn bench_measures_raw_and_service_at_each_batch_size_and_refuses_a_missing_provider() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let o = fisheyedet(&[
        "bench",
        "--model",
        &fixture("box.onnx").display().to_string(),
        "--batches",
        "1,3",
        "--seconds",
        "0.3",
        "--json",
        &json.display().to_string(),
        "--compare-cpu",
        "true",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("| batch | raw frames/s |"), "{table}");
    let r: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(r["providers"], serde_json::json!(["cpu"]));
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    for (row, b) in rows.iter().zip([1, 3]) {
        assert_eq!(row["batch"], b);
        assert_eq!(row["failed_sets"], 0, "{row}");
        assert_eq!(row["failed_raw_sets"], 0, "{row}");
        for k in [
            "raw_frames_per_s",
            "service_frames_per_s",
            "service_over_raw",
            "nv12_frames_per_s",
            "nv12_over_raw",
            "shm_frames_per_s",
            "shm_over_raw",
            "idle_shm_set_p50_ms",
        ] {
            assert!(row[k].as_f64().unwrap() > 0.0, "{k}: {row}");
        }
        let (p50, p99) = (
            row["set_p50_ms"].as_f64().unwrap(),
            row["set_p99_ms"].as_f64().unwrap(),
        );
        assert!(p50 > 0.0 && p99 >= p50, "{row}");
    }
    // Against itself: the comparison must find no difference.
    let a = &r["against_cpu"];
    assert_eq!(a["frames"], 4, "{a}");
    assert_eq!(a["max_abs_head_diff"], 0.0, "{a}");
    assert_eq!(a["same_detections"], true, "{a}");
    assert!(a["detections_cpu"].as_u64().unwrap() > 0, "{a}");
    assert_eq!(a["detections_cpu"], a["detections_here"]);

    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args([
            "bench",
            "--model",
            &model("box.onnx"),
            "--execution-providers",
            "cuda",
        ])
        .env(
            "ORT_DYLIB_PATH",
            common::root()
                .join(".ort")
                .join(fisheyedet::engine::runtime::ORT_LIBRARY),
        )
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("execution provider cuda (CUDAExecutionProvider) is not in"),
        "{}",
        stderr(&o)
    );
}

/// Issue 28, item 3: the pretty log format is coloured on a terminal only (script(1) gives the
/// server one), and not at all when `NO_COLOR` is set; piped into a file it is plain text.
#[test]
fn pretty_logs_are_coloured_only_on_a_terminal_and_never_with_no_color() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(fixture("box.onnx"), dir.path().join("box.onnx")).unwrap();
    let serve = format!(
        "timeout -s INT 8 {} serve --http 127.0.0.1:0 --grpc 127.0.0.1:0 --log-format pretty --models {}",
        env!("CARGO_BIN_EXE_fisheyedet"),
        dir.path().display()
    );
    let run = |terminal: bool, no_color: Option<&str>| {
        let mut c = if terminal {
            let mut c = Command::new("script");
            c.args(["-qec", &serve, "/dev/null"]);
            c
        } else {
            let mut c = Command::new("sh");
            c.args(["-c", &format!("{serve} 2>&1")]);
            c
        };
        c.env_remove("NO_COLOR").env_remove("RUST_LOG");
        if let Some(v) = no_color {
            c.env("NO_COLOR", v);
        }
        c.output().unwrap()
    };
    let outs = std::thread::scope(|s| {
        let cases = [
            (false, None),
            (true, None),
            (true, Some("1")),
            (true, Some("")),
        ];
        let handles: Vec<_> = cases
            .map(|(t, n)| s.spawn(move || String::from_utf8_lossy(&run(t, n).stdout).into_owned()))
            .into_iter()
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap())
            .collect::<Vec<_>>()
    });
    for o in &outs {
        assert!(o.contains("listening"), "{o}");
    }
    let [piped, tty, tty_no_color, tty_empty_no_color] = &outs[..] else {
        unreachable!()
    };
    assert!(!piped.contains('\x1b'), "{piped}");
    assert!(tty.contains("\x1b["), "{tty}");
    assert!(!tty_no_color.contains('\x1b'), "{tty_no_color}");
    // An empty NO_COLOR does not count (no-color.org).
    assert!(tty_empty_no_color.contains("\x1b["), "{tty_empty_no_color}");
}
