//! The real server over real gRPC (the generated tonic client): unary calls, the
//! bidirectional frame stream, errors with stable codes, deadlines, and the health service.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::{fixture, read, serve_fixtures};
use fisheyedet::server::config::TileDefaults;
use fisheyedet::server::grpc::pb;
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// (class id, score, bbox) of what the library finds in a fixture image.
fn library(graph: &str, image: &str) -> Vec<(u32, f32, Vec<f64>)> {
    common::library_detections(graph, image)
        .iter()
        .map(|d| (d.class_id as u32, d.score, d.bbox.to_vec()))
        .collect()
}

fn summary(dets: &[pb::Detection]) -> Vec<(u32, f32, Vec<f64>)> {
    dets.iter()
        .map(|d| (d.class_id, d.score, d.bbox.clone()))
        .collect()
}

fn frame(camera: &str, image: &str) -> pb::Frame {
    pb::Frame {
        camera: camera.into(),
        image: read(&fixture(image)).into(),
        raw: None,
    }
}

async fn list_models(
    c: &mut pb::detector_client::DetectorClient<tonic::transport::Channel>,
) -> Vec<pb::Model> {
    c.list_models(pb::ListModelsRequest {})
        .await
        .unwrap()
        .into_inner()
        .models
}

async fn channel(addr: std::net::SocketAddr) -> tonic::transport::Channel {
    tonic::transport::Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unary_calls_return_what_the_library_finds() {
    let (srv, _dir) = serve_fixtures(&["polygon.onnx", "ellipse.onnx"], |_| {}).await;
    let mut c = common::grpc_client(srv.grpc).await;
    let models = list_models(&mut c).await;
    let names: Vec<&str> = models.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["ellipse", "polygon"]);
    assert!(models.iter().all(|m| m.ready));
    assert_eq!(models[1].rays, 12);

    let r = c
        .detect(pb::DetectRequest {
            model: "polygon".into(),
            image: read(&fixture("white.png")).into(),
            options: Some(pb::Options {
                masks: pb::MaskFormat::Rle as i32,
                ..Default::default()
            }),
            raw: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(summary(&r.detections), library("polygon.onnx", "white.png"));
    assert_eq!((r.width, r.height), (192, 96));
    for d in &r.detections {
        assert!(
            matches!(d.shape, Some(pb::detection::Shape::Polygon(ref p)) if p.points.len() == 12)
        );
        assert!(
            matches!(d.mask, Some(pb::detection::Mask::Rle(ref m)) if m.height == 96 && !m.counts.is_empty())
        );
    }

    let r = c
        .detect_frames(pb::DetectFramesRequest {
            model: "ellipse".into(),
            frames: vec![
                frame("FV", "white.png"),
                frame("MVL", "black.png"),
                frame("MVR", "white.jpg"),
                frame("RV", "black.png"),
            ],
            options: None,
            sequence: 7,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.sequence, 7);
    assert_eq!(r.timings.unwrap().batch_size, 4);
    let cams: Vec<&str> = r.cameras.iter().map(|c| c.camera.as_str()).collect();
    assert_eq!(cams, ["FV", "MVL", "MVR", "RV"]);
    assert_eq!(
        summary(&r.cameras[0].detections),
        library("ellipse.onnx", "white.png")
    );
    assert_eq!(
        summary(&r.cameras[1].detections),
        library("ellipse.onnx", "black.png")
    );
    assert!(matches!(
        r.cameras[0].detections[0].shape,
        Some(pb::detection::Shape::Ellipse(_))
    ));
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn errors_carry_grpc_codes_and_the_stable_code() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |_| {}).await;
    let mut c = common::grpc_client(srv.grpc).await;
    let detect = |model: &str, image: &str, masks: i32| pb::DetectRequest {
        model: model.into(),
        image: read(&fixture(image)).into(),
        options: Some(pb::Options {
            masks,
            ..Default::default()
        }),
        raw: None,
    };
    let cases = [
        (
            detect("nope", "white.png", 0),
            Code::NotFound,
            "model_not_found",
        ),
        (
            detect("box", "not_image.txt", 0),
            Code::InvalidArgument,
            "invalid_image",
        ),
        (
            detect("box", "truncated.jpg", 0),
            Code::InvalidArgument,
            "invalid_image",
        ),
        (
            detect("box", "bomb.png", 0),
            Code::ResourceExhausted,
            "image_too_large",
        ),
        (
            detect("box", "white.png", 42),
            Code::InvalidArgument,
            "invalid_parameter",
        ),
    ];
    for (req, code, stable) in cases {
        let e = c.detect(req).await.unwrap_err();
        assert_eq!(e.code(), code, "{e:?}");
        assert_eq!(
            e.metadata().get("fisheyedet-error-code").unwrap(),
            stable,
            "{e:?}"
        );
    }
    let nine = (0..9)
        .map(|i| frame(&format!("C{i}"), "white.png"))
        .collect();
    let e = c
        .detect_frames(pb::DetectFramesRequest {
            model: "box".into(),
            frames: nine,
            options: None,
            sequence: 0,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    // Counted on the wire, before the frames are decoded (src/server/grpc/codec.rs).
    assert!(e.message().contains("at most 8 frames"), "{e:?}");
    // A deadline that cannot be met.
    let mut req = tonic::Request::new(detect("box", "white.png", 0));
    req.set_timeout(std::time::Duration::from_micros(1));
    let e = c.detect(req).await.unwrap_err();
    assert!(
        matches!(e.code(), Code::DeadlineExceeded | Code::Cancelled),
        "{e:?}"
    );
    // Still serving.
    assert!(c.detect(detect("box", "white.png", 0)).await.is_ok());
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_of_frame_sets_comes_back_in_order() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |_| {}).await;
    let mut c = common::grpc_client(srv.grpc).await;
    let white = library("box.onnx", "white.png");
    let black = library("box.onnx", "black.png");
    let sets: Vec<pb::DetectFramesRequest> = (0..20u64)
        .map(|i| {
            // Every 7th set has a broken rear camera; the stream must go on.
            let rv = if i % 7 == 3 {
                "corrupt.png"
            } else if i % 2 == 0 {
                "white.png"
            } else {
                "black.png"
            };
            pb::DetectFramesRequest {
                model: "box".into(),
                frames: vec![
                    frame("FV", "white.png"),
                    frame("MVL", "black.png"),
                    frame("MVR", "white.png"),
                    frame("RV", rv),
                ],
                options: None,
                sequence: 1000 + i,
                ..Default::default()
            }
        })
        .collect();
    let mut out = c
        .stream_frames(futures::stream::iter(sets))
        .await
        .unwrap()
        .into_inner();
    let mut seen = Vec::new();
    while let Some(r) = out.message().await.unwrap() {
        let i = r.sequence - 1000;
        seen.push(r.sequence);
        if i % 7 == 3 {
            let e = r.error.as_ref().unwrap();
            assert_eq!(e.code, "invalid_image");
            assert!(e.message.contains("camera \"RV\""), "{}", e.message);
            assert!(r.cameras.is_empty());
        } else {
            assert!(r.error.is_none(), "{:?}", r.error);
            assert_eq!(summary(&r.cameras[0].detections), white);
            assert_eq!(summary(&r.cameras[1].detections), black);
            assert_eq!(
                summary(&r.cameras[3].detections),
                if i % 2 == 0 {
                    white.clone()
                } else {
                    black.clone()
                }
            );
        }
    }
    assert_eq!(
        seen,
        (1000..1020).collect::<Vec<_>>(),
        "in order, none lost"
    );
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_follows_readiness() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |_| {}).await;
    let mut h = HealthClient::new(channel(srv.grpc).await);
    let check = |service: &str| tonic_health::pb::HealthCheckRequest {
        service: service.into(),
    };
    // The health reporter follows readiness every 50 ms.
    let t0 = std::time::Instant::now();
    loop {
        let s = h
            .check(check("fisheyedet.v1.Detector"))
            .await
            .unwrap()
            .into_inner()
            .status;
        if s == ServingStatus::Serving as i32 {
            break;
        }
        assert!(t0.elapsed().as_secs() < 5, "never SERVING");
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert_eq!(
        h.check(check("")).await.unwrap().into_inner().status,
        ServingStatus::Serving as i32
    );
    srv.shutdown().await;

    // Only a graph that fails to load: never ready, so NOT_SERVING.
    let (srv, _dir) = serve_fixtures(&["bad_channels.onnx"], |_| {}).await;
    let mut h = HealthClient::new(channel(srv.grpc).await);
    tokio::time::sleep(std::time::Duration::from_millis(120)).await;
    assert_eq!(
        h.check(check("")).await.unwrap().into_inner().status,
        ServingStatus::NotServing as i32
    );
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tiled_detection_over_grpc_returns_what_the_library_finds() {
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |_| {}).await;
    let mut c = common::grpc_client(srv.grpc).await;
    let req = |tiles: &str| pb::DetectRequest {
        model: "box".into(),
        image: read(&fixture("white.png")).into(),
        options: Some(pb::Options {
            tiles: Some(tiles.into()),
            ..Default::default()
        }),
        raw: None,
    };
    let r = c.detect(req("2x3")).await.unwrap().into_inner();
    let want: Vec<_> = common::library_tiled("box.onnx", "white.png", "2x3")
        .iter()
        .map(|d| (d.class_id as u32, d.score, d.bbox.to_vec()))
        .collect();
    assert_eq!(summary(&r.detections), want);
    assert_ne!(want, library("box.onnx", "white.png"));
    // Empty, or "none": untiled.
    for untiled in ["", "none"] {
        let r = c.detect(req(untiled)).await.unwrap().into_inner();
        assert_eq!(summary(&r.detections), library("box.onnx", "white.png"));
    }
    for bad in ["0x2", "2x", "4x4"] {
        let e = c.detect(req(bad)).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{bad}: {e:?}");
        assert_eq!(
            e.metadata().get("fisheyedet-error-code").unwrap(),
            "invalid_parameter"
        );
    }
    srv.shutdown().await;
    // A server started with --tiles box=2x1: a request without options, or with empty tiles,
    // is tiled so; "none" is not.
    let (srv, _dir) = serve_fixtures(&["box.onnx"], |c| {
        c.tiles = TileDefaults::parse("box=2x1,other=none").unwrap();
    })
    .await;
    let mut c = common::grpc_client(srv.grpc).await;
    let tiled: Vec<_> = common::library_tiled("box.onnx", "white.png", "2x1")
        .iter()
        .map(|d| (d.class_id as u32, d.score, d.bbox.to_vec()))
        .collect();
    let bare = pb::DetectRequest {
        options: None,
        ..req("")
    };
    for (r, want) in [
        (bare, &tiled),
        (req(""), &tiled),
        (req("none"), &library("box.onnx", "white.png")),
    ] {
        let got = c.detect(r).await.unwrap().into_inner();
        assert_eq!(&summary(&got.detections), want);
    }
    // The model listing says which default applies.
    let models = list_models(&mut c).await;
    assert_eq!(models[0].name, "box");
    assert_eq!(models[0].tiles, "2x1");
    srv.shutdown().await;
}
