//! Issue 15: the Open Inference Protocol (KServe v2) over REST and gRPC, driven by Triton's own
//! Python clients (tritonclient.http and tritonclient.grpc, in the test venv) against the real
//! server: readiness and metadata, four JPEGs as one IMAGE tensor whose DETECTIONS equal
//! `/v1`'s answer for the same frames, an FP32 tensor whose raw heads equal Python
//! onnxruntime's, and bad requests answered with the protocol's error and `/v1`'s codes.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::{fixture, read, run_python, serve_fixtures};
use fisheyedet::server::config::TileDefaults;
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
        assert!(
            r["masks"].as_u64().unwrap() > 0,
            "{proto}: MASKS came back empty"
        );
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

/// Hostile v2 requests: every size in them is checked before it is used, and each gets the
/// protocol's error body with `/v1`'s status code; the server then answers a good request.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_v2_requests_get_the_protocols_error_and_nothing_is_allocated_for_them() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |_| {}).await;
    let url = format!("http://{}/v2/models/polygon/infer", srv.http);
    let c = reqwest::Client::new();
    let png = read(&fixture("white.png"));
    let element = |b: &[u8]| {
        let mut v = (b.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(b);
        v
    };
    let binary = |head: Value, tail: &[u8]| {
        let mut body = serde_json::to_vec(&head).unwrap();
        let len = body.len();
        body.extend_from_slice(tail);
        (len, body)
    };
    let image = |shape: Value, size: usize| {
        serde_json::json!({"inputs": [{"name": "IMAGE", "datatype": "BYTES", "shape": shape,
            "parameters": {"binary_data_size": size}}]})
    };
    let one = element(&png);
    let nine: Vec<u8> = (0..9).flat_map(|_| element(&png)).collect();
    let cases: Vec<(&str, usize, Vec<u8>, u16, &str)> = vec![
        {
            let (len, body) = binary(image(serde_json::json!([1]), one.len()), &one);
            (
                "header length past the body",
                len + 10_000,
                body,
                400,
                "within the body",
            )
        },
        {
            let (len, body) = binary(image(serde_json::json!([1]), 1 << 30), &one);
            (
                "binary size past the body",
                len,
                body,
                400,
                "left in the body",
            )
        },
        {
            let (len, body) = binary(
                image(serde_json::json!([4611686018427387904i64, 4]), one.len()),
                &one,
            );
            ("a shape that overflows", len, body, 400, "not a valid size")
        },
        {
            let mut bad = one.clone();
            bad[..4].copy_from_slice(&u32::MAX.to_le_bytes());
            let (len, body) = binary(image(serde_json::json!([1]), bad.len()), &bad);
            (
                "an element length past its tensor",
                len,
                body,
                400,
                "do not fit",
            )
        },
        {
            let (len, body) = binary(image(serde_json::json!([9]), nine.len()), &nine);
            ("nine frames", len, body, 400, "1 to 8")
        },
        {
            let mut head = image(serde_json::json!([1]), one.len());
            head["parameters"] = serde_json::json!({"colour": "blue"});
            let (len, body) = binary(head, &one);
            ("an unknown parameter", len, body, 400, "unknown parameter")
        },
        {
            let junk = element(b"not an image");
            let (len, body) = binary(image(serde_json::json!([1]), junk.len()), &junk);
            (
                "bytes that are not an image",
                len,
                body,
                422,
                "not a JPEG or PNG",
            )
        },
    ];
    for (what, len, body, status, needle) in cases {
        let r = c
            .post(&url)
            .header("inference-header-content-length", len.to_string())
            .body(body)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), status, "{what}");
        let e: Value = r.json().await.unwrap();
        let msg = e["error"].as_str().unwrap_or_else(|| panic!("{what}: {e}"));
        assert!(msg.contains(needle), "{what}: {msg}");
    }
    // A gRPC ModelInferRequest whose one input holds 400 000 empty BYTES contents: counted
    // on the wire (inputs → contents → bytes_contents) and refused before it is decoded.
    let mut contents = Vec::new();
    for _ in 0..400_000 {
        contents.extend_from_slice(&[0x42, 0x00]); // bytes_contents = 8, empty
    }
    let mut input = vec![0x0a, 0x05];
    input.extend_from_slice(b"IMAGE");
    input.push(0x2a); // contents = 5
    prost::encoding::encode_varint(contents.len() as u64, &mut input);
    input.extend_from_slice(&contents);
    let mut msg = vec![0x0a, 0x07];
    msg.extend_from_slice(b"polygon");
    msg.push(0x2a); // inputs = 5
    prost::encoding::encode_varint(input.len() as u64, &mut msg);
    msg.extend_from_slice(&input);
    let grpc = srv.grpc.to_string();
    let (code, message) =
        common::raw_grpc(&grpc, "inference.GRPCInferenceService/ModelInfer", &msg).await;
    assert_eq!(code, "3", "{message}");
    assert!(message.contains("at most 8 BYTES contents"), "{message}");
    // JSON tensors both ways (no binary extension): the plain-tensor path.
    let x: Vec<f32> = (0..2 * 3 * 64 * 96)
        .map(|i| (i % 17) as f32 / 17.0)
        .collect();
    let req = serde_json::json!({"id": "j1", "inputs": [{"name": "images", "datatype": "FP32",
        "shape": [2, 3, 64, 96], "data": x}], "outputs": [{"name": "head_s8"}]});
    let r = common::send_json(c.post(&url).json(&req)).await;
    assert_eq!(r["id"], "j1", "{r}");
    let out = &r["outputs"][0];
    assert_eq!(out["name"], "head_s8");
    let shape: Vec<u64> = out["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(shape[0], 2);
    assert_eq!(
        out["data"].as_array().unwrap().len() as u64,
        shape.iter().product::<u64>()
    );
    // Version routes: the serving version (its graph's sha256 prefix) is the one; others
    // do not exist.
    let base = format!("http://{}/v2/models/polygon", srv.http);
    let meta = common::send_json(c.get(base.clone())).await;
    let version = meta["versions"][0].as_str().unwrap().to_string();
    assert_eq!(version.len(), 12, "{meta}");
    let ok = c
        .get(format!("{base}/versions/{version}/ready"))
        .send()
        .await
        .unwrap();
    assert_eq!(ok.status(), 200);
    let missing = c.get(format!("{base}/versions/1")).send().await.unwrap();
    assert_eq!(missing.status(), 404);
    // Still serving, and the server metadata says what it is.
    let meta = common::send_json(c.get(format!("http://{}/v2", srv.http))).await;
    assert_eq!(meta["name"], "fisheyedet");
    let (len, body) = binary(image(serde_json::json!([1]), one.len()), &one);
    let r = c
        .post(&url)
        .header("inference-header-content-length", len.to_string())
        .body(body);
    assert_eq!(r.send().await.unwrap().status(), 200);
    srv.shutdown().await;
}

