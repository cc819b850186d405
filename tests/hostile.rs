//! Issue 12: one hostile or broken client must not take the server down or wedge it. Each test
//! here is one finding of that issue, against a real server on loopback.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::time::Duration;

use common::{fixture, read, serve_fixtures};
use fisheyedet::server::worker::fault::{self, Fault};
use serde_json::Value;

/// A PNG of `w`×`h` grey pixels (the width selects an injected fault).
fn png(w: u32, h: u32) -> Vec<u8> {
    common::encode_png(image::RgbImage::from_pixel(w, h, image::Rgb([90, 90, 90])))
}

async fn json(r: reqwest::Response) -> (u16, Value) {
    let status = r.status().as_u16();
    (status, r.json().await.unwrap())
}

/// Finding 5: a panic in a worker answers that batch `internal`, gives the worker back, and the
/// next request is served; a stuck worker fails liveness; repeated panics fail the model.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_panic_is_contained_and_repeated_panics_fail_the_model() {
    const PANIC_W: u32 = 331;
    const STALL_W: u32 = 332;
    fault::inject(PANIC_W, Fault::Panic);
    fault::inject(STALL_W, Fault::Stall(Duration::from_millis(2500)));
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |c| {
        c.sessions_per_model = 1; // one worker: a lost permit would wedge the model
        c.max_queue_delay = Duration::ZERO;
        c.stuck_worker = Duration::from_millis(500);
    })
    .await;
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::builder()
        .timeout(Duration::from_secs(20))
        .build()
        .unwrap();
    let url = format!("{base}/v1/models/box/detect");
    let good = read(&fixture("white.png"));

    let (status, body) = json(c.post(&url).body(png(PANIC_W, 40)).send().await.unwrap()).await;
    assert_eq!(status, 500, "{body}");
    assert_eq!(body["error"]["code"], "internal", "{body}");
    // The same single worker serves the next request.
    let r = c.post(&url).body(good.clone()).send().await.unwrap();
    assert_eq!(r.status(), 200, "after a panic the model must keep serving");

    // A stalled batch: liveness says stuck while it runs and live again after.
    let stalled = tokio::spawn({
        let (c, url) = (c.clone(), url.clone());
        async move { c.post(url).body(png(STALL_W, 40)).send().await }
    });
    let t0 = std::time::Instant::now();
    loop {
        let (status, body) = json(c.get(format!("{base}/health/live")).send().await.unwrap()).await;
        if status == 503 {
            assert_eq!(body["status"], "stuck", "{body}");
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "liveness never saw the stall"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(stalled.await.unwrap().unwrap().status(), 200);
    let live = c.get(format!("{base}/health/live")).send().await.unwrap();
    assert_eq!(live.status(), 200);

    // Two more panics make three: the model is failed, said so, and refuses work.
    for _ in 0..2 {
        let r = c.post(&url).body(png(PANIC_W, 40)).send().await.unwrap();
        assert_eq!(r.status(), 500);
    }
    // The worker counts a panic right after the batch's answers have gone out.
    let t0 = std::time::Instant::now();
    let info = loop {
        let (_, info) = json(c.get(format!("{base}/v1/models/box")).send().await.unwrap()).await;
        if info["state"] == "failed" || t0.elapsed() > Duration::from_secs(5) {
            break info;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(info["state"], "failed", "{info}");
    assert!(
        info["reason"].as_str().unwrap().contains("panicked"),
        "{info}"
    );
    let (status, body) = json(c.post(&url).body(good).send().await.unwrap()).await;
    assert_eq!(
        (status, &body["error"]["code"]),
        (503, &Value::from("model_not_ready"))
    );
    let metrics = srv.service.metrics.render();
    assert!(
        metrics.contains(r#"fisheyedet_worker_panics_total{model="box"} 3"#),
        "{metrics}"
    );
    assert!(metrics.contains(r#"fisheyedet_model_ready{model="box"} 0"#));
    srv.shutdown().await;
}

/// Finding 6: a client that sends a slow-to-decode image and hangs up at once does not free
/// its admission permit or its decode slot while the decode goes on, so send-and-abort loops
/// cannot run more decodes than `--preprocess-threads`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abandoned_requests_keep_their_permits_until_their_decode_ends() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |c| {
        c.preprocess_threads = 1;
        c.max_body_bytes = 64 << 20;
    })
    .await;
    // Large and slow to decode (a debug build inflates and unfilters ~12 Mpx).
    let big = common::encode_png(image::RgbImage::from_fn(4000, 3000, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x + y) % 239) as u8])
    }));
    let url = format!("http://{}/v1/models/box/detect", srv.http);
    let c = reqwest::Client::new();
    let active = srv.service.metrics.preprocess_active.clone();
    let (mut peak, mut held) = (0, 0);
    for _ in 0..6 {
        let send = tokio::spawn({
            let (c, url, big) = (c.clone(), url.clone(), big.clone());
            async move { c.post(url).body(big).send().await }
        });
        // Until its decode is running (or 5 s), then hang up.
        let t0 = std::time::Instant::now();
        while active.get() == 0 && t0.elapsed() < Duration::from_secs(5) {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        send.abort();
        let _ = send.await;
        tokio::time::sleep(Duration::from_millis(20)).await;
        peak = peak.max(active.get());
        held = held.max(srv.service.in_flight("box"));
    }
    assert!(
        peak <= 1,
        "{peak} decodes at once with --preprocess-threads 1"
    );
    assert!(
        held >= 1,
        "an abandoned request's decode must keep its admission permit"
    );
    // Everything comes back once the decodes end.
    let t0 = std::time::Instant::now();
    while srv.service.in_flight("box") > 0 || active.get() > 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "permits never came back"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let good = c.post(&url).body(read(&fixture("white.png")));
    assert_eq!(json(good.send().await.unwrap()).await.0, 200);
    srv.shutdown().await;
}

