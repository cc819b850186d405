//! Issue 12, against the real binary in its own process (so its memory can be measured from
//! /proc): attacks that cost memory must be refused before the memory is spent.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use common::process::Server;
use common::{fixture, read};
use fisheyedet::server::grpc::pb;

/// Finding 2: 15 M empty frames in one 30 MB `DetectFrames` are counted on the wire and
/// refused before any is decoded; the server's peak memory barely moves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grpc_frame_flood_is_refused_before_it_is_decoded() {
    let srv = Server::start(&["box.onnx"], &[]);
    srv.wait_ready().await;
    let before = srv.peak_rss_mb();
    let mut msg = vec![0x0a, 0x03, b'b', b'o', b'x'];
    for _ in 0..15_000_000 {
        msg.extend_from_slice(&[0x12, 0x00]);
    }
    let (code, message) =
        common::raw_grpc(&srv.grpc, "fisheyedet.v1.Detector/DetectFrames", &msg).await;
    drop(msg);
    let grown = srv.peak_rss_mb() - before;
    eprintln!("peak RSS {before:.0} MB before, +{grown:.0} MB after the flood");
    assert_eq!(code, "3", "INVALID_ARGUMENT expected: {message}");
    assert!(message.contains("at most 8 frames"), "{message}");
    // The 30 MB message itself is buffered (and may be copied once while it arrives).
    assert!(
        grown < 150.0,
        "peak RSS grew by {grown:.0} MB for one refused message"
    );

    // The server still serves a normal frame set.
    let mut client = common::grpc_client(&srv.grpc).await;
    let r = client
        .detect_frames(pb::DetectFramesRequest {
            model: "box".into(),
            frames: vec![pb::Frame {
                camera: "FV".into(),
                image: read(&fixture("white.png")).into(),
                raw: None,
            }],
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.cameras.len(), 1);
    assert!(!srv.panicked());
}

fn png(w: u32, h: u32) -> Vec<u8> {
    common::encode_png(image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, 9])
    }))
}

fn gray_png(w: u32, h: u32) -> Vec<u8> {
    common::encode_png(image::GrayImage::from_pixel(w, h, image::Luma([128])))
}

