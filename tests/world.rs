//! Issue 14 over the real servers: `world=true` on a frame set of the synthetic fixture scene
//! (synth seed 4242, scene 3) with the bundled polygon graph gives ground footprints and a
//! world map whose objects sit where the scene's 3D poses put them; rigs and their errors;
//! the same over gRPC.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::{fixture, read};
use fisheyedet::geometry::ground::{distance_to_polygon, rectangle};
use fisheyedet::geometry::mask::Rle;
use fisheyedet::server::grpc::pb;
use serde_json::Value;

const CAMERAS: [&str; 4] = ["FV", "MVL", "MVR", "RV"];

fn form(names: &[&str]) -> reqwest::multipart::Form {
    let mut form = reqwest::multipart::Form::new();
    for (name, cam) in names.iter().zip(CAMERAS) {
        let jpg = common::synth_frame(cam);
        form = form.part(
            name.to_string(),
            reqwest::multipart::Part::bytes(jpg).file_name("f.jpg"),
        );
    }
    form
}

/// The bundled polygon graph, served alone.
async fn serve() -> (
    fisheyedet::server::Running,
    tempfile::TempDir,
    tempfile::TempDir,
) {
    let models = tempfile::tempdir().unwrap();
    std::fs::copy(
        common::root().join("models/polygon24.onnx"),
        models.path().join("polygon24.onnx"),
    )
    .unwrap();
    let path = models.path().to_path_buf();
    let (srv, dir) = common::serve_fixtures(&[], move |c| {
        c.models = path;
        c.max_body_bytes = 8 << 20;
        c.rigs = common::root().join("rigs");
    })
    .await;
    (srv, dir, models)
}

