//! The real server on 127.0.0.1:0 with real fixture graphs, over real HTTP (reqwest): the
//! API, frame sets through the batcher, bad input, back-pressure, deadlines and shutdown.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::collections::BTreeMap;

use common::{error_code, fixture, part, read, serve_fixtures};
use reqwest::multipart::Form;
use serde_json::Value;

/// The library's detections as the server sends them: through JSON text (f32 scores print
/// shortest-first).
fn library_detections(graph: &str, image: &str) -> Value {
    common::as_served(&common::library_detections(graph, image))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_health_metrics_and_openapi() {
    let (srv, _dir) =
        serve_fixtures(&["box.onnx", "polygon.onnx", "bad_channels.onnx"], |_| {}).await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let list: Value = c
        .get(format!("{base}/v1/models"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let by_name: BTreeMap<String, Value> = list["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["name"].as_str().unwrap().to_string(), m.clone()))
        .collect();
    assert_eq!(
        by_name.keys().cloned().collect::<Vec<_>>(),
        ["bad_channels", "box", "polygon"]
    );
    assert_eq!(by_name["polygon"]["representation"], "polygon");
    assert_eq!(by_name["polygon"]["rays"], 12);
    assert_eq!(
        by_name["polygon"]["input_size"],
        serde_json::json!([96, 64])
    );
    // A broken graph is reported, and does not stop the others.
    assert_eq!(by_name["bad_channels"]["state"], "failed");
    assert!(
        by_name["bad_channels"]["reason"]
            .as_str()
            .unwrap()
            .contains("contract needs")
    );
    let one: Value = c
        .get(format!("{base}/v1/models/box"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(one["ready"], true);
    let r = c.get(format!("{base}/health/ready")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        c.get(format!("{base}/health/live"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    let r = c
        .post(format!("{base}/v1/models/bad_channels/detect"))
        .body(read(&fixture("white.png")))
        .send()
        .await
        .unwrap();
    let (status, code, _) = error_code(r).await;
    assert_eq!((status, code.as_str()), (503, "model_not_ready"));

    let doc: Value = c
        .get(format!("{base}/openapi.json"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    for path in [
        "/v1/models",
        "/v1/models/{name}",
        "/v1/models/{name}/detect",
        "/v1/models/{name}/frames",
        "/health/ready",
        "/metrics",
    ] {
        assert!(
            doc["paths"].get(path).is_some(),
            "{path} missing from the OpenAPI document"
        );
    }
    assert!(doc["components"]["schemas"]["Detection"].is_object());

    c.post(format!("{base}/v1/models/box/detect"))
        .body(read(&fixture("white.png")))
        .send()
        .await
        .unwrap();
    let text = c
        .get(format!("{base}/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for needle in [
        "fisheyedet_requests_total{endpoint=\"detect\",model=\"box\",status=\"200\"} 1",
        "fisheyedet_model_ready{model=\"box\"} 1",
        "fisheyedet_model_ready{model=\"bad_channels\"} 0",
        "fisheyedet_batch_size_count{model=\"box\"} 1",
        "fisheyedet_inference_duration_seconds_bucket",
        "fisheyedet_queue_depth{model=\"box\"} 0",
    ] {
        assert!(text.contains(needle), "metrics lack {needle}:\n{text}");
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn detect_and_frames_return_what_the_library_finds() {
    let (srv, _dir) = serve_fixtures(&["box.onnx", "polygon.onnx"], |_| {}).await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    for graph in ["box", "polygon"] {
        let want_white = library_detections(&format!("{graph}.onnx"), "white.png");
        let want_black = library_detections(&format!("{graph}.onnx"), "black.png");
        assert_ne!(want_white, want_black);
        // Raw body, with a request id that comes back.
        let r = c
            .post(format!("{base}/v1/models/{graph}/detect"))
            .header("content-type", "image/png")
            .header("x-request-id", "car-7-frame-42")
            .body(read(&fixture("white.png")))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        assert_eq!(r.headers()["x-request-id"], "car-7-frame-42");
        let body: Value = r.json().await.unwrap();
        assert_eq!(body["detections"], want_white, "{graph}: raw body");
        assert_eq!(
            (body["width"].as_u64(), body["height"].as_u64()),
            (Some(192), Some(96))
        );
        // Multipart part `image`.
        let form = Form::new().part("image", part("black.png"));
        let body: Value = common::send_json(
            c.post(format!("{base}/v1/models/{graph}/detect"))
                .multipart(form),
        )
        .await;
        assert_eq!(body["detections"], want_black, "{graph}: multipart");
        // A four-camera frame set: each camera gets its own image's detections, in one batch.
        let form = Form::new()
            .part("FV", part("white.png"))
            .part("MVL", part("black.png"))
            .part("MVR", part("black.png"))
            .part("RV", part("white.png"));
        let r = c
            .post(format!("{base}/v1/models/{graph}/frames"))
            .multipart(form)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 200);
        let body: Value = r.json().await.unwrap();
        let cams = body["cameras"].as_array().unwrap();
        let names: Vec<&str> = cams.iter().map(|c| c["camera"].as_str().unwrap()).collect();
        assert_eq!(names, ["FV", "MVL", "MVR", "RV"]);
        for (cam, want) in cams
            .iter()
            .zip([&want_white, &want_black, &want_black, &want_white])
        {
            assert_eq!(&cam["detections"], want, "{graph} {}", cam["camera"]);
        }
        assert_eq!(body["timings"]["batch_size"], 4, "the set ran as one batch");
        assert_eq!(
            body["representation"],
            if graph == "box" { "box" } else { "polygon" }
        );
        // Query options reach the decoder.
        let body: Value = common::send_json(
            c.post(format!(
                "{base}/v1/models/{graph}/detect?max_detections=1&masks=rle&score_threshold=0.3"
            ))
            .body(read(&fixture("white.png"))),
        )
        .await;
        let dets = body["detections"].as_array().unwrap();
        assert_eq!(dets.len(), 1);
        assert_eq!(
            dets[0]["segmentation"]["size"],
            serde_json::json!([96, 192])
        );
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_a_stable_code_and_the_server_keeps_serving() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |c| c.max_body_bytes = 200_000).await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let detect = format!("{base}/v1/models/box/detect");
    let frames = format!("{base}/v1/models/box/frames");
    let png = read(&fixture("white.png"));
    let mut nine = Form::new();
    for i in 0..9 {
        nine = nine.part(format!("CAM{i}"), part("white.png"));
    }
    let cases: Vec<(reqwest::RequestBuilder, u16, &str, &str)> = vec![
        (
            c.post(format!("{base}/v1/models/nope/detect"))
                .body(png.clone()),
            404,
            "model_not_found",
            "nope",
        ),
        (
            c.get(format!("{base}/v2/whatever")),
            404,
            "not_found",
            "endpoint",
        ),
        (
            c.post(&detect).body(vec![0u8; 300_000]),
            413,
            "payload_too_large",
            "200000",
        ),
        (
            c.post(&detect).body(read(&fixture("not_image.txt"))),
            422,
            "invalid_image",
            "JPEG or PNG",
        ),
        (
            c.post(&detect).body(read(&fixture("truncated.jpg"))),
            422,
            "invalid_image",
            "truncated",
        ),
        (
            c.post(&detect).body(read(&fixture("corrupt.png"))),
            422,
            "invalid_image",
            "corrupt",
        ),
        (
            c.post(&detect).body(read(&fixture("bomb.png"))),
            413,
            "image_too_large",
            "16384",
        ),
        (
            c.post(&detect).body(Vec::<u8>::new()),
            400,
            "invalid_request",
            "empty",
        ),
        (
            c.post(&frames).multipart(Form::new()),
            400,
            "invalid_request",
            "1 to 8 cameras",
        ),
        (
            c.post(&frames).multipart(nine),
            400,
            "invalid_request",
            "the body has more parts",
        ),
        (
            c.post(&frames).multipart(
                Form::new()
                    .part("FV", part("white.png"))
                    .part("FV", part("black.png")),
            ),
            400,
            "invalid_request",
            "twice",
        ),
        (
            c.post(&frames)
                .multipart(Form::new().part("F V", part("white.png"))),
            400,
            "invalid_request",
            "camera name",
        ),
        (
            c.post(&frames).body(png.clone()),
            400,
            "invalid_request",
            "multipart",
        ),
        (
            c.post(&frames).multipart(
                Form::new()
                    .part("FV", part("white.png"))
                    .part("RV", part("not_image.txt")),
            ),
            422,
            "invalid_image",
            "camera \"RV\"",
        ),
        (
            c.post(format!("{detect}?score_threshold=abc"))
                .body(png.clone()),
            400,
            "invalid_parameter",
            "score_threshold",
        ),
        (
            c.post(format!("{detect}?score_threshold=1.5"))
                .body(png.clone()),
            400,
            "invalid_parameter",
            "score",
        ),
        (
            c.post(format!("{detect}?masks=bitmap")).body(png.clone()),
            400,
            "invalid_parameter",
            "masks",
        ),
        (
            c.post(format!("{detect}?iou_treshold=0.5"))
                .body(png.clone()),
            400,
            "invalid_parameter",
            "iou_treshold",
        ),
        (
            c.post(&detect)
                .header("x-request-timeout-ms", "soon")
                .body(png.clone()),
            400,
            "invalid_parameter",
            "x-request-timeout-ms",
        ),
    ];
    for (i, (req, status, code, needle)) in cases.into_iter().enumerate() {
        let (s, got, msg) = error_code(req.send().await.unwrap()).await;
        assert_eq!((s, got.as_str()), (status, code), "case {i}: {msg}");
        assert!(
            msg.contains(needle),
            "case {i}: {msg:?} should mention {needle:?}"
        );
    }
    // Still serving.
    let r = c.post(&detect).body(png).send().await.unwrap();
    assert_eq!(r.status(), 200);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn many_clients_at_once_get_their_own_results_in_shared_batches() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |c| {
        c.max_queue_delay = std::time::Duration::from_millis(20);
    })
    .await;
    let base = format!("http://{}", srv.http);
    let white = library_detections("polygon.onnx", "white.png");
    let black = library_detections("polygon.onnx", "black.png");
    let c = reqwest::Client::new();
    let clients = (0..16).map(|i| {
        let (c, url) = (c.clone(), format!("{base}/v1/models/polygon/frames"));
        // Each client has its own pattern of white and black cameras.
        let pattern: Vec<bool> = (0..4).map(|k| (i >> k) & 1 == 1).collect();
        async move {
            let mut form = Form::new();
            for (k, w) in pattern.iter().enumerate() {
                form = form.part(
                    ["FV", "MVL", "MVR", "RV"][k],
                    part(if *w { "white.png" } else { "black.png" }),
                );
            }
            let body: Value = common::send_json(c.post(url).multipart(form)).await;
            (pattern, body)
        }
    });
    let results = futures::future::join_all(clients).await;
    for (pattern, body) in results {
        for (cam, w) in body["cameras"].as_array().unwrap().iter().zip(&pattern) {
            assert_eq!(
                cam["detections"],
                if *w { white.clone() } else { black.clone() },
                "{pattern:?}"
            );
        }
    }
    let text = common::get_text(format!("{base}/metrics")).await;
    let value = |name: &str| -> f64 {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} not in metrics"))
    };
    assert_eq!(value("fisheyedet_batch_size_sum{model=\"polygon\"}"), 64.0);
    let batches = value("fisheyedet_batch_size_count{model=\"polygon\"}");
    assert!(
        batches < 16.0,
        "64 frames from 16 concurrent sets ran in {batches} batches: nothing was batched together"
    );
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_429_at_once_and_deadlines_drop_work() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |c| {
        c.max_batch = 4;
        c.max_queue = 4;
        c.max_queue_delay = std::time::Duration::from_millis(30);
    })
    .await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let sets = (0..12).map(|_| {
        let (c, url) = (
            c.clone(),
            format!("{base}/v1/models/polygon/frames?masks=rle"),
        );
        async move {
            let mut form = Form::new();
            for cam in ["FV", "MVL", "MVR", "RV"] {
                form = form.part(cam, part("white.png"));
            }
            let r = c.post(url).multipart(form).send().await.unwrap();
            let retry = r
                .headers()
                .get("retry-after")
                .map(|v| v.to_str().unwrap().to_string());
            let status = r.status().as_u16();
            let body: Value = r.json().await.unwrap();
            (status, retry, body)
        }
    });
    let results = futures::future::join_all(sets).await;
    let ok = results.iter().filter(|r| r.0 == 200).count();
    let full: Vec<_> = results.iter().filter(|r| r.0 == 429).collect();
    assert_eq!(
        ok + full.len(),
        12,
        "only 200 or 429: {:?}",
        results.iter().map(|r| r.0).collect::<Vec<_>>()
    );
    assert!(
        ok >= 1 && !full.is_empty(),
        "{ok} ok, {} refused",
        full.len()
    );
    for (_, retry, body) in &full {
        assert_eq!(retry.as_deref(), Some("1"));
        assert_eq!(body["error"]["code"], "queue_full");
    }
    // A deadline that passes before inference: dropped with 504, not run.
    let before = common::get_text(format!("{base}/metrics")).await;
    let r = c
        .post(format!("{base}/v1/models/polygon/detect"))
        .header("x-request-timeout-ms", "0.001")
        .body(read(&fixture("white.png")))
        .send()
        .await
        .unwrap();
    let (status, code, _) = error_code(r).await;
    assert_eq!((status, code.as_str()), (504, "deadline_exceeded"));
    let after = common::get_text(format!("{base}/metrics")).await;
    let count = |t: &str| {
        t.lines()
            .find(|l| l.starts_with("fisheyedet_batch_size_count"))
            .map(str::to_string)
    };
    assert_eq!(
        count(&before),
        count(&after),
        "the expired request must not run"
    );
    assert!(
        after.contains(
            "fisheyedet_rejected_total{model=\"polygon\",reason=\"deadline_exceeded\"} 1"
        )
    );
    // A generous deadline is met.
    let r = c
        .post(format!("{base}/v1/models/polygon/detect"))
        .header("x-request-timeout-ms", "30000")
        .body(read(&fixture("white.png")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_finishes_accepted_work_and_refuses_new_work() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |c| {
        c.max_queue_delay = std::time::Duration::from_millis(200);
    })
    .await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let inflight: Vec<_> = (0..6)
        .map(|_| {
            let (c, url) = (c.clone(), format!("{base}/v1/models/polygon/detect"));
            tokio::spawn(async move {
                let r = c
                    .post(url)
                    .body(read(&fixture("white.png")))
                    .send()
                    .await
                    .unwrap();
                r.status().as_u16()
            })
        })
        .collect();
    // Wait until all six are queued in the batcher (the 200 ms delay holds them there).
    let svc = srv.service.clone();
    let t0 = std::time::Instant::now();
    while svc.in_flight("polygon") < 6 {
        assert!(t0.elapsed().as_secs() < 10, "requests did not arrive");
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    let http = srv.http;
    let stop = tokio::spawn(srv.shutdown());
    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    assert!(!svc.ready(), "readiness turns false at once");
    for h in inflight {
        assert_eq!(h.await.unwrap(), 200, "accepted work completes");
    }
    stop.await.unwrap();
    // The listener is closed.
    assert!(
        c.get(format!("http://{http}/health/live"))
            .send()
            .await
            .is_err()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_whose_client_went_away_is_dropped_before_inference() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |c| {
        // Frames wait here long enough for the client to give up first.
        c.max_queue_delay = std::time::Duration::from_millis(400);
    })
    .await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let url = format!("{base}/v1/models/polygon/detect");
    let body = read(&fixture("white.png"));
    let gone = tokio::spawn({
        let (c, url, body) = (c.clone(), url.clone(), body.clone());
        async move { c.post(url).body(body).send().await }
    });
    // Wait until its frame sits in the batch queue.
    let t0 = std::time::Instant::now();
    loop {
        let text = common::get_text(format!("{base}/metrics")).await;
        if text.contains("fisheyedet_queue_depth{model=\"polygon\"} 1") {
            break;
        }
        assert!(
            t0.elapsed().as_secs() < 10,
            "the frame never reached the queue"
        );
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    gone.abort(); // the client hangs up while its frame is queued
    let _ = gone.await;
    tokio::time::sleep(std::time::Duration::from_millis(600)).await;
    let text = common::get_text(format!("{base}/metrics")).await;
    assert!(
        text.contains("fisheyedet_rejected_total{model=\"polygon\",reason=\"client_gone\"} 1"),
        "{text}"
    );
    assert!(
        !text.contains("fisheyedet_batch_size_count{model=\"polygon\"} 1"),
        "the abandoned frame must not run:\n{text}"
    );
    // The next client is served normally.
    assert_eq!(c.post(url).body(body).send().await.unwrap().status(), 200);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_model_names_add_no_metric_series_and_are_echoed_only_in_part() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |_| {}).await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let names: Vec<String> = (0..5)
        .map(|i| format!("m{i}{}", "x".repeat(2000)))
        .collect();
    for name in &names {
        // Through the multipart path this time.
        let form = Form::new().part("image", part("white.png"));
        let url = format!("{base}/v1/models/{name}/detect");
        let r = c.post(url).multipart(form).send().await.unwrap();
        let (status, code, message) = error_code(r).await;
        assert_eq!((status, code.as_str()), (404, "model_not_found"));
        assert!(
            message.len() < 200,
            "the name is echoed in part: {} bytes",
            message.len()
        );
    }
    // What GET /metrics serves.
    common::assert_unknown_names_counted(
        &srv,
        "xxxxxxxx",
        r#"fisheyedet_requests_total{endpoint="detect",model="_unknown",status="404"} 5"#,
    );
    srv.shutdown().await;
}
