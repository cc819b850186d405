//! Raw camera frames (NV12, YUYV, UYVY, RGB8, BGR8), checked against independent decoders and
//! through the real servers:
//! - the colour cross-check: OpenCV makes NV12, YUYV and UYVY buffers of a real 1280×966 frame
//!   and decodes them to RGB, Pillow resizes that to the model input (as training does), and
//!   fisheyedet's one-pass conversion of the same buffers must agree (max and mean stated);
//! - HTTP (`application/octet-stream` with the layout in the query, and multipart parts with
//!   it in their media type) and gRPC (`Frame.raw`, `DetectRequest.raw`, `StreamFrames`): an
//!   RGB8 frame of a PNG's pixels gets exactly the PNG's detections, an NV12 one nearly them;
//! - bad buffers (short, long, odd sizes, bad strides, unknown formats) are refused with the
//!   status and a message that names what is wrong.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use fisheyedet::engine::contract::{InputSpec, ResizeMode};
use fisheyedet::engine::preprocess::{DEFAULT_LIMITS, PixelFormat, Preprocessor, RawLayout};

#[test]
fn the_one_pass_conversion_agrees_with_opencv_and_pillow() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (272u32, 144u32);
    let size = common::run_python_file(
        &common::root().join("tests/crosscheck/raw_colour.py"),
        &[
            &common::fixture("synth_fv_1280x966.jpg"),
            dir.path(),
            std::path::Path::new(&w.to_string()),
            std::path::Path::new(&h.to_string()),
        ],
    );
    assert_eq!(size.trim(), "1280x966");
    // Identity normalisation: the tensor is the resized RGB / 255.
    let input = InputSpec {
        name: "images".into(),
        width: w,
        height: h,
        resize: ResizeMode::Stretch,
        mean: [0.0; 3],
        std: [1.0; 3],
        pad_value: 0.0,
    };
    let mut pre = Preprocessor::new(&input);
    for format in [PixelFormat::Nv12, PixelFormat::Yuyv, PixelFormat::Uyvy] {
        let name = format.as_str();
        let data = std::fs::read(dir.path().join(format!("{name}.raw"))).unwrap();
        let layout = RawLayout {
            format,
            width: 1280,
            height: 966,
            stride: 0,
        };
        // From the full-size planes against Pillow's resize, and box-reduced first (the
        // default) against Pillow's reduce, then resize.
        for (reduce, reference) in [(false, "ref"), (true, "box.ref")] {
            let want = std::fs::read(dir.path().join(format!("{name}.{reference}"))).unwrap();
            let mut out = vec![0.0f32; pre.slot_len()];
            pre.run_raw(&layout, &data, DEFAULT_LIMITS, reduce, &mut out)
                .unwrap();
            let plane = (w * h) as usize;
            let diffs: Vec<f32> = (0..plane * 3)
                .map(|i| {
                    let (c, p) = (i / plane, i % plane);
                    (out[i] * 255.0 - want[p * 3 + c] as f32).abs()
                })
                .collect();
            let max = diffs.iter().cloned().fold(0.0, f32::max);
            let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
            eprintln!(
                "{name} (box-reduced: {reduce}) vs OpenCV + Pillow: max {max:.1}, mean {mean:.3} grey levels"
            );
            assert!(
                max <= 8.0 && mean <= 1.0,
                "{name} (box-reduced: {reduce}): max {max}, mean {mean}"
            );
        }
    }
}

use fisheyedet::server::grpc::pb;
use reqwest::multipart::{Form, Part};
use serde_json::Value;

/// The synthetic front frame's pixels, its PNG, and OpenCV's NV12 of it.
struct Frames {
    rgb: Vec<u8>,
    png: Vec<u8>,
    nv12: Vec<u8>,
}

fn frames() -> Frames {
    let img = image::open(common::fixture("synth_fv_1280x966.jpg"))
        .unwrap()
        .to_rgb8();
    let dir = tempfile::tempdir().unwrap();
    common::run_python_file(
        &common::root().join("tests/crosscheck/raw_colour.py"),
        &[
            &common::fixture("synth_fv_1280x966.jpg"),
            dir.path(),
            std::path::Path::new("272"),
            std::path::Path::new("144"),
        ],
    );
    Frames {
        png: common::encode_png(img.clone()),
        rgb: img.into_raw(),
        nv12: std::fs::read(dir.path().join("NV12.raw")).unwrap(),
    }
}

