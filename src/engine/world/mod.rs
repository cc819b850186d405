//! From a frame set's per-camera detections to one map around the car: each detection's
//! ground footprint ([`crate::geometry::ground`]), one object list with the duplicates of
//! overlapping fields of view merged, and an occupancy grid of the ground around the car.
//!
//! - **Footprints**: each detection's shape outline (densified to 3 px, in the calibration's
//!   pixels: an image of another size is scaled to it) lifted to the ground.
//! - **Objects**: detections of the same class whose footprints come within
//!   [`merge_gate`] of each other are one object, most confident first. An object lists its
//!   `(camera, detection index)` sources, its footprint points, their centroid (`position`), and
//!   the footprint point nearest the car's outline (`contact`, `distance_m`; 0 when touching).
//! - **Occupancy**: a 20 m × 20 m grid at 0.1 m ([`crate::engine::rig::GRID_CELLS`]) centred on
//!   the car, a top-down picture with the car's front up. Each camera that sees a cell's
//!   ground calls it **free** if it lies before the nearest contact in its azimuth bin (or the
//!   bin has none), **occupied** if it holds a contact line, and *occupied behind* if it lies
//!   up to the class's [`assumed_depth`] behind one (an object's depth is not observed); past
//!   that it is unknown (occluded). A cell is occupied if a contact line crosses it, or if a
//!   camera puts it behind a contact and no camera sees it free; free if a camera sees it
//!   free and it is not occupied; unknown otherwise (the car's own cells included).
//!   Both `occupied` and `free` are COCO RLE masks of the grid, as instance masks are.

use serde::Serialize;

use crate::engine::detection::{Detection, r3, r3p};
use crate::engine::rig::Rig;
use crate::geometry::ground::{Footprint, GroundCamera, densify, distance_to_polygon};
use crate::geometry::mask::CocoRle;
use crate::geometry::shape::Point;

mod occupancy;

pub use occupancy::grid;
use occupancy::occupancy;

/// Outline points are at most this many pixels apart before lifting.
const DENSIFY_PX: f64 = 3.0;

/// One object around the car, from one or more cameras.
#[derive(Debug, Clone, Serialize)]
pub struct WorldObject {
    pub class: String,
    pub score: f32,
    /// `(camera, detection index)` of each detection merged into it.
    pub sources: Vec<(String, usize)>,
    /// The centroid of its footprint points.
    pub position: Point,
    /// Its footprint point nearest the car's outline.
    pub contact: Point,
    /// From the car's outline to `contact` (0 when touching or inside).
    pub distance_m: f64,
    /// Its footprint points: the contact line of each source, one after the other, each in
    /// azimuth order from its camera.
    pub footprint: Vec<Point>,
}

/// The occupancy grid.
#[derive(Debug, Clone, Serialize)]
pub struct Occupancy {
    /// The vehicle-frame [x, y] of the grid's top-left corner (front-left).
    pub origin: Point,
    pub cell_m: f64,
    /// Columns (along −Y) and rows (along −X).
    pub width: u32,
    pub height: u32,
    pub occupied: CocoRle,
    pub free: CocoRle,
}

/// The `world` section of a frame-set answer.
#[derive(Debug, Clone, Serialize)]
pub struct World {
    pub rig: String,
    pub objects: Vec<WorldObject>,
    pub occupancy: Occupancy,
}

/// How close two footprints of one class must come to be one object (m).
pub fn merge_gate(class: &str) -> f64 {
    if is_vehicle(class) { 1.0 } else { 0.5 }
}

/// How high above the ground an object's lowest visible edge is (m): a vehicle's outline ends
/// at its bumper and sills (its tyres are a few pixels wide), which the synthetic cars have at
/// 0.18 m (real cars: 0.15–0.35 m); a pedestrian's feet are on the ground. Lifting the outline
/// at this height instead of the ground removes the error it would make, which grows with
/// range as `range · height / (camera height − height)` (1.9 m at 5 m for the front camera).
pub fn lowest_edge_m(class: &str) -> f64 {
    if is_vehicle(class) { 0.18 } else { 0.0 }
}

/// How deep an object is assumed behind its visible contact line (m).
pub fn assumed_depth(class: &str) -> f64 {
    if is_vehicle(class) { 1.8 } else { 0.5 }
}

/// The classes treated as vehicles (merge gate, lowest edge, assumed depth, colour).
pub fn is_vehicle(class: &str) -> bool {
    matches!(class, "vehicle" | "car" | "truck" | "bus")
}

