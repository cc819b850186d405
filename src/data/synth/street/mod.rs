//! The street world (styles sunny, overcast, dusk, random): vehicles built from parts, people
//! with limbs, and the things a detector must not report (buildings, poles, trees, bollards,
//! bins, parked bicycles, hedges, fences, billboards, kerbs), laid out along a street around
//! the ego car. Objects to detect get ids from 1; the rest ("props") have id 0.

use crate::data::synth::look::{Look, Style};
use crate::data::synth::parking::{ParkingSlot, SlotPlace};
use crate::data::synth::scene::{EGO_CENTRE, Object, Rng};
use crate::geometry::camera::Vec3;

/// One street scene: what is detected, what is not, and its light.
pub struct Street {
    pub objects: Vec<Object>,
    pub props: Vec<Object>,
    pub look: Look,
}

mod builder;
mod figure;
mod people;
mod props;
mod vehicles;

use people::person;
use props::props;
use vehicles::vehicle;

pub(super) fn weighted<T: Copy>(rng: &mut Rng, items: &[(T, u32)]) -> T {
    let total: u32 = items.iter().map(|i| i.1).sum();
    let mut k = (rng.next() % total as u64) as u32;
    for &(v, w) in items {
        if k < w {
            return v;
        }
        k -= w;
    }
    items[0].0
}

/// [`weighted`] among `items` and one random colour of weight `any` (drawn first).
pub(super) fn colour_or_any(rng: &mut Rng, items: &[([f64; 3], u32)], any: u32) -> [f64; 3] {
    let random = crate::data::synth::look::rand_colour(rng);
    let mut all = items.to_vec();
    all.push((random, any));
    weighted(rng, &all)
}

/// Which figure draws the people (`synth --people`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum People {
    /// Capsule torso and limbs ([`people::person`]): what the bundled graphs learned and the
    /// held-out sets of their cards were drawn with.
    #[default]
    Simple,
    /// Jointed figures with a real silhouette ([`figure::person`]).
    Detailed,
}

/// Scene `index` of `seed` in `style`; `empty`: props only (nothing to detect).
pub fn street_scene(seed: u64, index: u64, style: Style, empty: bool, people: People) -> Street {
    let mut rng = Rng::new(seed ^ 0x57EE_7000, index);
    let look = Look::new(style, &mut rng, seed.wrapping_mul(31).wrapping_add(index));
    let (props, mut taken) = props(&look, &mut rng, style);
    taken.push(footprint(EGO_CENTRE, [4.7, 1.8, 1.5], 0.0));
    let mut objects = Vec::new();
    if !empty {
        place_traffic(&look, &mut rng, style, people, &mut objects, &mut taken);
    }
    Street {
        objects,
        props,
        look,
    }
}

/// The paper's parking case in the street world: the street runs along the ego car, wide
/// enough for a row of perpendicular bays (a car park's aisle), and the slot of
/// [`SlotPlace::draw`] lies free between two parked cars (no bus or truck: they would reach
/// the buildings); the street's props and traffic around it, none in the slot.
pub fn street_parking_scene(
    seed: u64,
    index: u64,
    style: Style,
    people: People,
) -> (Street, ParkingSlot) {
    let mut rng = Rng::new(seed ^ 0x57EE_7A4C, index);
    let mut look = Look::new(style, &mut rng, seed.wrapping_mul(31).wrapping_add(index));
    let place = SlotPlace::draw(&mut rng, index);
    look.axis = [1.0, 0.0];
    look.offset = 0.0;
    // The slot's far edge is at most 0.88 + 3 + 5 m from the car's middle; the kerb beyond.
    look.road_half = look.road_half.max(10.0);
    let (props, mut taken) = props(&look, &mut rng, style);
    taken.push(footprint(EGO_CENTRE, [4.7, 1.8, 1.5], 0.0));
    // The slot and the two cars beside it: nothing else may stand on them.
    let mut bays = vec![place.slot.corners];
    let mut objects: Vec<Object> = Vec::new();
    for dir in [-1.0, 1.0] {
        let yaw = place.flanking_yaw(&mut rng);
        let id = objects.len() as u16 + 1;
        // The same draws twice: once to learn the car's size, once at its place.
        let mut car = vehicle(id, [0.0, 0.0], yaw, style, &mut rng.clone());
        for _ in 0..16 {
            if car.size[0] <= 5.6 {
                break;
            }
            rng.next();
            car = vehicle(id, [0.0, 0.0], yaw, style, &mut rng.clone());
        }
        let at = place.beside(dir, car.size[0], car.size[1]);
        let car = vehicle(id, at, yaw, style, &mut rng);
        bays.push(footprint(at, car.size, yaw));
        objects.push(car);
    }
    // Props the bays reach into (the random style's shapes stand anywhere) are left out; the
    // kerbs (120 m long, beyond the bays) stay.
    let props = props
        .into_iter()
        .filter(|p| {
            p.size[0] > 50.0 || free(&bays, &footprint([p.centre[0], p.centre[1]], p.size, p.yaw))
        })
        .collect();
    taken.extend(bays);
    place_traffic(&look, &mut rng, style, people, &mut objects, &mut taken);
    (
        Street {
            objects,
            props,
            look,
        },
        place.slot,
    )
}

/// A ground footprint: the rectangle an object stands on, 0.15 m larger all round.
pub(super) type Footprint = [[f64; 2]; 4];

pub(super) fn footprint(at: [f64; 2], size: Vec3, yaw: f64) -> Footprint {
    crate::geometry::ground::rectangle(at, size[0] + 0.3, size[1] + 0.3, yaw)
}