/// Finding 4: an image with an extreme side is refused from its header (it passed the pixel
/// limit before), and the mask work of one image is bounded with a clear 422.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn extreme_sides_and_unbounded_mask_work_are_refused() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |c| {
        c.max_body_bytes = 16 << 20;
        c.max_mask_columns = 20_000;
    })
    .await;
    let base = format!("http://{}/v1/models/polygon/detect", srv.http);
    let c = reqwest::Client::new();
    // 400,000 × 16: 6.4 Mpx, under the pixel limit; a side 49× the default --max-side.
    let long = common::encode_png(image::GrayImage::from_pixel(
        400_000,
        16,
        image::Luma([128]),
    ));
    let t0 = std::time::Instant::now();
    let (status, body) = json(c.post(&base).body(long).send().await.unwrap()).await;
    assert_eq!(
        (status, &body["error"]["code"]),
        (413, &Value::from("image_too_large")),
        "{body}"
    );
    assert!(
        body["error"]["message"].as_str().unwrap().contains("8192"),
        "{body}"
    );
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "refused from the header, not decoded"
    );

    // Every candidate kept, each with an RLE mask: over the mask budget, refused with 422.
    let img = read(&fixture("synth_fv_1280x966.jpg"));
    let all = "score_threshold=0&iou_threshold=1&max_detections=10000";
    let r = c.post(format!("{base}?{all}&masks=rle")).body(img.clone());
    let (status, body) = json(r.send().await.unwrap()).await;
    assert_eq!(
        (status, &body["error"]["code"]),
        (422, &Value::from("response_too_large")),
        "{body}"
    );
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("over the limit of 20000"),
        "{body}"
    );
    // The same detections as polygons are cheap and served; default options with RLE too.
    let (status, body) = json(
        c.post(format!("{base}?{all}&masks=polygon"))
            .body(img.clone())
            .send()
            .await
            .unwrap(),
    )
    .await;
    assert_eq!(status, 200);
    assert!(
        body["detections"].as_array().unwrap().len() > 100,
        "{}",
        body["detections"].as_array().unwrap().len()
    );
    let (status, _) = json(
        c.post(format!("{base}?masks=rle"))
            .body(img)
            .send()
            .await
            .unwrap(),
    )
    .await;
    assert_eq!(status, 200);
    srv.shutdown().await;
}

