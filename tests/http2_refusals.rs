//! Issue 28, item 1: every early refusal reaches real HTTP/2 clients (curl and httpx, over
//! TLS with ALPN h2 and over h2c with prior knowledge), small and large bodies, with the same
//! JSON error as over HTTP/1.1. Before the refused body was drained, curl printed `000`
//! ("stream 1 closed") and httpx raised `LocalProtocolError` for these.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::process::Command;

use common::process::Server;
use serde_json::{Value, json};

const KEY: &str = "h2-refusal-test-key-0123456789";
const SMALL: u64 = 200_000;
const LARGE: u64 = 7_000_000;

fn case(name: &str, path: &str, bytes: u64, headers: Value, status: u16, code: &str) -> Value {
    json!({"name": name, "path": path, "bytes": bytes, "headers": headers,
           "status": status, "code": code})
}

fn run(mode: &str, base: &str, cases: &[Value], ca: Option<&std::path::Path>) {
    let mut cmd = Command::new(common::python());
    cmd.arg(common::root().join("tests/crosscheck/h2_refusals.py"))
        .args([mode, base, &Value::from(cases.to_vec()).to_string()]);
    if let Some(ca) = ca {
        cmd.env("CA_FILE", ca);
    }
    let out = cmd.output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Every case answered by all three clients.
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("ok ")).count(),
        3 * cases.len()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn early_refusals_reach_curl_and_httpx_over_tls_h2() {
    let dir = tempfile::tempdir().unwrap();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    let made = Command::new("openssl")
        .args([
            "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
        ])
        .args(["-subj", "/CN=localhost"])
        .args(["-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"])
        .arg("-keyout")
        .arg(&key)
        .arg("-out")
        .arg(&cert)
        .output()
        .unwrap();
    assert!(made.status.success(), "{made:?}");
    let keys = dir.path().join("keys");
    std::fs::write(&keys, format!("{KEY}\n")).unwrap();
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let srv = Server::start(
        &["polygon.onnx"],
        &[
            "--tls-cert",
            &s(&cert),
            "--tls-key",
            &s(&key),
            "--api-keys-file",
            &s(&keys),
            "--max-body-bytes",
            "1000000",
            "--max-inflight-body-bytes",
            "1000000",
        ],
    );
    let base = format!("https://{}", srv.http);
    let with_key = json!({"authorization": format!("Bearer {KEY}")});
    let evil = json!({"authorization": format!("Bearer {KEY}"), "origin": "http://evil.example"});
    let detect = "/v1/models/polygon/detect";
    let cases = [
        case("no key", detect, SMALL, json!({}), 401, "unauthenticated"),
        case("no key", detect, LARGE, json!({}), 401, "unauthenticated"),
        case(
            "wrong key",
            detect,
            LARGE,
            json!({"authorization": "Bearer nope-nope-nope-nope"}),
            401,
            "unauthenticated",
        ),
        case("origin", detect, LARGE, evil, 403, "origin_not_allowed"),
        case(
            "too large",
            detect,
            LARGE,
            with_key.clone(),
            413,
            "payload_too_large",
        ),
        case(
            "bad query",
            &format!("{detect}?score_threshold=7"),
            SMALL,
            with_key.clone(),
            400,
            "invalid_parameter",
        ),
        case("no route", "/v1/nothing", LARGE, with_key, 404, "not_found"),
    ];
    run("tls", &base, &cases, Some(&cert));
    assert!(!srv.panicked());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn early_refusals_reach_curl_and_httpx_over_h2c() {
    // bad_not_onnx.onnx fails to load: its calls are 503 model_not_ready. One body in flight
    // (a chunked one counts as --max-body-bytes) fills the budget: the next is 429.
    // (Python's h2 takes time quadratic in the body's size: 40 MB took it over 5 s here, the
    // drain's time budget, so the limit is lowered instead of sending more.)
    // Not a whole number of KiB: such a budget once admitted no body without a Content-Length.
    let max = "8000000";
    let srv = Server::start(
        &["polygon.onnx", "bad_not_onnx.onnx"],
        &["--max-body-bytes", max, "--max-inflight-body-bytes", max],
    );
    srv.wait_ready().await;
    let base = format!("http://{}", srv.http);
    let mut busy = case(
        "budget spent",
        "/v1/models/polygon/detect",
        LARGE,
        json!({}),
        429,
        "queue_full",
    );
    busy["stall"] = json!(true);
    let cases = [
        case(
            "no route",
            "/v1/nothing",
            LARGE,
            json!({}),
            404,
            "not_found",
        ),
        case(
            "no model",
            "/v1/models/nope/detect",
            SMALL,
            json!({}),
            404,
            "model_not_found",
        ),
        case(
            "no model",
            "/v1/models/nope/detect",
            LARGE,
            json!({}),
            404,
            "model_not_found",
        ),
        case(
            "not ready",
            "/v1/models/bad_not_onnx/detect",
            LARGE,
            json!({}),
            503,
            "model_not_ready",
        ),
        case(
            "too large",
            "/v1/models/polygon/detect",
            12_000_000,
            json!({}),
            413,
            "payload_too_large",
        ),
        case(
            "origin",
            "/v1/models/polygon/frames",
            SMALL,
            json!({"origin": "http://evil.example"}),
            403,
            "origin_not_allowed",
        ),
        busy,
    ];
    run("h2c", &base, &cases, None);
    // The server is still well: a real frame after the refusals.
    let r = reqwest::Client::new()
        .post(format!("{base}/v1/models/polygon/detect"))
        .header("content-type", "image/jpeg")
        .body(common::synth_frame("FV"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert!(!srv.panicked());
}
