//! `--draw`: the image with each detection's shape outlined and labelled, for a person to
//! check at a glance. Lines come from `imageproc`; labels use the `font8x8` bitmap font
//! (scaled ×2) so no font file has to ship.

use font8x8::UnicodeFonts;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_rect_mut, draw_line_segment_mut};
use imageproc::rect::Rect;

use crate::engine::detection::Detection;

const PALETTE: [[u8; 3]; 6] = [
    [255, 64, 64],
    [64, 200, 255],
    [255, 200, 0],
    [120, 255, 80],
    [255, 80, 255],
    [255, 140, 0],
];

/// The outline a detection is drawn with (its own representation's shape).
pub fn outline(d: &Detection) -> Vec<[f64; 2]> {
    d.shape().outline()
}

/// `s` in the font8x8 glyphs, each pixel drawn `scale`×`scale` (clipped to the image).
pub(crate) fn text(img: &mut RgbImage, x: i32, y: i32, s: &str, color: Rgb<u8>, scale: i32) {
    for (i, ch) in s.chars().enumerate() {
        let Some(glyph) = font8x8::BASIC_FONTS.get(ch) else {
            continue;
        };
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    let px = x + (i as i32 * 8 + col) * scale;
                    let py = y + row as i32 * scale;
                    draw_filled_rect_mut(
                        img,
                        Rect::at(px, py).of_size(scale as u32, scale as u32),
                        color,
                    );
                }
            }
        }
    }
}

/// Draws every detection onto `img`: a 2-pixel outline in the class colour and a label
/// "class score" on a filled tag at the top-left of its box.
pub fn draw_detections(img: &mut RgbImage, detections: &[Detection]) {
    for d in detections {
        let c = PALETTE[d.class_id % PALETTE.len()];
        let color = Rgb(c);
        let pts = outline(d);
        for i in 0..pts.len() {
            let p = pts[i];
            let q = pts[(i + 1) % pts.len()];
            for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)] {
                draw_line_segment_mut(
                    img,
                    ((p[0] + dx) as f32, (p[1] + dy) as f32),
                    ((q[0] + dx) as f32, (q[1] + dy) as f32),
                    color,
                );
            }
        }
        let label = format!("{} {:.2}", d.class, d.score);
        let (w, h) = (label.len() as u32 * 16 + 4, 20u32);
        let x = (d.bbox[0] as i32).clamp(0, img.width().saturating_sub(w) as i32);
        let y = (d.bbox[1] as i32 - h as i32).clamp(0, img.height().saturating_sub(h) as i32);
        draw_filled_rect_mut(img, Rect::at(x, y).of_size(w, h), color);
        text(img, x + 2, y + 2, &label, Rgb([0, 0, 0]), 2);
    }
}
