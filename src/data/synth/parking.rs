//! The paper's parking case (Section III): where the free slot lies beside the ego car, and
//! the classic world's parking scene around it (the street world's is
//! [`crate::data::synth::street::street_parking_scene`]).

use serde::Serialize;

use crate::data::synth::scene::{EGO_CENTRE, Object, Rng, populate, vehicle};
use crate::geometry::ground::rectangle;

/// A free parking slot on the ground (vehicle frame): its corners, width (between the two
/// cars) and distance from the ego car's side.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParkingSlot {
    pub corners: [[f64; 2]; 4],
    pub width_m: f64,
    pub distance_m: f64,
}

/// Slot widths and distances of the parking scenario, cycled through by scene index.
pub const SLOT_WIDTHS: [f64; 3] = [2.4, 2.8, 3.2];
pub const SLOT_DISTANCES: [f64; 3] = [1.0, 2.0, 3.0];
/// Depth of a perpendicular parking slot (m).
const SLOT_DEPTH: f64 = 5.0;

/// The paper's parking case (Section III): the ego car beside a free perpendicular parking
/// slot between two parked cars, on its left or right, with the slot's width and distance
/// from the ego car's side cycling through [`SLOT_WIDTHS`] × [`SLOT_DISTANCES`] × both sides;
/// then vehicles and pedestrians around as in [`scene_objects`], none in the slot.
pub fn parking_scene(seed: u64, index: u64) -> (Vec<Object>, ParkingSlot) {
    let mut rng = Rng::new(seed ^ 0x005E_ED0F_5107, index);
    let place = SlotPlace::draw(&mut rng, index);
    let width_m = place.slot.width_m;
    let centre = place.centre();
    let mut out = Vec::new();
    for dir in [-1.0, 1.0] {
        let yaw = place.flanking_yaw(&mut rng);
        // Peek at the car's size (vehicle() draws length, then width) to place it.
        let mut peek = rng.clone();
        let (l, w) = (peek.uniform(3.6, 5.2), peek.uniform(1.65, 2.0));
        let [x, y] = place.beside(dir, l, w);
        let id = out.len() as u16 + 1;
        out.push(vehicle(
            id,
            x,
            y,
            crate::geometry::shape::wrap_angle(yaw),
            &mut rng,
        ));
    }
    let mut footprints: Vec<([f64; 2], f64)> =
        vec![(EGO_CENTRE, 2.5), (centre, 0.5 * width_m.hypot(SLOT_DEPTH))];
    for o in &out {
        footprints.push(([o.centre[0], o.centre[1]], 0.5 * o.size[0].hypot(o.size[1])));
    }
    let n_veh = 2 + (rng.next() % 5) as usize;
    let n_ped = 1 + (rng.next() % 4) as usize;
    populate(&mut rng, &mut out, &mut footprints, n_veh, n_ped);
    (out, place.slot)
}

/// Where scene `index`'s free slot lies beside the ego car: its [`ParkingSlot`], the side
/// (+1 left, −1 right), the slot's middle along the car (x) and the near edge's |y|. Shared by
/// the classic and the street parking scenes.
pub(super) struct SlotPlace {
    pub slot: ParkingSlot,
    pub side: f64,
    pub x: f64,
    pub near: f64,
}

impl SlotPlace {
    pub(super) fn draw(rng: &mut Rng, index: u64) -> SlotPlace {
        let width_m = SLOT_WIDTHS[(index % 3) as usize];
        let distance_m = SLOT_DISTANCES[((index / 3) % 3) as usize];
        let side = if (index / 9).is_multiple_of(2) {
            1.0
        } else {
            -1.0
        };
        // The ego car's side is at |y| = 0.88; the slot centre beside its middle.
        let x = rng.uniform(0.4, 2.4);
        let near = 0.88 + distance_m;
        let yc = side * (near + SLOT_DEPTH / 2.0);
        let corners = rectangle([x, yc], width_m, SLOT_DEPTH, 0.0);
        SlotPlace {
            slot: ParkingSlot {
                corners,
                width_m,
                distance_m,
            },
            side,
            x,
            near,
        }
    }

    /// The centre of the slot (m, vehicle frame).
    pub(super) fn centre(&self) -> [f64; 2] {
        [self.x, self.side * (self.near + SLOT_DEPTH / 2.0)]
    }

    /// The centre of a car of `length` × `width` parked across the slot's side `dir` (−1
    /// towards −x, +1 towards +x), its end level with the slot's near edge.
    pub(super) fn beside(&self, dir: f64, length: f64, width: f64) -> [f64; 2] {
        [
            self.x + dir * (self.slot.width_m / 2.0 + width / 2.0),
            self.side * (self.near + length / 2.0),
        ]
    }

    /// The heading of a car parked beside the slot: perpendicular to the ego car, nose in or out.
    pub(super) fn flanking_yaw(&self, rng: &mut Rng) -> f64 {
        let flip = if rng.next().is_multiple_of(2) {
            0.0
        } else {
            std::f64::consts::PI
        };
        self.side * std::f64::consts::FRAC_PI_2 + flip
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ground::inside;

    #[test]
    fn parking_scenes_leave_the_slot_free_between_two_cars() {
        for index in 0..18 {
            let (objects, slot) = parking_scene(7, index);
            assert_eq!(slot.width_m, SLOT_WIDTHS[(index % 3) as usize]);
            let feet =
                |o: &Object| rectangle([o.centre[0], o.centre[1]], o.size[0], o.size[1], o.yaw);
            // No object's footprint reaches into the slot (1 cm in from its sides, where the
            // parked cars touch it).
            let inner = rectangle(
                [
                    slot.corners.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                    slot.corners.iter().map(|p| p[1]).sum::<f64>() / 4.0,
                ],
                slot.width_m - 0.02,
                SLOT_DEPTH - 0.02,
                0.0,
            );
            for o in &objects {
                let f = feet(o);
                assert!(
                    f.iter().all(|p| !inside(*p, &inner)),
                    "scene {index}: {o:?} in the slot"
                );
                assert!(inner.iter().all(|p| !inside(*p, &f)));
            }
            // The two parked cars touch the slot's sides (within 1 cm).
            for o in &objects[..2] {
                let d = feet(o)
                    .iter()
                    .map(|p| crate::geometry::ground::distance_to_polygon(*p, &slot.corners))
                    .fold(f64::MAX, f64::min);
                assert!(d < 0.01, "scene {index}: the car is {d} m from the slot");
            }
            assert_eq!(parking_scene(7, index).1, slot, "not deterministic");
        }
    }
}