/// The scene's objects: class and ground footprint rectangle.
fn truth() -> Vec<(&'static str, [[f64; 2]; 4])> {
    fisheyedet::data::synth::scene_objects(4242, 3)
        .iter()
        .map(|o| {
            let class = match o.category {
                fisheyedet::data::synth::Category::Vehicle => "vehicle",
                _ => "pedestrian",
            };
            (
                class,
                rectangle([o.centre[0], o.centre[1]], o.size[0], o.size[1], o.yaw),
            )
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_set_with_world_gives_footprints_objects_and_free_space_where_the_scene_is() {
    let (srv, _dir, _models) = serve().await;
    let c = reqwest::Client::new();
    let base = format!("http://{}", srv.http);
    let rigs = common::send_json(c.get(format!("{base}/v1/rigs"))).await;
    assert_eq!(rigs["rigs"][0]["name"], "default");
    assert_eq!(rigs["rigs"][0]["cameras"].as_array().unwrap().len(), 4);

    let url = format!("{base}/v1/models/polygon24/frames");
    // Without world: today's answer, no ground, no world.
    let plain: Value = c
        .post(&url)
        .multipart(form(&CAMERAS))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert!(plain.get("world").is_none());
    assert!(plain["cameras"][0]["detections"][0].get("ground").is_none());

    let r = c
        .post(format!("{url}?world=true"))
        .multipart(form(&CAMERAS))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let body: Value = r.json().await.unwrap();
    let world = &body["world"];
    assert_eq!(world["rig"], "default");
    let objects = world["objects"].as_array().unwrap();
    let detections: usize = body["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["detections"].as_array().unwrap().len())
        .sum();
    assert!(
        !objects.is_empty() && objects.len() <= detections,
        "{} objects of {detections}",
        objects.len()
    );
    // Every source names a detection that has a ground footprint.
    for o in objects {
        for s in o["sources"].as_array().unwrap() {
            let cam = body["cameras"]
                .as_array()
                .unwrap()
                .iter()
                .find(|c| c["camera"] == s[0])
                .unwrap();
            let d = &cam["detections"][s[1].as_u64().unwrap() as usize];
            assert!(d["ground"]["distance_m"].as_f64().unwrap() > 0.0, "{d}");
            assert_eq!(d["class"], o["class"]);
        }
    }
    // Against the scene's 3D poses: each detection's contact (within 10 m of its camera) to
    // the nearest true footprint of its class, false positives included. The graph is small
    // (352×256 input) and its outlines coarse, so the bound is loose (`eval ground` measures
    // the matched error); a wrong axis or camera pose is metres off for all of them.
    let truth = truth();
    let mut errors: Vec<f64> = body["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|c| c["detections"].as_array().unwrap())
        .filter(|d| {
            d["ground"]["distance_m"]
                .as_f64()
                .is_some_and(|m| m <= 10.0)
        })
        .map(|d| {
            let g = &d["ground"]["contact"];
            let p = [g[0].as_f64().unwrap(), g[1].as_f64().unwrap()];
            truth
                .iter()
                .filter(|(class, _)| *class == d["class"].as_str().unwrap())
                .map(|(_, rect)| distance_to_polygon(p, rect))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    assert!(errors.len() >= 6, "{errors:?}");
    let median = errors[errors.len() / 2];
    eprintln!(
        "detections within 10 m of their camera: {}; contact to the nearest true footprint of the class, median {median:.2} m: {errors:.2?}",
        errors.len()
    );
    assert!(
        median < 2.0,
        "median {median} m from the true footprints: {errors:?}"
    );
    assert!(
        errors.iter().filter(|e| **e < 0.3).count() >= 3,
        "{errors:?}"
    );
    // Each world object's contact is one of its sources' footprint points.
    for o in objects {
        let fp = o["footprint"].as_array().unwrap();
        assert!(fp.contains(&o["contact"]), "{o}");
    }
    // The grid: 200 × 200 cells; the true footprints' cells are not free, most ground is.
    let occ = &world["occupancy"];
    assert_eq!(
        (occ["width"].as_u64(), occ["height"].as_u64()),
        (Some(200), Some(200))
    );
    let rle = |k: &str| {
        let coco: fisheyedet::geometry::mask::CocoRle =
            serde_json::from_value(occ[k].clone()).unwrap();
        Rle::from_coco(&coco).unwrap()
    };
    let (occupied, free) = (rle("occupied"), rle("free"));
    assert_eq!(occupied.intersection_area(&free), 0);
    assert!(free.area() > 10_000, "only {} free cells", free.area());
    assert!(
        occupied.area() > 50,
        "only {} occupied cells",
        occupied.area()
    );

    // Errors: an unknown rig, a camera the rig lacks, world on a single image.
    let r = c
        .post(format!("{url}?world=true&rig=truck"))
        .multipart(form(&CAMERAS))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    let e: Value = r.json().await.unwrap();
    assert_eq!(e["error"]["code"], "rig_not_found");
    assert!(
        e["error"]["message"]
            .as_str()
            .unwrap()
            .contains("no rig named \"truck\"")
    );
    let r = c
        .post(format!("{url}?world=true"))
        .multipart(form(&["FV", "MVL", "MVR", "REAR"]))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    let e: Value = r.json().await.unwrap();
    assert!(
        e["error"]["message"]
            .as_str()
            .unwrap()
            .contains("no camera \"REAR\""),
        "{e}"
    );
    let r = c
        .post(format!("{base}/v1/models/polygon24/detect?world=true"))
        .header("content-type", "image/jpeg")
        .body(read(&fixture("synth_fv_1280x966.jpg")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400, "world is a frame-set option");

    // The picture: tiles around the map, the car in the middle.
    let r = c
        .post(format!("{url}?render=bev"))
        .multipart(form(&CAMERAS))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "image/png");
    let png = image::load_from_memory(&r.bytes().await.unwrap())
        .unwrap()
        .to_rgb8();
    use fisheyedet::engine::bev::{MAP, TILE_W};
    assert_eq!(png.dimensions(), (2 * TILE_W + MAP, MAP));
    assert_eq!(
        png.get_pixel(TILE_W + MAP / 2, MAP / 2).0,
        [30, 30, 30],
        "no car in the middle"
    );

    // gRPC: the same map.
    let mut g = common::grpc_client(srv.grpc).await;
    let frames = CAMERAS
        .iter()
        .map(|cam| pb::Frame {
            camera: cam.to_string(),
            image: common::synth_frame(cam).into(),
            raw: None,
        })
        .collect();
    let r = g
        .detect_frames(pb::DetectFramesRequest {
            model: "polygon24".into(),
            frames,
            world: true,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let w = r.world.unwrap();
    assert_eq!(w.objects.len(), objects.len());
    assert_eq!(
        w.occupancy.unwrap().free.unwrap().counts,
        occ["free"]["counts"].as_str().unwrap()
    );
    let d = r
        .cameras
        .iter()
        .flat_map(|c| &c.detections)
        .find(|d| d.ground.is_some())
        .unwrap();
    assert!(d.ground.as_ref().unwrap().distance_m > 0.0);
    let metrics = common::get_text(format!("{base}/metrics")).await;
    assert!(metrics.contains("fisheyedet_bev_duration_seconds_count 1"));
    assert!(
        metrics.contains("fisheyedet_world_duration_seconds_count 3"),
        "world timing not counted"
    );
    srv.shutdown().await;
}