/// Whether `f` overlaps none of `taken` (a corner of one inside the other, or the centres).
fn free(taken: &[Footprint], f: &Footprint) -> bool {
    use crate::geometry::ground::inside;
    let centre = |r: &Footprint| [0, 1].map(|k| r.iter().map(|p| p[k]).sum::<f64>() / 4.0);
    taken.iter().all(|t| {
        !f.iter().any(|p| inside(*p, t))
            && !t.iter().any(|p| inside(*p, f))
            && !inside(centre(f), t)
            && !inside(centre(t), f)
    })
}

/// Parked rows along the kerbs, cars in the lanes (some turning), people on the pavements,
/// in groups and crossing, cyclists at the road's edge: all within ~22 m of the car.
fn place_traffic(
    look: &Look,
    rng: &mut Rng,
    style: Style,
    people: People,
    out: &mut Vec<Object>,
    taken: &mut Vec<Footprint>,
) {
    let yaw0 = look.axis[1].atan2(look.axis[0]);
    let add = |o: Object, taken: &mut Vec<Footprint>, out: &mut Vec<Object>| {
        let at = [o.centre[0], o.centre[1]];
        let f = footprint(at, o.size, o.yaw);
        let near = (at[0] - EGO_CENTRE[0]).hypot(at[1]) < 24.0;
        if near && free(taken, &f) {
            taken.push(f);
            out.push(o);
        }
    };
    // Parked rows (nose to tail, small gaps) on one or both sides.
    for side in [-1.0f64, 1.0] {
        if rng.next().is_multiple_of(3) {
            continue;
        }
        let v = side * (look.road_half - 1.15);
        let mut a = rng.uniform(-22.0, -15.0);
        while a < 22.0 {
            let id = out.len() as u16 + 1;
            let flip = if rng.next().is_multiple_of(5) {
                std::f64::consts::PI
            } else {
                0.0
            };
            let yaw = yaw0
                + flip
                + rng.uniform(-0.05, 0.05)
                + if side > 0.0 {
                    std::f64::consts::PI
                } else {
                    0.0
                };
            // The same draws twice: once to learn the car's length, once at its place.
            let l = vehicle(id, [0.0, 0.0], yaw, style, &mut rng.clone()).size[0];
            let o = vehicle(id, look.world(a + l / 2.0, v), yaw, style, rng);
            add(o, taken, out);
            a += l
                + rng.uniform(0.4, 2.5)
                + if rng.next().is_multiple_of(6) {
                    rng.uniform(3.0, 7.0)
                } else {
                    0.0
                };
        }
    }
    // Cars in the lanes, a few turning or at any angle (a car park).
    for _ in 0..(1 + rng.next() % 5) {
        let id = out.len() as u16 + 1;
        let lane = if rng.next().is_multiple_of(2) {
            -1.0
        } else {
            1.0
        };
        let v = lane * rng.uniform(1.2, (look.road_half - 2.4).max(1.3));
        let a = rng.uniform(-20.0, 20.0);
        let yaw = if rng.next().is_multiple_of(4) {
            any_heading(rng)
        } else {
            yaw0 + if lane > 0.0 {
                std::f64::consts::PI
            } else {
                0.0
            } + rng.uniform(-0.15, 0.15)
        };
        let o = vehicle(id, look.world(a, v), yaw, style, rng);
        add(o, taken, out);
    }
    // People: on the pavements, alone or in groups; some crossing; cyclists at the kerb.
    let n = 3 + rng.next() % 12;
    for _ in 0..n {
        let side = if rng.next().is_multiple_of(2) {
            -1.0
        } else {
            1.0
        };
        let crossing = rng.next().is_multiple_of(6);
        let v = if crossing {
            rng.uniform(-look.road_half, look.road_half)
        } else {
            side * (look.road_half + 0.15 + rng.uniform(0.3, look.pavement))
        };
        let a = rng.uniform(-18.0, 18.0);
        let group = if rng.next().is_multiple_of(4) {
            2 + rng.next() % 3
        } else {
            1
        };
        let heading = if crossing {
            yaw0 + side * std::f64::consts::FRAC_PI_2
        } else if rng.next().is_multiple_of(2) {
            yaw0
        } else {
            yaw0 + std::f64::consts::PI
        };
        for g in 0..group {
            let id = out.len() as u16 + 1;
            let at = look.world(
                a + g as f64 * rng.uniform(0.55, 0.9),
                v + rng.uniform(-0.4, 0.4),
            );
            let yaw = heading + rng.uniform(-0.4, 0.4);
            let o = match people {
                People::Simple => person(id, at, yaw, style, rng),
                People::Detailed => figure::person(id, at, yaw, style, rng),
            };
            add(o, taken, out);
        }
    }
}

/// Any heading. 6.28, not τ: the training sets of models/README.md were drawn with it.
#[allow(clippy::approx_constant)]
fn any_heading(rng: &mut Rng) -> f64 {
    rng.uniform(0.0, 6.28)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_lies_inside_its_objects_bounding_sphere() {
        for (k, style) in [Style::Sunny, Style::Dusk, Style::Random]
            .into_iter()
            .enumerate()
        {
            let people = [People::Simple, People::Detailed][k % 2];
            let s = street_scene(3, k as u64, style, false, people);
            assert!(!s.objects.is_empty());
            for o in s.objects.iter().chain(&s.props) {
                let (c, r) = o.bound;
                for p in &o.parts {
                    let (pc, pr) = p.sphere();
                    let d = [0, 1, 2].map(|i| pc[i] - c[i]);
                    let reach = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() + pr;
                    assert!(reach <= r + 1e-9, "{p:?} reaches {reach} of a bound {r}");
                }
            }
        }
    }
}