/// One camera's image of a frame set: its rig index, its image size, its detections.
pub struct CameraView<'a> {
    pub camera: &'a str,
    pub rig_index: usize,
    pub width: u32,
    pub height: u32,
    pub detections: &'a [Detection],
}

/// One camera's detections to place on the map: their `ground` is set by [`locate`].
pub struct Placed<'a> {
    pub camera: &'a str,
    pub rig_index: usize,
    pub width: u32,
    pub height: u32,
    pub detections: &'a mut [Detection],
}

/// A frame set's world map; each detection's `ground` is set from its footprint.
pub fn locate(rig: &Rig, cameras: &mut [Placed<'_>]) -> World {
    let views: Vec<CameraView<'_>> = cameras
        .iter()
        .map(|c| CameraView {
            camera: c.camera,
            rig_index: c.rig_index,
            width: c.width,
            height: c.height,
            detections: c.detections,
        })
        .collect();
    let prints = footprints(rig, &views);
    let world = build(rig, &views, &prints);
    drop(views);
    for (c, fs) in cameras.iter_mut().zip(prints) {
        for (d, f) in c.detections.iter_mut().zip(fs) {
            d.ground = f.as_ref().map(Into::into);
        }
    }
    world
}

/// Lifts one detection of an image of `width`×`height` seen by `cam`.
pub fn footprint(
    g: &GroundCamera,
    cal_size: (u32, u32),
    width: u32,
    height: u32,
    d: &Detection,
) -> Option<Footprint> {
    let (sx, sy) = (
        cal_size.0 as f64 / width.max(1) as f64,
        cal_size.1 as f64 / height.max(1) as f64,
    );
    let outline: Vec<Point> = d
        .shape()
        .outline()
        .into_iter()
        .map(|p| [p[0] * sx, p[1] * sy])
        .collect();
    g.lift_at(&densify(&outline, DENSIFY_PX), lowest_edge_m(&d.class))
}

/// The footprints of every camera's detections, by (camera position in `views`, detection).
/// Cameras are lifted in parallel (rayon's pool): it is the largest part of the world map.
pub fn footprints(rig: &Rig, views: &[CameraView<'_>]) -> Vec<Vec<Option<Footprint>>> {
    use rayon::prelude::*;
    views
        .par_iter()
        .map(|v| {
            let cam = &rig.cameras[v.rig_index];
            let g = rig.ground(v.rig_index);
            let size = (cam.intrinsic.width, cam.intrinsic.height);
            v.detections
                .iter()
                .map(|d| footprint(g, size, v.width, v.height, d))
                .collect()
        })
        .collect()
}

/// The point of `pts` nearest to the polygon `poly`, and its distance (the first such point
/// on ties). Exact, but not every point is measured: points are visited in order of a lower
/// bound, their distance to the polygon's bounding box, until that bound passes the best.
fn nearest_to(pts: &[Point], poly: &[Point]) -> Option<(Point, f64)> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for q in poly {
        for k in 0..2 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    let bound = |p: &Point| {
        let dx = (lo[0] - p[0]).max(p[0] - hi[0]).max(0.0);
        let dy = (lo[1] - p[1]).max(p[1] - hi[1]).max(0.0);
        (dx * dx + dy * dy).sqrt()
    };
    let mut order: Vec<(f64, usize)> = pts.iter().map(bound).zip(0..).collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut best: Option<(f64, usize)> = None;
    for (lower, i) in order {
        if best.is_some_and(|(d, _)| lower > d) {
            break;
        }
        let d = distance_to_polygon(pts[i], poly);
        if best.is_none_or(|(bd, bi)| d < bd || (d == bd && i < bi)) {
            best = Some((d, i));
        }
    }
    best.map(|(d, i)| (pts[i], d))
}

/// Whether two point sets come within `gate` of each other (their boxes first: most pairs
/// are metres apart).
fn within(a: &[Point], b: &[Point], gate: f64) -> bool {
    let bounds = |s: &[Point]| {
        s.iter()
            .fold([f64::MAX, f64::MAX, f64::MIN, f64::MIN], |m, p| {
                [
                    m[0].min(p[0]),
                    m[1].min(p[1]),
                    m[2].max(p[0]),
                    m[3].max(p[1]),
                ]
            })
    };
    let (ba, bb) = (bounds(a), bounds(b));
    if ba[0] - gate > bb[2] || bb[0] - gate > ba[2] || ba[1] - gate > bb[3] || bb[1] - gate > ba[3]
    {
        return false;
    }
    let g2 = gate * gate;
    a.iter().any(|p| {
        b.iter().any(|q| {
            let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
            dx * dx + dy * dy <= g2
        })
    })
}

/// The objects around the car and the occupancy grid.
pub fn build(rig: &Rig, views: &[CameraView<'_>], prints: &[Vec<Option<Footprint>>]) -> World {
    World {
        rig: rig.name.clone(),
        objects: objects(rig, views, prints),
        occupancy: occupancy(rig, views, prints),
    }
}

fn objects(
    rig: &Rig,
    views: &[CameraView<'_>],
    prints: &[Vec<Option<Footprint>>],
) -> Vec<WorldObject> {
    let mut all: Vec<(f32, &str, String, usize, &Footprint)> = Vec::new();
    for (v, fs) in views.iter().zip(prints) {
        for (i, (d, f)) in v.detections.iter().zip(fs).enumerate() {
            if let Some(f) = f {
                all.push((d.score, d.class.as_str(), v.camera.to_string(), i, f));
            }
        }
    }
    all.sort_by(|a, b| b.0.total_cmp(&a.0));
    // (class, best score, sources, footprint points)
    type Group = (String, f32, Vec<(String, usize)>, Vec<Point>);
    let mut groups: Vec<Group> = Vec::new();
    for (score, class, camera, i, f) in all {
        let gate = merge_gate(class);
        let hit = groups
            .iter_mut()
            .find(|g| g.0 == class && within(&g.3, &f.outline, gate));
        match hit {
            // A camera's own detections stay apart: NMS already separated them.
            Some(g) if !g.2.iter().any(|(c, _)| *c == camera) => {
                g.2.push((camera, i));
                g.3.extend_from_slice(&f.outline);
            }
            _ => groups.push((
                class.to_string(),
                score,
                vec![(camera, i)],
                f.outline.clone(),
            )),
        }
    }
    groups
        .into_iter()
        .map(|(class, score, sources, pts)| {
            let n = pts.len().max(1) as f64;
            let c = [
                pts.iter().map(|p| p[0]).sum::<f64>() / n,
                pts.iter().map(|p| p[1]).sum::<f64>() / n,
            ];
            let (contact, distance_m) = nearest_to(&pts, &rig.ego).unwrap_or((c, f64::INFINITY));
            WorldObject {
                class,
                score,
                sources,
                position: r3p(c),
                contact: r3p(contact),
                distance_m: r3(distance_m),
                footprint: pts.into_iter().map(r3p).collect(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ground::rectangle;
    use crate::geometry::mask::Rle;

    /// A polygon detection of a 3D box whose body starts [`lowest_edge_m`] above the ground
    /// (as the synthetic cars do): the images of its corners (top and bottom) and of points
    /// along its bottom edges (the lift does not need them in outline order).
    fn detection_of(
        rig: &Rig,
        cam: usize,
        rect: [Point; 4],
        height: f64,
        class: &str,
    ) -> Detection {
        let c = &rig.cameras[cam];
        let z0 = lowest_edge_m(class);
        let mut pts: Vec<Point> = Vec::new();
        for p in rect {
            for z in [z0, height] {
                let pc = c.vehicle_to_camera([p[0], p[1], z]);
                if let Some(q) = c.project(pc) {
                    pts.push([q[0] + 0.5, q[1] + 0.5]);
                }
            }
        }
        // Densely sample the bottom edges so the contact line is exact.
        for i in 0..4 {
            let (a, b) = (rect[i], rect[(i + 1) % 4]);
            for t in 0..=50 {
                let t = t as f64 / 50.0;
                let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), z0];
                let pc = c.vehicle_to_camera(p);
                if pc[2] > 0.0
                    && let Some(q) = c.project(pc)
                {
                    pts.push([q[0] + 0.5, q[1] + 0.5]);
                }
            }
        }
        Detection {
            class: class.into(),
            class_id: 0,
            score: 0.9,
            bbox: [0.0; 4],
            oriented_box: None,
            ellipse: None,
            polygon: Some(pts),
            segmentation: None,
            ground: None,
        }
    }

    #[test]
    fn the_nearest_point_to_the_car_is_the_one_measuring_every_point_finds() {
        let rig = Rig::builtin();
        // Points around the car at every distance, some inside it, some tied.
        let mut pts: Vec<Point> = (0..400)
            .map(|i| {
                let a = i as f64 * 0.37;
                let r = 0.2 + (i % 37) as f64 * 0.4;
                [r * a.cos() * 2.5, r * a.sin()]
            })
            .collect();
        pts.push([0.0, 0.0]);
        pts.push([0.1, 0.0]);
        for k in 0..pts.len() {
            let sub = &pts[k..];
            let every = sub
                .iter()
                .map(|p| (*p, distance_to_polygon(*p, &rig.ego)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            assert_eq!(nearest_to(sub, &rig.ego), every, "from point {k}");
        }
        assert_eq!(nearest_to(&[], &rig.ego), None);
    }

    #[test]
    fn two_cameras_seeing_one_car_make_one_object_and_the_grid_marks_it() {
        let rig = Rig::builtin();
        // A car ahead-left, seen by FV (index 0) and MVL (index 1).
        let rect = rectangle([6.5, 3.0], 4.2, 1.8, 0.2);
        let fv = vec![detection_of(&rig, 0, rect, 1.5, "vehicle")];
        let mvl = vec![detection_of(&rig, 1, rect, 1.5, "vehicle")];
        let views = [
            CameraView {
                camera: "FV",
                rig_index: 0,
                width: 1280,
                height: 966,
                detections: &fv,
            },
            CameraView {
                camera: "MVL",
                rig_index: 1,
                width: 1280,
                height: 966,
                detections: &mvl,
            },
        ];
        let prints = footprints(&rig, &views);
        assert!(prints[0][0].is_some() && prints[1][0].is_some());
        let world = build(&rig, &views, &prints);
        assert_eq!(world.objects.len(), 1, "{:?}", world.objects);
        let o = &world.objects[0];
        assert_eq!(
            o.sources,
            vec![("FV".to_string(), 0), ("MVL".to_string(), 0)]
        );
        let true_distance = rect
            .iter()
            .map(|p| distance_to_polygon(*p, &rig.ego))
            .fold(f64::MAX, f64::min);
        assert!(
            (o.distance_m - true_distance).abs() < 0.1,
            "{} vs {true_distance}",
            o.distance_m
        );
        // The grid: the car's footprint occupied, the ground before it free.
        let occ = Rle::from_coco(&world.occupancy.occupied)
            .unwrap()
            .to_bitmap();
        let free = Rle::from_coco(&world.occupancy.free).unwrap().to_bitmap();
        let f = rig.grid_frame();
        // to_bitmap is row-major.
        let at = |p: Point| {
            let (c, r) = f.cell(p).unwrap();
            (r * f.cells + c) as usize
        };
        // The cells along the car's near faces are occupied (the contact line crosses them).
        let c = prints[0][0].as_ref().unwrap().contact;
        assert!(occ[at(c)], "the contact cell {c:?} is not occupied");
        let occupied_cells = occ.iter().filter(|v| **v).count() as f64 * 0.01;
        assert!(
            (1.0..12.0).contains(&occupied_cells),
            "{occupied_cells} m² occupied"
        );
        assert!(free[at([5.0, 0.0])], "the ground ahead is not free");
        assert!(
            !free[at([1.4, 0.0])] && !occ[at([1.4, 0.0])],
            "the ego car's cells are marked"
        );
        // A second car 7 m to the right is a second object.
        let far = rectangle([6.5, -4.0], 4.2, 1.8, 0.0);
        let fv2 = vec![fv[0].clone(), detection_of(&rig, 0, far, 1.5, "vehicle")];
        let views = [CameraView {
            camera: "FV",
            rig_index: 0,
            width: 1280,
            height: 966,
            detections: &fv2,
        }];
        let prints = footprints(&rig, &views);
        assert_eq!(build(&rig, &views, &prints).objects.len(), 2);
    }

    #[test]
    fn an_image_of_another_size_is_scaled_to_the_calibration() {
        let rig = Rig::builtin();
        let rect = rectangle([7.0, 0.0], 4.2, 1.8, 0.0);
        let d = detection_of(&rig, 0, rect, 1.5, "vehicle");
        let mut half = d.clone();
        half.polygon = half
            .polygon
            .map(|p| p.into_iter().map(|q| [q[0] / 2.0, q[1] / 2.0]).collect());
        let g = GroundCamera::new(&rig.cameras[0]);
        let full = footprint(&g, (1280, 966), 1280, 966, &d).unwrap();
        let small = footprint(&g, (1280, 966), 640, 483, &half).unwrap();
        assert!((full.distance_m - small.distance_m).abs() < 0.02);
    }
}