/// The `tiles` request parameter on the frame-set path, and a server's `--tiles` default under
/// it: DETECTIONS equal the library's tiled answer; `"none"` the untiled one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_tiles_parameter_and_the_servers_default_tile_v2_frames() {
    let png = read(&fixture("white.png"));
    let tiled = common::as_served(&common::library_tiled("polygon.onnx", "white.png", "2x3"));
    let untiled = common::as_served(&common::library_detections("polygon.onnx", "white.png"));
    assert_ne!(tiled, untiled, "tiles change the answer on this frame");
    let infer = |url: String, params: Value| {
        let png = png.clone();
        async move {
            let mut element = (png.len() as u32).to_le_bytes().to_vec();
            element.extend_from_slice(&png);
            let head = serde_json::json!({"parameters": params, "inputs": [{"name": "IMAGE",
                "datatype": "BYTES", "shape": [1], "parameters": {"binary_data_size": element.len()}}]});
            let mut body = serde_json::to_vec(&head).unwrap();
            let len = body.len();
            body.extend_from_slice(&element);
            let r = reqwest::Client::new()
                .post(url)
                .header("inference-header-content-length", len.to_string())
                .body(body)
                .send()
                .await
                .unwrap();
            let status = r.status().as_u16();
            let v: Value = r.json().await.unwrap();
            if status != 200 {
                return (status, v);
            }
            let text = v["outputs"][0]["data"][0].as_str().unwrap().to_string();
            let camera: Value = serde_json::from_str(&text).unwrap();
            (status, camera["detections"].clone())
        }
    };
    // No default, one for every model, and one for this model by name.
    for default in [None, Some("2x3"), Some("box=none,polygon=2x3")] {
        let (srv, _dir) = serve_fixtures(&["polygon.onnx"], |c| {
            c.tiles = TileDefaults::parse(default.unwrap_or("")).unwrap();
        })
        .await;
        let url = format!("http://{}/v2/models/polygon/infer", srv.http);
        let bare = if default.is_some() { &tiled } else { &untiled };
        for (params, want) in [
            (serde_json::json!({}), bare),
            (serde_json::json!({"tiles": "2x3"}), &tiled),
            (serde_json::json!({"tiles": "none"}), &untiled),
        ] {
            let (status, got) = infer(url.clone(), params.clone()).await;
            assert_eq!((status, &got), (200, want), "{default:?} {params}");
        }
        for (params, needle) in [
            (serde_json::json!({"tiles": 2}), "must be a string"),
            (serde_json::json!({"tiles": "5x1"}), "each in 1..=4"),
        ] {
            let (status, e) = infer(url.clone(), params.clone()).await;
            assert_eq!(status, 400, "{params}: {e}");
            assert!(
                e["error"].as_str().unwrap().contains(needle),
                "{params}: {e}"
            );
        }
        srv.shutdown().await;
    }
}