/// The attacks of issue 12 together, against the real binary with its default limits, while
/// one honest car posts four-camera frame sets: every honest set must be answered, the peak
/// memory must stay bounded, nothing may panic, and the server must stay ready.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn attacks_together_leave_normal_traffic_served_and_memory_bounded() {
    use tokio::io::AsyncWriteExt;
    let srv = Server::start(&["polygon.onnx"], &["--max-body-bytes", "33554432"]);
    srv.wait_ready().await;
    let base = format!("http://{}", srv.http);
    let rss_ready = srv.peak_rss_mb();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));

    // The honest car: sets of four real camera JPEGs, one after the other.
    let honest = tokio::spawn({
        let (base, stop) = (base.clone(), stop.clone());
        async move {
            let c = reqwest::Client::new();
            let cams = ["fv", "mvl", "mvr", "rv"]
                .map(|c| read(&fixture(&format!("synth_{c}_1280x966.jpg"))));
            let (mut ms, mut failed) = (Vec::new(), Vec::new());
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let mut form = reqwest::multipart::Form::new();
                for (name, b) in ["FV", "MVL", "MVR", "RV"].iter().zip(&cams) {
                    form = form.part(
                        *name,
                        reqwest::multipart::Part::bytes(b.clone()).file_name("x.jpg"),
                    );
                }
                let t0 = Instant::now();
                let r = c
                    .post(format!("{base}/v1/models/polygon/frames"))
                    .multipart(form)
                    .send()
                    .await;
                ms.push(t0.elapsed().as_secs_f64() * 1000.0);
                match r {
                    Ok(r) if r.status() == 200 => {}
                    Ok(r) => failed.push(format!(
                        "{} {}",
                        r.status(),
                        r.text().await.unwrap_or_default()
                    )),
                    Err(e) => failed.push(e.to_string()),
                }
            }
            (ms, failed)
        }
    });
    let mut attacks = Vec::new();
    // 1. gRPC frame floods (finding 2).
    attacks.push(tokio::spawn({
        let grpc = srv.grpc.clone();
        async move {
            let mut msg = vec![0x0a, 0x07, b'p', b'o', b'l', b'y', b'g', b'o', b'n'];
            msg.extend(std::iter::repeat_n([0x12u8, 0x00], 12_000_000).flatten());
            for _ in 0..3 {
                let (code, _) =
                    common::raw_grpc(&grpc, "fisheyedet.v1.Detector/DetectFrames", &msg).await;
                assert_eq!(code, "3");
            }
            "3 gRPC floods of 12 M frames"
        }
    }));
    // 2. Slow connections: 300 heads with a 30 MB body announced and 1 KB sent (finding 3).
    attacks.push(tokio::spawn({
        let http = srv.http.clone();
        async move {
            let mut held = Vec::new();
            for _ in 0..300 {
                let Ok(mut s) = tokio::net::TcpStream::connect(&http).await else { continue };
                let head = "POST /v1/models/polygon/detect HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 30000000\r\n\r\n";
                let _ = s.write_all(head.as_bytes()).await;
                let _ = s.write_all(&[0u8; 1024]).await;
                held.push(s);
            }
            tokio::time::sleep(Duration::from_secs(8)).await;
            drop(held);
            "300 slow bodies held 8 s"
        }
    }));
    // 3. Send-and-abort decodes of a 12 Mpx PNG (finding 6), extreme sides and unbounded
    // masks (finding 4), and 2 KB model names (finding 1).
    attacks.push(tokio::spawn({
        let base = base.clone();
        async move {
            let c = reqwest::Client::new();
            let big = png(4000, 3000);
            for _ in 0..12 {
                let send = tokio::spawn({
                    let (c, url, big) = (c.clone(), format!("{base}/v1/models/polygon/detect"), big.clone());
                    async move { c.post(url).body(big).send().await }
                });
                tokio::time::sleep(Duration::from_millis(30)).await;
                send.abort();
            }
            let long = gray_png(400_000, 16);
            for _ in 0..5 {
                let r = c.post(format!("{base}/v1/models/polygon/detect")).body(long.clone()).send().await.unwrap();
                assert_eq!(r.status(), 413);
            }
            let img = read(&fixture("synth_fv_1280x966.jpg"));
            for _ in 0..10 {
                let url = format!("{base}/v1/models/polygon/detect?score_threshold=0&iou_threshold=1&max_detections=10000&masks=rle");
                let r = c.post(url).body(img.clone()).send().await.unwrap();
                assert!(r.status() == 200 || r.status() == 422, "{}", r.status());
            }
            for i in 0..500 {
                let name = format!("m{i}{}", "x".repeat(2000));
                let r = c.get(format!("{base}/v1/models/{name}")).send().await.unwrap();
                assert_eq!(r.status(), 404);
            }
            "12 aborted 12 Mpx decodes, 5 extreme sides, 10 all-candidate RLE, 500 long names"
        }
    }));
    let mut done = Vec::new();
    for a in attacks {
        done.push(a.await.unwrap());
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (mut ms, failed) = honest.await.unwrap();
    ms.sort_by(f64::total_cmp);
    let p = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    let peak = srv.peak_rss_mb();
    eprintln!(
        "abuse: {done:?}\n  honest sets {} (failed {}), p50 {:.0} ms, p99 {:.0} ms; peak RSS {:.0} MB (ready at {:.0} MB)",
        ms.len(),
        failed.len(),
        p(0.5),
        p(0.99),
        peak,
        rss_ready
    );
    assert!(failed.is_empty(), "honest sets failed: {failed:?}");
    assert!(
        ms.len() >= 5,
        "only {} honest sets in the whole run",
        ms.len()
    );
    assert!(peak < 512.0, "peak RSS {peak:.0} MB");
    let r = reqwest::get(format!("{base}/health/ready")).await.unwrap();
    assert_eq!(r.status(), 200);
    let metrics = common::get_text(format!("{base}/metrics")).await;
    assert!(
        metrics.len() < 200_000,
        "/metrics is {} bytes",
        metrics.len()
    );
    assert!(!srv.panicked(), "the server log has a panic");
}