/// Whether the server closes `s` within `within` (EOF or reset), reading whatever it sends.
async fn closed_within(s: &mut tokio::net::TcpStream, within: Duration) -> (bool, String) {
    use tokio::io::AsyncReadExt;
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    let end = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(end, s.read(&mut buf)).await {
            Err(_) => return (false, String::from_utf8_lossy(&got).into_owned()),
            Ok(Ok(0)) | Ok(Err(_)) => return (true, String::from_utf8_lossy(&got).into_owned()),
            Ok(Ok(n)) => got.extend_from_slice(&buf[..n]),
        }
    }
}

/// Finding 3: connections that only hold a slot are closed (silent ones, a request head that
/// never ends, a body that never ends, a gRPC connection with no preface), the number open is
/// capped, and normal clients are served throughout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_and_silent_connections_are_closed_and_capped() {
    use tokio::io::AsyncWriteExt;
    use tokio::net::TcpStream;
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |c| {
        c.conn.max_connections = 8;
        c.conn.header_read_timeout = Duration::from_millis(800);
        c.conn.idle_timeout = Duration::from_millis(1500);
        c.conn.body_timeout = Duration::from_millis(1500);
    })
    .await;
    let (http, grpc) = (srv.http, srv.grpc);
    let mut silent = TcpStream::connect(http).await.unwrap();
    let mut head = TcpStream::connect(http).await.unwrap();
    head.write_all(b"POST /v1/models/box/detect HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    let mut body = TcpStream::connect(http).await.unwrap();
    body.write_all(b"POST /v1/models/box/detect HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 1000000\r\n\r\n").await.unwrap();
    let mut grpc_silent = TcpStream::connect(grpc).await.unwrap();
    // The body dribbles in, never idle, never done: the body timeout answers 408.
    let dribble = tokio::spawn(async move {
        for _ in 0..40 {
            if body.write_all(&[0u8; 64]).await.is_err() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        closed_within(&mut body, Duration::from_secs(3)).await
    });
    let t0 = std::time::Instant::now();
    let (closed, _) = closed_within(&mut silent, Duration::from_secs(5)).await;
    assert!(closed, "a connection that sends nothing must be closed");
    let (closed, _) = closed_within(&mut head, Duration::from_secs(5)).await;
    assert!(closed, "a request head that never ends must be closed");
    let (closed, _) = closed_within(&mut grpc_silent, Duration::from_secs(5)).await;
    assert!(
        closed,
        "a gRPC connection that sends nothing must be closed"
    );
    assert!(t0.elapsed() < Duration::from_secs(5));
    let (_, answer) = dribble.await.unwrap();
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(answer.contains("request_timeout"), "{answer}");

    // The cap: 8 open; more are closed at once while those stand.
    let mut held = Vec::new();
    for _ in 0..8 {
        held.push(TcpStream::connect(http).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut extra = TcpStream::connect(http).await.unwrap();
    let (closed, _) = closed_within(&mut extra, Duration::from_millis(500)).await;
    assert!(
        closed,
        "a connection over --max-connections must be closed at once"
    );
    let metrics = srv.service.metrics.render();
    common::assert_metric(&metrics, r#"fisheyedet_connections{protocol="http"} 8"#);
    assert!(!metrics.contains(r#"fisheyedet_connections_refused_total{protocol="http"} 0"#));
    drop(held);
    tokio::time::sleep(Duration::from_millis(200)).await;
    // A normal client is served once the slots are free.
    let c = reqwest::Client::new();
    let good = c.post(format!("http://{http}/v1/models/box/detect"));
    let good = good.body(read(&fixture("white.png")));
    assert_eq!(json(good.send().await.unwrap()).await.0, 200);
    srv.shutdown().await;
}

fn set(seq: u64, images: &[Vec<u8>]) -> fisheyedet::server::grpc::pb::DetectFramesRequest {
    use fisheyedet::server::grpc::pb;
    pb::DetectFramesRequest {
        model: "box".into(),
        frames: images
            .iter()
            .enumerate()
            .map(|(i, b)| pb::Frame {
                camera: format!("C{i}"),
                image: b.clone().into(),
                raw: None,
            })
            .collect(),
        options: None,
        sequence: seq,
        ..Default::default()
    }
}

/// Finding 7: a bad inbound message ends the stream with its error (not OK); each set has a
/// deadline; at shutdown an open stream ends with UNAVAILABLE once its sets are answered.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_end_with_the_error_have_set_deadlines_and_end_at_shutdown() {
    const STALL_W: u32 = 334;
    fault::inject(STALL_W, Fault::Stall(Duration::from_millis(1500)));
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |c| {
        c.sessions_per_model = 1;
        c.stream_set_timeout = Duration::from_millis(500);
        c.shutdown_timeout = Duration::from_secs(20);
    })
    .await;
    let white = read(&fixture("white.png"));
    let mut c = common::grpc_client(srv.grpc).await;

    // A good set, a set of nine frames (refused while being read), a good set never read.
    let nine: Vec<Vec<u8>> = (0..9).map(|_| white.clone()).collect();
    let sets = vec![
        set(1, std::slice::from_ref(&white)),
        set(2, &nine),
        set(3, std::slice::from_ref(&white)),
    ];
    let mut out = c
        .stream_frames(futures::stream::iter(sets))
        .await
        .unwrap()
        .into_inner();
    let first = out.message().await.unwrap().unwrap();
    assert_eq!((first.sequence, first.error.is_none()), (1, true));
    let e = out.message().await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("at most 8 frames"), "{e:?}");

    // A set that takes longer than its deadline is answered deadline_exceeded; the stream goes on.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut out = c
        .stream_frames(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    tx.send(set(10, &[png(STALL_W, 40)])).await.unwrap();
    let r = out.message().await.unwrap().unwrap();
    assert_eq!(
        r.error.map(|e| e.code),
        Some("deadline_exceeded".to_string())
    );
    // Wait out the stalled batch, then a normal set.
    tokio::time::sleep(Duration::from_millis(1200)).await;
    tx.send(set(11, std::slice::from_ref(&white)))
        .await
        .unwrap();
    let r = out.message().await.unwrap().unwrap();
    assert_eq!((r.sequence, r.error), (11, None));

    // Shutdown with the stream still open (the client has not closed its side).
    let t0 = std::time::Instant::now();
    let stopping = tokio::spawn(srv.shutdown());
    let e = out.message().await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "the stream must end at shutdown, not at its timeout"
    );
    drop(tx);
    stopping.await.unwrap();
    assert!(t0.elapsed() < Duration::from_secs(10));
}

/// Finding 8: a graph whose tensors at --max-batch would not fit the memory budget fails
/// alone, before warm-up, with the estimate; the other graph serves.
/// Finding 9: public failure reasons carry no paths or ONNX Runtime text; request ids are
/// kept only when short and plain, else replaced, over HTTP and gRPC.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_graphs_fail_alone_and_public_text_is_clean() {
    let (srv, dir) = serve_fixtures(
        &["box.onnx", "bad_huge_input.onnx", "bad_not_onnx.onnx"],
        |c| {
            c.model_memory_mb = 256;
        },
    )
    .await;
    let folder = dir.path().display().to_string();
    let base = format!("http://{}", srv.http);
    let c = reqwest::Client::new();
    let (_, list) = json(c.get(format!("{base}/v1/models")).send().await.unwrap()).await;
    let text = list.to_string();
    assert!(!text.contains(&folder), "a path leaked: {text}");
    let reason = |name: &str| {
        list["models"]
            .as_array()
            .unwrap()
            .iter()
            .find(|m| m["name"] == name)
            .unwrap()["reason"]
            .as_str()
            .unwrap_or_default()
            .to_string()
    };
    let huge = reason("bad_huge_input");
    assert!(huge.contains("4096x2048") && huge.contains("MiB"), "{huge}");
    assert_eq!(reason("bad_not_onnx"), "ONNX Runtime could not load it");
    let (status, ready) = json(c.get(format!("{base}/health/ready")).send().await.unwrap()).await;
    assert_eq!(status, 200, "{ready}");
    assert!(!ready.to_string().contains(&folder));
    let r = c
        .post(format!("{base}/v1/models/box/detect"))
        .body(read(&fixture("white.png")));
    assert_eq!(r.send().await.unwrap().status(), 200);

    // Request ids: plain ones echoed, others replaced by a fresh one.
    for (sent, kept) in [
        ("car-17.frame_9", true),
        ("x\" level=ERROR msg=\"forged", false),
    ] {
        let r = c
            .get(format!("{base}/v1/models"))
            .header("x-request-id", sent)
            .send()
            .await
            .unwrap();
        let got = r.headers()["x-request-id"].to_str().unwrap().to_string();
        assert_eq!(got == sent, kept, "{sent:?} → {got:?}");
        assert!(!got.is_empty());
    }
    let mut g = common::grpc_client(srv.grpc).await;
    for (sent, kept) in [("car-17", true), ("two words", false)] {
        let mut req = tonic::Request::new(fisheyedet::server::grpc::pb::ListModelsRequest {});
        req.metadata_mut()
            .insert("x-request-id", sent.parse().unwrap());
        let r = g.list_models(req).await.unwrap();
        let got = r
            .metadata()
            .get("x-request-id")
            .unwrap()
            .to_str()
            .unwrap()
            .to_string();
        assert_eq!(got == sent, kept, "{sent:?} → {got:?}");
        let text = format!("{:?}", r.into_inner());
        assert!(!text.contains(&folder), "{text}");
    }
    let r = g
        .list_models(fisheyedet::server::grpc::pb::ListModelsRequest {})
        .await
        .unwrap();
    assert!(
        r.metadata().get("x-request-id").is_some(),
        "gRPC responses carry a request id"
    );
    srv.shutdown().await;
}

/// Finding 1 over gRPC: a long made-up model name adds no metric series and is echoed only in
/// part in grpc-message.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_model_names_add_no_metric_series_and_are_echoed_only_in_part() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |_| {}).await;
    let mut g = common::grpc_client(srv.grpc).await;
    for i in 0..5 {
        let req = fisheyedet::server::grpc::pb::DetectRequest {
            model: format!("m{i}{}", "y".repeat(2000)),
            image: read(&fixture("white.png")).into(),
            raw: None,
            options: None,
        };
        let e = g.detect(req).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::NotFound);
        assert!(
            e.message().len() < 200,
            "{} bytes echoed",
            e.message().len()
        );
    }
    common::assert_unknown_names_counted(
        &srv,
        "yyyyyyyy",
        r#"fisheyedet_requests_total{endpoint="grpc_detect",model="_unknown",status="NotFound"} 5"#,
    );
    srv.shutdown().await;
}