/// A server on the bundled polygon24 graph, with room for raw bodies.
async fn server() -> (fisheyedet::server::Running, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        common::root().join("models/polygon24.onnx"),
        dir.path().join("polygon24.onnx"),
    )
    .unwrap();
    let models = dir.path().to_path_buf();
    let (srv, _fixtures) = common::serve_fixtures(&[], move |c| {
        c.models = models;
        c.max_body_bytes = 16 << 20;
    })
    .await;
    (srv, dir)
}

fn boxes(v: &Value) -> Vec<(String, [f64; 4])> {
    v["detections"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|d| d["score"].as_f64().unwrap() >= 0.4)
        .map(|d| {
            let b: Vec<f64> = d["bbox"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            (
                d["class"].as_str().unwrap().to_string(),
                [b[0], b[1], b[2], b[3]],
            )
        })
        .collect()
}

/// Share of `a`'s confident detections that `b` has too (same class, box IoU ≥ 0.7).
fn found_again(a: &[(String, [f64; 4])], b: &[(String, [f64; 4])]) -> f64 {
    let iou = |p: &[f64; 4], q: &[f64; 4]| {
        let iw = (p[2].min(q[2]) - p[0].max(q[0])).max(0.0);
        let ih = (p[3].min(q[3]) - p[1].max(q[1])).max(0.0);
        let area = |r: &[f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
        iw * ih / (area(p) + area(q) - iw * ih)
    };
    let hits = a
        .iter()
        .filter(|(c, p)| b.iter().any(|(d, q)| c == d && iou(p, q) >= 0.7))
        .count();
    hits as f64 / a.len().max(1) as f64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_takes_raw_frames_and_refuses_bad_buffers() {
    let f = frames();
    let (srv, _dir) = server().await;
    let base = format!("http://{}/v1/models/polygon24", srv.http);
    let c = reqwest::Client::new();
    let post = |ct: &'static str, q: String, body: Vec<u8>| {
        c.post(format!("{base}/detect{q}"))
            .header("content-type", ct)
            .body(body)
            .send()
    };
    let png: Value = post("image/png", String::new(), f.png.clone())
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(boxes(&png).len() >= 3, "{png}");
    // The same pixels as RGB8, and as BGR8 with rows padded to 3856 bytes: the same answer.
    let rgb: Value = post(
        "application/octet-stream",
        "?format=RGB8&width=1280&height=966".into(),
        f.rgb.clone(),
    )
    .await
    .unwrap()
    .json()
    .await
    .unwrap();
    assert_eq!(rgb["detections"], png["detections"]);
    let bgr: Vec<u8> = f
        .rgb
        .chunks(3840)
        .flat_map(|row| {
            let mut r: Vec<u8> = row.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
            r.resize(3856, 0x5A);
            r
        })
        .collect();
    let bgr: Value = post(
        "application/octet-stream",
        "?format=bgr8&width=1280&height=966&stride=3856".into(),
        bgr,
    )
    .await
    .unwrap()
    .json()
    .await
    .unwrap();
    assert_eq!(bgr["detections"], png["detections"]);
    // NV12 (OpenCV's conversion of the frame): nearly the same detections.
    let nv12: Value = post(
        "application/octet-stream",
        "?format=NV12&width=1280&height=966".into(),
        f.nv12.clone(),
    )
    .await
    .unwrap()
    .json()
    .await
    .unwrap();
    let again = found_again(&boxes(&png), &boxes(&nv12));
    eprintln!("NV12 finds {again:.2} of the PNG's confident detections");
    assert!(again >= 0.8, "{again}: {nv12}");
    assert_eq!(
        (nv12["width"].as_u64(), nv12["height"].as_u64()),
        (Some(1280), Some(966))
    );
    // A frame set: NV12 and JPEG parts together.
    let form = Form::new()
        .part(
            "FV",
            Part::bytes(f.nv12.clone())
                .mime_str("application/octet-stream; format=NV12; width=1280; height=966")
                .unwrap(),
        )
        .part(
            "MVL",
            Part::bytes(common::read(&common::fixture("synth_mvl_1280x966.jpg")))
                .mime_str("image/jpeg")
                .unwrap(),
        );
    let set: Value = c
        .post(format!("{base}/frames"))
        .multipart(form)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(set["cameras"].as_array().map(Vec::len), Some(2), "{set}");
    assert_eq!(set["cameras"][0]["detections"], nv12["detections"]);
    // Bad buffers and layouts: refused, saying what is wrong.
    let short = f.nv12[..f.nv12.len() - 1].to_vec();
    for (ct, q, body, status, code, want) in [
        (
            "application/octet-stream",
            "?format=NV12&width=1280&height=966",
            short,
            422,
            "invalid_image",
            "needs 1854720 bytes, the buffer has 1854719",
        ),
        (
            "application/octet-stream",
            "?format=NV12&width=1279&height=966",
            f.nv12.clone(),
            422,
            "invalid_image",
            "must be even",
        ),
        (
            "application/octet-stream",
            "?format=RGB8&width=1280&height=966&stride=100",
            f.rgb.clone(),
            422,
            "invalid_image",
            "shorter than a row",
        ),
        (
            "application/octet-stream",
            "?format=RGB8&width=1280",
            f.rgb.clone(),
            400,
            "invalid_parameter",
            "needs height",
        ),
        (
            "application/octet-stream",
            "?format=I420&width=1280&height=966",
            f.nv12.clone(),
            400,
            "invalid_parameter",
            "unknown variant `I420`",
        ),
        (
            "application/octet-stream",
            "?format=RGB8&width=100000&height=966",
            vec![0; 16],
            413,
            "image_too_large",
            "over the limit",
        ),
        (
            "application/octet-stream",
            "",
            f.rgb.clone(),
            400,
            "invalid_parameter",
            "needs format",
        ),
        (
            "image/png",
            "?format=RGB8&width=1280&height=966",
            f.png.clone(),
            400,
            "invalid_parameter",
            "send it as application/octet-stream",
        ),
    ] {
        let r = post(ct, q.to_string(), body).await.unwrap();
        let s = r.status().as_u16();
        let v: Value = r.json().await.unwrap();
        let msg = v["error"]["message"].as_str().unwrap_or_default();
        assert_eq!(
            (s, v["error"]["code"].as_str()),
            (status, Some(code)),
            "{q}: {v}"
        );
        assert!(msg.contains(want), "{q}: {msg}");
    }
    let form = Form::new().part(
        "FV",
        Part::bytes(f.nv12.clone())
            .mime_str("application/octet-stream; format=NV12; width=1280; height=966")
            .unwrap(),
    );
    let r = c
        .post(format!("{base}/frames?render=bev"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 400);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_takes_raw_frames_in_detect_frames_and_streams() {
    let f = frames();
    let (srv, _dir) = server().await;
    let mut c = common::grpc_client(srv.grpc).await;
    let raw = |format: pb::PixelFormat, data: &[u8]| pb::RawImage {
        format: format as i32,
        width: 1280,
        height: 966,
        stride: 0,
        data: data.to_vec().into(),
    };
    let encoded = c
        .detect(pb::DetectRequest {
            model: "polygon24".into(),
            image: f.png.clone().into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let rgb = c
        .detect(pb::DetectRequest {
            model: "polygon24".into(),
            raw: Some(raw(pb::PixelFormat::Rgb8, &f.rgb)),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(encoded.detections.len() >= 3);
    assert_eq!(rgb.detections, encoded.detections);
    assert_eq!((rgb.width, rgb.height), (1280, 966));
    let set = |frames: Vec<pb::Frame>, sequence| pb::DetectFramesRequest {
        model: "polygon24".into(),
        frames,
        sequence,
        ..Default::default()
    };
    let nv12_frame = |camera: &str| pb::Frame {
        camera: camera.into(),
        image: Default::default(),
        raw: Some(raw(pb::PixelFormat::Nv12, &f.nv12)),
    };
    let r = c
        .detect_frames(set(vec![nv12_frame("FV"), nv12_frame("RV")], 0))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.cameras.len(), 2);
    assert_eq!(r.cameras[0].detections, r.cameras[1].detections);
    // A stream of raw sets, one of them bad: it gets its error and the stream goes on.
    let mut bad = nv12_frame("FV");
    bad.raw.as_mut().unwrap().data = f.nv12[..1000].to_vec().into();
    let sets = vec![
        set(vec![nv12_frame("FV")], 1),
        set(vec![bad], 2),
        set(vec![nv12_frame("FV")], 3),
    ];
    let mut stream = c
        .stream_frames(futures::stream::iter(sets))
        .await
        .unwrap()
        .into_inner();
    let mut got = Vec::new();
    while let Some(m) = stream.message().await.unwrap() {
        got.push((m.sequence, m.error.map(|e| e.message)));
    }
    assert_eq!(got.len(), 3);
    assert_eq!((got[0].0, got[0].1.is_none()), (1, true));
    assert!(
        got[1]
            .1
            .as_deref()
            .unwrap_or_default()
            .contains("needs 1854720 bytes, the buffer has 1000"),
        "{got:?}"
    );
    assert!(got[2].1.is_none());
    // Refusals: both sources, no format, a bad size.
    let both = pb::Frame {
        camera: "FV".into(),
        image: f.png.clone().into(),
        raw: Some(raw(pb::PixelFormat::Nv12, &f.nv12)),
    };
    let mut unspecified = nv12_frame("FV");
    unspecified.raw.as_mut().unwrap().format = 0;
    let mut odd = nv12_frame("FV");
    odd.raw.as_mut().unwrap().width = 1281;
    for (frame, want) in [
        (both, "either image (encoded) or raw"),
        (unspecified, "is not a pixel format"),
        (odd, "must be even"),
    ] {
        let e = c.detect_frames(set(vec![frame], 0)).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
        assert!(e.message().contains(want), "{}", e.message());
    }
    srv.shutdown().await;
}

/// Runs a tritonclient script of tests/crosscheck/ against the server (its HTTP and gRPC
/// addresses, the model, then `args`) and reads the JSON it prints.
async fn tritonclient(script: &str, srv: &fisheyedet::server::Running, args: &[&str]) -> Value {
    let mut all = vec![
        srv.http.to_string(),
        srv.grpc.to_string(),
        "polygon24".into(),
    ];
    all.extend(args.iter().map(|a| a.to_string()));
    let path = common::root().join("tests/crosscheck").join(script);
    let out = tokio::task::spawn_blocking(move || {
        let args: Vec<&std::path::Path> = all.iter().map(std::path::Path::new).collect();
        common::run_python_file(&path, &args)
    })
    .await
    .unwrap();
    serde_json::from_str(out.trim()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tritonclient_sends_raw_frames_over_v2_http_and_grpc() {
    let f = frames();
    let (srv, dir) = server().await;
    let (rgb_path, nv12_path) = (dir.path().join("fv.rgb"), dir.path().join("fv.nv12"));
    std::fs::write(&rgb_path, &f.rgb).unwrap();
    std::fs::write(&nv12_path, &f.nv12).unwrap();
    // /v1's answers for the same frames.
    let c = reqwest::Client::new();
    let v1 = |q: &'static str, body: Vec<u8>| {
        c.post(format!("http://{}/v1/models/polygon24/detect{q}", srv.http))
            .header("content-type", "application/octet-stream")
            .body(body)
            .send()
    };
    let v1_rgb: Value = v1("?format=RGB8&width=1280&height=966", f.rgb.clone())
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let v1_nv12: Value = v1("?format=NV12&width=1280&height=966", f.nv12.clone())
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let r = tritonclient(
        "tritonclient_raw.py",
        &srv,
        &[
            rgb_path.to_str().unwrap(),
            nv12_path.to_str().unwrap(),
            "1280",
            "966",
        ],
    )
    .await;
    for proto in ["http", "grpc"] {
        let p = &r[proto];
        assert_eq!(p["rgb"]["detections"], v1_rgb["detections"], "{proto}");
        assert_eq!(p["nv12"][0]["detections"], v1_nv12["detections"], "{proto}");
        assert_eq!(p["nv12"][1]["detections"], v1_nv12["detections"], "{proto}");
        let short = p["short"].as_str().unwrap_or_default();
        assert!(
            short.contains("needs 1854720 bytes, the buffer has 1854718"),
            "{proto}: {short}"
        );
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tritonclient_shared_memory_gives_the_inline_answers() {
    let f = frames();
    let (srv, dir) = server().await;
    let nv12_path = dir.path().join("fv.nv12");
    std::fs::write(&nv12_path, &f.nv12).unwrap();
    let r = tritonclient(
        "tritonclient_shm.py",
        &srv,
        &[nv12_path.to_str().unwrap(), "1280", "966"],
    )
    .await;
    for proto in ["http", "grpc"] {
        let p = &r[proto];
        assert_eq!(
            p["status"].as_array().map(Vec::len),
            Some(1),
            "{proto}: {p}"
        );
        assert_eq!(p["status"][0]["byte_size"], 2 * 1_854_720, "{proto}");
        assert!(!p["inline"][0]["detections"].as_array().unwrap().is_empty());
        assert_eq!(p["shm"], p["inline"], "{proto}");
        assert_eq!(
            p["offset"][0]["detections"], p["inline"][1]["detections"],
            "{proto}"
        );
        let past = p["errors"]["past_end"].as_str().unwrap_or_default();
        assert!(past.contains("is past region"), "{proto}: {past}");
        let unknown = p["errors"]["unknown"].as_str().unwrap_or_default();
        assert!(
            unknown.contains("no shared-memory region \"no_such_region\""),
            "{proto}: {unknown}"
        );
        assert_eq!(p["after_unregister"], 0, "{proto}");
    }
    srv.shutdown().await;
}
