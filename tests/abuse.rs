//! Issue 12, against the real binary in its own process (so its memory can be measured from
//! /proc): attacks that cost memory must be refused before the memory is spent.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{fixture, read};
use fisheyedet::server::grpc::pb;
use serde_json::Value;

/// `fisheyedet serve` on loopback with copies of fixture graphs; its log lines are kept.
struct Server {
    child: Child,
    http: String,
    grpc: String,
    log: Arc<Mutex<Vec<String>>>,
    _dir: tempfile::TempDir,
}

impl Server {
    fn start(graphs: &[&str], args: &[&str]) -> Server {
        let dir = tempfile::tempdir().unwrap();
        for g in graphs {
            std::fs::copy(fixture(g), dir.path().join(g)).unwrap();
        }
        let mut child = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
            .args(["serve", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0"])
            .args(["--log-format", "json", "--sessions-per-model", "1"])
            .args(args)
            .arg("--models")
            .arg(dir.path())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let (http, grpc) = loop {
            let line = lines
                .next()
                .expect("serve exited before listening")
                .unwrap();
            let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
            if v["fields"]["message"] == "listening" {
                let f = &v["fields"];
                break (
                    f["http"].as_str().unwrap().to_string(),
                    f["grpc"].as_str().unwrap().to_string(),
                );
            }
        };
        let log = Arc::new(Mutex::new(Vec::new()));
        let keep = log.clone();
        std::thread::spawn(move || {
            for l in lines.map_while(Result::ok) {
                keep.lock().unwrap().push(l);
            }
        });
        Server {
            child,
            http,
            grpc,
            log,
            _dir: dir,
        }
    }

    async fn wait_ready(&self) {
        let t0 = Instant::now();
        loop {
            let r = reqwest::get(format!("http://{}/health/ready", self.http)).await;
            if r.is_ok_and(|r| r.status() == 200) {
                return;
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "never ready");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Peak resident memory so far (VmHWM), in MB.
    fn peak_rss_mb(&self) -> f64 {
        status_kb(self.child.id(), "VmHWM:") / 1024.0
    }

    fn panicked(&self) -> bool {
        self.log
            .lock()
            .unwrap()
            .iter()
            .any(|l| l.contains("panicked"))
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn status_kb(pid: u32, key: &str) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = s.lines().find(|l| l.starts_with(key)).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// One unary gRPC call with a hand-made message body, over plain HTTP/2; returns grpc-status.
async fn raw_grpc(addr: &str, method: &str, message: &[u8]) -> (String, String) {
    let c = reqwest::Client::builder()
        .http2_prior_knowledge()
        .build()
        .unwrap();
    let mut body = Vec::with_capacity(message.len() + 5);
    body.push(0);
    body.extend_from_slice(&(message.len() as u32).to_be_bytes());
    body.extend_from_slice(message);
    let r = c
        .post(format!("http://{addr}/{method}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(body)
        .send()
        .await
        .unwrap();
    // An error before any response message comes as headers only ("trailers-only").
    let h = |k: &str| {
        r.headers()
            .get(k)
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default()
    };
    (h("grpc-status"), percent_decode(&h("grpc-message")))
}

/// grpc-message is percent-encoded (gRPC over HTTP/2 spec).
fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let (mut out, mut i) = (Vec::new(), 0);
    while i < b.len() {
        let hex = b
            .get(i + 1..i + 3)
            .and_then(|h| std::str::from_utf8(h).ok());
        match (b[i], hex.and_then(|h| u8::from_str_radix(h, 16).ok())) {
            (b'%', Some(v)) => {
                out.push(v);
                i += 3;
            }
            (c, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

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
    let (code, message) = raw_grpc(&srv.grpc, "fisheyedet.v1.Detector/DetectFrames", &msg).await;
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
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", srv.grpc))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut client = pb::detector_client::DetectorClient::new(channel);
    let r = client
        .detect_frames(pb::DetectFramesRequest {
            model: "box".into(),
            frames: vec![pb::Frame {
                camera: "FV".into(),
                image: read(&fixture("white.png")).into(),
            }],
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.cameras.len(), 1);
    assert!(!srv.panicked());
}