/// A JPEG of thousands of scans (a progressive file's last scan repeated: libjpeg decodes it
/// with a warning, one pass over every block per scan, seconds of CPU inside the body limit)
/// is refused from its markers with 422, and an ordinary progressive JPEG is served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jpegs_of_thousands_of_scans_are_refused_before_decoding() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |c| c.max_body_bytes = 16 << 20).await;
    let base = format!("http://{}/v1/models/polygon/detect", srv.http);
    let c = reqwest::Client::new();
    let jpeg = read(&fixture("progressive_160x121.jpg"));
    let (status, body) = json(c.post(&base).body(jpeg.clone()).send().await.unwrap()).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(
        (&body["width"], &body["height"]),
        (&Value::from(160), &Value::from(121))
    );
    // Its last scan (start-of-scan marker up to the end-of-image marker) 5000 times.
    let sos = jpeg.windows(2).rposition(|w| w == [0xFF, 0xDA]).unwrap();
    let eoi = jpeg.len() - 2;
    assert_eq!(&jpeg[eoi..], &[0xFF, 0xD9]);
    let mut many = jpeg[..eoi].to_vec();
    for _ in 0..5000 {
        many.extend_from_slice(&jpeg[sos..eoi]);
    }
    many.extend_from_slice(&jpeg[eoi..]);
    let (status, body) = json(c.post(&base).body(many).send().await.unwrap()).await;
    assert_eq!(
        (status, &body["error"]["code"]),
        (422, &Value::from("invalid_image")),
        "{body}"
    );
    let msg = body["error"]["message"].as_str().unwrap();
    assert!(msg.contains("5010 scans; at most 100"), "{msg}");
    srv.shutdown().await;
}
