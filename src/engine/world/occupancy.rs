//! The occupancy grid of a frame set (the rules are in the module above): each camera's
//! nearest contact per azimuth slot, then every cell asks every camera that sees it.

use crate::engine::rig::{GridFrame, Rig};
use crate::geometry::ground::{AZIMUTH_SLOTS, Footprint};
use crate::geometry::mask::Rle;

use super::{CameraView, Occupancy, assumed_depth};

/// Per camera, per azimuth slot ([`GroundCamera::slot`]): the nearest contact's range and the
/// class's assumed depth (range ∞ where the slot has none).
fn nearest_contacts(
    rig: &Rig,
    views: &[CameraView<'_>],
    prints: &[Vec<Option<Footprint>>],
) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![vec![(f64::INFINITY, 0.0); AZIMUTH_SLOTS]; rig.cameras.len()];
    for (v, fs) in views.iter().zip(prints) {
        let g = rig.ground(v.rig_index);
        let c = g.position();
        let bins = &mut out[v.rig_index];
        for (d, f) in v.detections.iter().zip(fs) {
            let Some(f) = f else { continue };
            let depth = assumed_depth(&d.class);
            for p in &f.outline {
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                let e = &mut bins[g.slot(dx, dy)];
                let range = (dx * dx + dy * dy).sqrt();
                if range < e.0 {
                    *e = (range, depth);
                }
            }
        }
    }
    out
}

pub(super) fn occupancy(
    rig: &Rig,
    views: &[CameraView<'_>],
    prints: &[Vec<Option<Footprint>>],
) -> Occupancy {
    let frame = rig.grid_frame();
    let n = frame.cells as usize;
    let (occupied, is_free) = grid(rig, views, prints);
    let rle = |m: &[bool]| {
        Rle::from_fn(frame.cells, frame.cells, |x, y| {
            m[x as usize * n + y as usize]
        })
        .to_coco()
    };
    Occupancy {
        origin: frame.origin,
        cell_m: frame.cell_m,
        width: frame.cells,
        height: frame.cells,
        occupied: rle(&occupied),
        free: rle(&is_free),
    }
}

/// The grid's occupied and free cells, column-major (index `column · cells + row` of
/// [`Rig::grid_frame`]).
pub fn grid(
    rig: &Rig,
    views: &[CameraView<'_>],
    prints: &[Vec<Option<Footprint>>],
) -> (Vec<bool>, Vec<bool>) {
    let frame: GridFrame = rig.grid_frame();
    let n = frame.cells as usize;
    let vis = rig.visibility();
    // Half a cell's diagonal: a cell whose centre is that close before a contact holds it.
    let margin = frame.cell_m * std::f64::consts::FRAC_1_SQRT_2;
    // Which rig cameras are in this frame set: the others say nothing.
    let present: Vec<bool> = (0..rig.cameras.len())
        .map(|k| views.iter().any(|v| v.rig_index == k))
        .collect();
    // Per camera and slot, in f32 as the table's ranges: a cell nearer than `near` is seen
    // free, one between `near` and `far` is behind the contact (within the object's depth).
    let nothing = (f32::NEG_INFINITY, f32::NEG_INFINITY);
    // One flat table, camera after camera, AZIMUTH_SLOTS + 1 entries each.
    const STRIDE: usize = AZIMUTH_SLOTS + 1;
    let bounds: Vec<(f32, f32)> = nearest_contacts(rig, views, prints)
        .into_iter()
        .enumerate()
        .flat_map(|(k, slots)| {
            let on = present[k];
            slots
                .into_iter()
                .map(move |(r, depth)| {
                    if on {
                        ((r - margin) as f32, (r + depth) as f32)
                    } else {
                        nothing
                    }
                })
                .chain([nothing]) // Sight::UNSEEN's slot
        })
        .collect();
    let mut hard = vec![false; n * n];
    for fs in prints {
        for f in fs.iter().flatten() {
            for p in &f.outline {
                if let Some((col, row)) = frame.cell(*p) {
                    hard[col as usize * n + row as usize] = true;
                }
            }
        }
    }
    let ego = rig.ego_cells();
    let mut occupied = vec![false; n * n];
    let mut is_free = vec![false; n * n];
    // In chunks of cells on rayon's pool: each cell asks every camera. Branch-free: a camera
    // that does not see the cell (its slot is the extra one) or is not in the set (all its
    // slots) has bounds (−∞, −∞), which mark nothing.
    use rayon::prelude::*;
    const CHUNK: usize = 4096;
    let cams = rig.cameras.len();
    occupied
        .par_chunks_mut(CHUNK)
        .zip(is_free.par_chunks_mut(CHUNK))
        .zip(vis.par_chunks(CHUNK * cams))
        .zip(ego.par_chunks(CHUNK).zip(hard.par_chunks(CHUNK)))
        .for_each(|(((occ, fr), sights), (ego, hard))| {
            let cells = occ
                .iter_mut()
                .zip(fr.iter_mut())
                .zip(sights.chunks_exact(cams));
            for (((occ, fr), sights), (&ego, &hard)) in cells.zip(ego.iter().zip(hard)) {
                let (mut free, mut behind) = (false, false);
                for (b, sight) in bounds.chunks_exact(STRIDE).zip(sights) {
                    let (near, far) = b[sight.slot as usize];
                    let ahead = sight.range < near;
                    free |= ahead;
                    behind |= !ahead & (sight.range <= far);
                }
                *occ = !ego && (hard || (behind && !free));
                *fr = free && !*occ && !ego;
            }
        });
    (occupied, is_free)
}
