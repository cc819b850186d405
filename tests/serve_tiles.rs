//! Tiled detection through the real server (docs/tiles.md): `serve --tiles` defaults, for
//! every model and per model, and a request's own `tiles`, each equal to the library's tiled
//! answer; grids that cannot run are refused.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::{error_code, fixture, part, read, serve_fixtures};
use fisheyedet::server::config::TileDefaults;
use reqwest::multipart::{Form, Part};
use serde_json::Value;

/// The library's detections as the server sends them.
fn library_detections(graph: &str, image: &str) -> Value {
    common::as_served(&common::library_detections(graph, image))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_server_started_with_tiles_tiles_every_frame_unless_a_request_says_none() {
    // The bundled polygon24: the fixture graphs answer alike whatever a window shows.
    let graph = common::root().join("models/polygon24.onnx");
    let models = tempfile::tempdir().unwrap();
    std::fs::copy(&graph, models.path().join("polygon24.onnx")).unwrap();
    // The same graph under a second name, untiled by its own --tiles entry.
    std::fs::copy(&graph, models.path().join("untiled.onnx")).unwrap();
    let (srv, _dir) = serve_fixtures(&[], |c| {
        c.models = models.path().to_path_buf();
        c.tiles = TileDefaults::parse("2x1,untiled=none").unwrap();
        c.max_body_bytes = 32 << 20;
    })
    .await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    // A frame with something in it, as PNG and as raw RGB8: the same pixels.
    let rgb = image::load_from_memory(&read(&fixture("synth_fv_1280x966.jpg")))
        .unwrap()
        .to_rgb8();
    let mut png = Vec::new();
    rgb.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let untiled = common::as_served(&common::detections_of(
        fisheyedet::engine::model::Model::load(&graph, &Default::default()).unwrap(),
        &png,
    ));
    let (t21, t22) = (
        common::as_served(&common::library_tiled_bytes(&graph, &png, "2x1")),
        common::as_served(&common::library_tiled_bytes(&graph, &png, "2x2")),
    );
    assert_ne!(t21, untiled, "tiles change the answer on this frame");
    let detect = |query: &str, ctype: &str, body: Vec<u8>| {
        common::send_json(
            c.post(format!("{base}/v1/models/polygon24/detect{query}"))
                .header("content-type", ctype)
                .body(body),
        )
    };
    for (query, want) in [("", &t21), ("?tiles=none", &untiled), ("?tiles=2x2", &t22)] {
        let body = detect(query, "image/png", png.clone()).await;
        assert_eq!(&body["detections"], want, "{query:?}");
    }
    // Per model: the second name's own entry (none) wins over the default for every model,
    // and a request still overrides it.
    for (query, want) in [("", &untiled), ("?tiles=2x1", &t21)] {
        let body = common::send_json(
            c.post(format!("{base}/v1/models/untiled/detect{query}"))
                .header("content-type", "image/png")
                .body(png.clone()),
        )
        .await;
        assert_eq!(&body["detections"], want, "untiled{query:?}");
    }
    for (model, tiles) in [("polygon24", "2x1"), ("untiled", "none")] {
        let info = common::send_json(c.get(format!("{base}/v1/models/{model}"))).await;
        assert_eq!(info["tiles"], tiles, "{model}");
    }
    // A raw frame is tiled as its PNG is.
    let body = detect(
        "?format=RGB8&width=1280&height=966",
        "application/octet-stream",
        rgb.as_raw().clone(),
    )
    .await;
    assert_eq!(body["detections"], t21);
    // Each frame took 3 model inputs: a frame set of 4 runs as 12 inputs.
    let form = ["FV", "MVL", "MVR", "RV"]
        .into_iter()
        .fold(Form::new(), |f, cam| {
            f.part(cam, Part::bytes(png.clone()).mime_str("image/png").unwrap())
        });
    let body = common::send_json(
        c.post(format!("{base}/v1/models/polygon24/frames"))
            .multipart(form),
    )
    .await;
    for cam in body["cameras"].as_array().unwrap() {
        assert_eq!(cam["detections"], t21, "{}", cam["camera"]);
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tiled_detection_returns_what_the_library_finds_and_refuses_what_cannot_run() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |_| {}).await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let tiled = |image: &str, t: &str| -> Value {
        common::as_served(&common::library_tiled("box.onnx", image, t))
    };
    let (w23, b21) = (tiled("white.png", "2x3"), tiled("black.png", "2x1"));
    assert_ne!(
        w23,
        library_detections("box.onnx", "white.png"),
        "tiles add detections"
    );
    let body: Value = common::send_json(
        c.post(format!("{base}/v1/models/box/detect?tiles=2x3"))
            .header("content-type", "image/png")
            .body(read(&fixture("white.png"))),
    )
    .await;
    assert_eq!(body["detections"], w23);
    // A frame set: 4 cameras of 3 inputs each (12) run in batches of at most 8 inputs.
    let form = Form::new()
        .part("FV", part("black.png"))
        .part("MVL", part("black.png"))
        .part("MVR", part("black.png"))
        .part("RV", part("black.png"));
    let body: Value = common::send_json(
        c.post(format!("{base}/v1/models/box/frames?tiles=2x1"))
            .multipart(form),
    )
    .await;
    for cam in body["cameras"].as_array().unwrap() {
        assert_eq!(cam["detections"], b21, "{}", cam["camera"]);
    }
    let batch = body["timings"]["batch_size"].as_u64().unwrap();
    assert!((3..=8).contains(&batch), "{batch}");
    let png = || read(&fixture("white.png"));
    let cases = [
        ("tiles=5x5", png(), "image/png", "each in 1..=4"),
        ("tiles=1x1", png(), "image/png", "at least two windows"),
        ("tiles=two", png(), "image/png", "COLSxROWS"),
        // 10 inputs per frame: more than a batch (--max-batch 8).
        ("tiles=3x3", png(), "image/png", "--max-batch"),
    ];
    for (q, body, ctype, says) in cases {
        let r = c
            .post(format!("{base}/v1/models/box/detect?{q}"))
            .header("content-type", ctype)
            .body(body)
            .send()
            .await
            .unwrap();
        let (status, code, message) = error_code(r).await;
        assert_eq!(
            (status, code.as_str()),
            (400, "invalid_parameter"),
            "{q}: {message}"
        );
        assert!(message.contains(says), "{q}: {message}");
    }
    // Still serving, untiled as before.
    let body: Value = common::send_json(
        c.post(format!("{base}/v1/models/box/detect"))
            .header("content-type", "image/png")
            .body(png()),
    )
    .await;
    assert_eq!(
        body["detections"],
        library_detections("box.onnx", "white.png")
    );
    srv.shutdown().await;
}
