//! Issue 15: the Open Inference Protocol (KServe v2) over REST and gRPC, driven by Triton's own
//! Python clients (tritonclient.http and tritonclient.grpc, in the test venv) against the real
//! server: readiness and metadata, four JPEGs as one IMAGE tensor whose DETECTIONS equal
//! `/v1`'s answer for the same frames, an FP32 tensor whose raw heads equal Python
//! onnxruntime's, and bad requests answered with the protocol's error and `/v1`'s codes.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::{fixture, read, run_python, serve_fixtures};
use reqwest::multipart::{Form, Part};
use serde_json::Value;

const CAMERAS: [(&str, &str); 4] = [
    ("FV", "synth_fv_1280x966.jpg"),
    ("MVL", "synth_mvl_1280x966.jpg"),
    ("MVR", "synth_mvr_1280x966.jpg"),
    ("RV", "synth_rv_1280x966.jpg"),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tritonclient_http_and_grpc_get_v1s_detections_and_onnxruntimes_heads() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |_| {}).await;
    // /v1's answer for the four frames, the reference.
    let mut form = Form::new();
    for (cam, file) in CAMERAS {
        form = form.part(cam, Part::bytes(read(&fixture(file))).file_name(file));
    }
    let v1: Value = common::send_json(
        reqwest::Client::new()
            .post(format!("http://{}/v1/models/polygon/frames", srv.http))
            .multipart(form),
    )
    .await;
    let (http, grpc) = (srv.http.to_string(), srv.grpc.to_string());
    let out = tokio::task::spawn_blocking(move || {
        let graph = fixture("polygon.onnx");
        let images: Vec<_> = CAMERAS.iter().map(|(_, f)| fixture(f)).collect();
        let (h, g) = (
            std::path::PathBuf::from(http),
            std::path::PathBuf::from(grpc),
        );
        let mut args: Vec<&std::path::Path> = vec![&h, &g, &graph];
        args.extend(images.iter().map(|p| p.as_path()));
        run_python("tritonclient_v2.py", &args)
    })
    .await
    .unwrap();
    let out: Value = serde_json::from_str(&out).unwrap();
    eprintln!(
        "heads max |diff| http {} grpc {}; grpc errors {}",
        out["http"]["heads_max_abs_diff"], out["grpc"]["heads_max_abs_diff"], out["grpc"]["errors"]
    );
    for proto in ["http", "grpc"] {
        let r = &out[proto];
        assert_eq!(
            r["detections"], v1["cameras"],
            "{proto}: DETECTIONS differ from /v1's"
        );
        assert!(
            !v1["cameras"][0]["detections"]
                .as_array()
                .unwrap()
                .is_empty(),
            "the frames have detections to compare"
        );
        assert!(r["heads_max_abs_diff"].as_f64().unwrap() <= 1e-5, "{r}");
        assert_eq!(r["heads"].as_array().unwrap().len(), 3);
        let e = &r["errors"];
        assert_ne!(e["unknown_model"], "no error", "{proto}: {e}");
        assert!(
            e["unknown_model"]["message"]
                .as_str()
                .unwrap()
                .contains("no model named"),
            "{proto}: {e}"
        );
        assert!(
            e["bad_image"]["message"]
                .as_str()
                .unwrap()
                .contains("not a JPEG or PNG"),
            "{proto}: {e}"
        );
    }
    assert_eq!(out["http"]["errors"]["unknown_model"]["status"], "404");
    assert_eq!(out["http"]["errors"]["bad_image"]["status"], "422");
    assert_eq!(
        out["grpc"]["errors"]["unknown_model"]["status"],
        "StatusCode.NOT_FOUND"
    );
    assert_eq!(
        out["grpc"]["errors"]["bad_image"]["status"],
        "StatusCode.INVALID_ARGUMENT"
    );
    srv.shutdown().await;
}
