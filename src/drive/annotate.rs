//! The results as an MCAP recording that plays back in Foxglove: on each camera a
//! `foxglove.ImageAnnotations` (every detection's outline and a label), and with a rig the
//! map around the car as `foxglove.SceneUpdate` in the `vehicle` frame (x forward, y left):
//! each merged object's footprint and label, and the car's outline.
//!
//! Messages are JSON (`jsonschema` schemas, which Foxglove reads like its protobuf ones);
//! every part of a run registers the same channels in the same order, so parts merge by
//! copying their messages ([`merge`]).

use std::collections::BTreeMap;
use std::io::Cursor;

use serde::Serialize;
use serde_json::json;

use crate::drive::DriveError;
use crate::engine::detection::Detection;
use crate::engine::world::{World, is_vehicle};
use crate::geometry::shape::Point;

/// The topic of camera `cam`'s annotations.
pub fn image_topic(cam: &str) -> String {
    format!("/fisheyedet/{cam}/annotations")
}

/// The topic of the map around the car.
pub const MAP_TOPIC: &str = "/fisheyedet/map";

#[derive(Serialize, Clone, Copy)]
struct Time {
    sec: u32,
    nsec: u32,
}

impl Time {
    fn of(ns: i64) -> Time {
        let ns = ns.max(0);
        Time {
            sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Serialize, Clone, Copy)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

fn colour(class: &str, a: f64) -> Color {
    // The bird's-eye picture's colours (engine/bev.rs).
    let [r, g, b] = if is_vehicle(class) {
        [40, 90, 230]
    } else if class == "pedestrian" {
        [255, 150, 0]
    } else {
        [200, 0, 200]
    };
    Color {
        r: f64::from(r) / 255.0,
        g: f64::from(g) / 255.0,
        b: f64::from(b) / 255.0,
        a,
    }
}

#[derive(Serialize)]
struct Point2 {
    x: f64,
    y: f64,
}

#[derive(Serialize)]
struct Point3 {
    x: f64,
    y: f64,
    z: f64,
}

/// One frame's `foxglove.ImageAnnotations` (JSON).
pub fn image_annotations(timestamp_ns: i64, detections: &[Detection]) -> Vec<u8> {
    let t = Time::of(timestamp_ns);
    let points: Vec<_> = detections
        .iter()
        .map(|d| {
            json!({
                "timestamp": t,
                "type": 2, // LINE_LOOP
                "points": d.shape().outline().iter().map(|p| Point2 { x: p[0], y: p[1] }).collect::<Vec<_>>(),
                "outline_color": colour(&d.class, 1.0),
                "outline_colors": [],
                "fill_color": colour(&d.class, 0.15),
                "thickness": 2.0,
            })
        })
        .collect();
    let labels: Vec<_> = detections
        .iter()
        .map(|d| {
            let mut text = format!("{} {:.2}", d.class, d.score);
            if let Some(g) = &d.ground {
                text.push_str(&format!(" {:.1} m", g.distance_m));
            }
            json!({
                "timestamp": t,
                "position": Point2 { x: d.bbox[0], y: d.bbox[1] },
                "text": text,
                "font_size": 14.0,
                "text_color": Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 },
                "background_color": colour(&d.class, 0.8),
            })
        })
        .collect();
    let v = json!({ "circles": [], "points": points, "texts": labels });
    serde_json::to_vec(&v).unwrap_or_default()
}

/// One frame set's map as a `foxglove.SceneUpdate` (JSON): what the previous update showed
/// is deleted, then the car and every object.
pub fn scene_update(timestamp_ns: i64, world: &World, ego: &[Point]) -> Vec<u8> {
    let t = Time::of(timestamp_ns);
    let pose = json!({
        "position": {"x": 0.0, "y": 0.0, "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    });
    let line = |pts: &[Point], kind: u8, z: f64, c: Color| {
        json!({
            "type": kind,
            "pose": pose,
            "thickness": 0.05,
            "scale_invariant": false,
            "points": pts.iter().map(|p| Point3 { x: p[0], y: p[1], z }).collect::<Vec<_>>(),
            "color": c,
            "colors": [],
            "indices": [],
        })
    };
    let entity = |id: String,
                  lines: Vec<serde_json::Value>,
                  texts: Vec<serde_json::Value>,
                  meta: Vec<(String, String)>| {
        json!({
            "timestamp": t,
            "frame_id": "vehicle",
            "id": id,
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": false,
            "metadata": meta.into_iter().map(|(key, value)| json!({"key": key, "value": value})).collect::<Vec<_>>(),
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
            "lines": lines, "triangles": [], "texts": texts, "models": [],
        })
    };
    let grey = Color {
        r: 0.8,
        g: 0.8,
        b: 0.8,
        a: 1.0,
    };
    let mut entities = vec![entity(
        "ego".into(),
        vec![line(ego, 1, 0.0, grey)],
        vec![],
        vec![],
    )];
    for (i, o) in world.objects.iter().enumerate() {
        let text = json!({
            "pose": {
                "position": {"x": o.position[0], "y": o.position[1], "z": 1.0},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
            "billboard": true,
            "font_size": 14.0,
            "scale_invariant": true,
            "color": colour(&o.class, 1.0),
            "text": format!("{} {:.2} {:.1} m", o.class, o.score, o.distance_m),
        });
        let sources = o
            .sources
            .iter()
            .map(|(c, k)| format!("{c}#{k}"))
            .collect::<Vec<_>>()
            .join(" ");
        entities.push(entity(
            format!("object/{i}"),
            vec![line(&o.footprint, 0, 0.02, colour(&o.class, 1.0))],
            vec![text],
            vec![
                ("class".into(), o.class.clone()),
                ("score".into(), format!("{:.3}", o.score)),
                ("distance_m".into(), format!("{:.3}", o.distance_m)),
                ("sources".into(), sources),
            ],
        ));
    }
    let v = json!({
        // ALL (1), just before this update's entities.
        "deletions": [{"timestamp": Time::of(timestamp_ns - 1), "type": 1, "id": ""}],
        "entities": entities,
    });
    serde_json::to_vec(&v).unwrap_or_default()
}

/// The JSON Schemas the channels declare: the fields this writer sets, by Foxglove's names.
fn schema(name: &str) -> serde_json::Value {
    let num = json!({"type": "number"});
    let time = json!({"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}});
    let color = json!({"type": "object", "properties": {"r": num, "g": num, "b": num, "a": num}});
    let p2 = json!({"type": "object", "properties": {"x": num, "y": num}});
    let p3 = json!({"type": "object", "properties": {"x": num, "y": num, "z": num}});
    let pose = json!({"type": "object", "properties": {"position": p3, "orientation": {"type": "object", "properties": {"x": num, "y": num, "z": num, "w": num}}}});
    let arr = |items: serde_json::Value| json!({"type": "array", "items": items});
    match name {
        "foxglove.ImageAnnotations" => json!({
            "title": name, "type": "object",
            "properties": {
                "circles": arr(json!({"type": "object"})),
                "points": arr(json!({"type": "object", "properties": {
                    "timestamp": time, "type": {"type": "integer"}, "points": arr(p2.clone()),
                    "outline_color": color, "outline_colors": arr(color.clone()),
                    "fill_color": color, "thickness": num}})),
                "texts": arr(json!({"type": "object", "properties": {
                    "timestamp": time, "position": p2, "text": {"type": "string"},
                    "font_size": num, "text_color": color, "background_color": color}})),
            }
        }),
        _ => json!({
            "title": name, "type": "object",
            "properties": {
                "deletions": arr(json!({"type": "object", "properties": {"timestamp": time, "type": {"type": "integer"}, "id": {"type": "string"}}})),
                "entities": arr(json!({"type": "object", "properties": {
                    "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
                    "lifetime": time, "frame_locked": {"type": "boolean"},
                    "metadata": arr(json!({"type": "object", "properties": {"key": {"type": "string"}, "value": {"type": "string"}}})),
                    "lines": arr(json!({"type": "object", "properties": {"type": {"type": "integer"}, "pose": pose, "thickness": num, "scale_invariant": {"type": "boolean"}, "points": arr(p3), "color": color}})),
                    "texts": arr(json!({"type": "object", "properties": {"pose": pose, "billboard": {"type": "boolean"}, "font_size": num, "scale_invariant": {"type": "boolean"}, "color": color, "text": {"type": "string"}}})),
                }})),
            }
        }),
    }
}

/// One part's annotations, in memory.
pub struct AnnotationWriter {
    w: mcap::Writer<Cursor<Vec<u8>>>,
    cameras: Vec<u16>,
    map: u16,
    sequence: u32,
}

fn err(e: mcap::McapError) -> DriveError {
    DriveError::Output(format!("MCAP: {e}"))
}

impl AnnotationWriter {
    /// A part with a channel for each of `cameras` and one for the map, in that order.
    pub fn new(cameras: &[String]) -> Result<AnnotationWriter, DriveError> {
        let mut w = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("fisheyedet ", env!("CARGO_PKG_VERSION")))
            .create(Cursor::new(Vec::new()))
            .map_err(err)?;
        let add = |w: &mut mcap::Writer<_>, name: &str, topic: &str| {
            let data = serde_json::to_vec(&schema(name)).unwrap_or_default();
            let s = w.add_schema(name, "jsonschema", &data).map_err(err)?;
            w.add_channel(s, topic, "json", &BTreeMap::new())
                .map_err(err)
        };
        let cams = cameras
            .iter()
            .map(|c| add(&mut w, "foxglove.ImageAnnotations", &image_topic(c)))
            .collect::<Result<Vec<_>, _>>()?;
        let map = add(&mut w, "foxglove.SceneUpdate", MAP_TOPIC)?;
        Ok(AnnotationWriter {
            w,
            cameras: cams,
            map,
            sequence: 0,
        })
    }

    fn put(&mut self, channel_id: u16, timestamp_ns: i64, data: &[u8]) -> Result<(), DriveError> {
        self.sequence += 1;
        let t = u64::try_from(timestamp_ns).unwrap_or(0);
        let h = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.w.write_to_known_channel(&h, data).map_err(err)
    }

    /// Camera `cam`'s annotations of one frame.
    pub fn image(&mut self, cam: usize, ts: i64, dets: &[Detection]) -> Result<(), DriveError> {
        let Some(&ch) = self.cameras.get(cam) else {
            return Ok(());
        };
        self.put(ch, ts, &image_annotations(ts, dets))
    }

    /// One set's map.
    pub fn map(&mut self, ts: i64, world: &World, ego: &[Point]) -> Result<(), DriveError> {
        let m = self.map;
        self.put(m, ts, &scene_update(ts, world, ego))
    }

    pub fn finish(mut self) -> Result<Vec<u8>, DriveError> {
        self.w.finish().map_err(err)?;
        Ok(self.w.into_inner().into_inner())
    }
}

/// One MCAP of the parts' messages, in log-time order within each part and parts in order.
pub fn merge(parts: &[Vec<u8>]) -> Result<Vec<u8>, DriveError> {
    let mut w = mcap::WriteOptions::new()
        .profile("")
        .library(concat!("fisheyedet ", env!("CARGO_PKG_VERSION")))
        .create(Cursor::new(Vec::new()))
        .map_err(err)?;
    for p in parts {
        for m in mcap::MessageStream::new(p).map_err(err)? {
            w.write(&m.map_err(err)?).map_err(err)?;
        }
    }
    w.finish().map_err(err)?;
    Ok(w.into_inner().into_inner())
}
