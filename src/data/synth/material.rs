//! The surfaces of the street styles (how each is lit: [`crate::data::synth::look`]).

/// A surface. Colours are linear-ish RGB in 0..1.
#[derive(Debug, Clone, Copy)]
pub enum Mat {
    /// Diffuse.
    Matte([f64; 3]),
    /// Car paint: diffuse with a highlight and some sky reflected (`gloss` 0..1).
    Paint { base: [f64; 3], gloss: f64 },
    /// Glass: dark, reflecting the sky more at grazing angles.
    Glass([f64; 3]),
    /// A window band on a car's cabin: glass between pillars of `paint`, the roof in paint.
    /// `x0`, `x1`: the cabin's ends along the car (world units along `axis`).
    Cabin {
        paint: [f64; 3],
        glass: [f64; 3],
        roof_z: f64,
        axis: [f64; 2],
        mid: [f64; 2],
        half: f64,
    },
    /// Lights, sign faces: bright whatever the sun.
    Glow([f64; 3]),
    /// A building's front: wall, windows in a grid, a shop band with a sign at street level.
    Facade {
        wall: [f64; 3],
        window: [f64; 3],
        sign: [f64; 3],
        bay: f64,
        floor: f64,
        seed: u64,
    },
    /// Leaves, hedges: mottled.
    Foliage([f64; 3]),
    /// Clothes: two colours in stripes or checks of `scale` m (0: plain `a`).
    Cloth {
        a: [f64; 3],
        b: [f64; 3],
        scale: f64,
    },
    /// A head: skin, with hair above `hair_z`.
    Head {
        skin: [f64; 3],
        hair: [f64; 3],
        hair_z: f64,
    },
}
