//! Camera image → model input: decode (JPEG/PNG) or take a raw frame (NV12, YUYV, UYVY, RGB8,
//! BGR8: [`raw`]), resize (stretch or letterbox, as the model declares), normalise into one
//! image's slot of the [N, 3, H, W] float tensor.
//!
//! Resizing is `fast_image_resize`'s convolution with a bilinear filter, which matches
//! Pillow's `Image.resize(..., BILINEAR)` (antialiased when shrinking); training code must
//! resize the same way.

use fast_image_resize::images::{Image, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};
use image::RgbImage;

use crate::engine::contract::{InputSpec, ResizeMode};
use crate::engine::error::{Error, Result};
use crate::engine::tiles::{self, Window};
use crate::geometry::shape::Transform;

mod decode;
mod raw;
mod yuv;

pub use decode::*;
pub use raw::{PixelFormat, RawLayout, nv12_of};

/// The resize a model input implies for an image of `width`×`height`: the size the image is
/// scaled to, where it is placed, and the transform from model pixels back to image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub scaled_width: u32,
    pub scaled_height: u32,
    pub left: u32,
    pub top: u32,
    /// Model-input pixels → original-image pixels.
    pub to_original: Transform,
}

pub fn placement(input: &InputSpec, width: u32, height: u32) -> Placement {
    placement_of(input, width as f64, height as f64)
}

/// [`placement`] for a region of `width`×`height` pixels that need not be whole (a window of
/// tiled detection, [`crate::engine::tiles`]).
pub fn placement_of(input: &InputSpec, width: f64, height: f64) -> Placement {
    let (mw, mh) = (input.width, input.height);
    let (sw, sh) = match input.resize {
        ResizeMode::Stretch => (mw, mh),
        ResizeMode::Letterbox => {
            let k = (mw as f64 / width).min(mh as f64 / height);
            (
                ((width * k).round() as u32).clamp(1, mw),
                ((height * k).round() as u32).clamp(1, mh),
            )
        }
    };
    let (left, top) = ((mw - sw) / 2, (mh - sh) / 2);
    let sx = width / sw as f64;
    let sy = height / sh as f64;
    Placement {
        scaled_width: sw,
        scaled_height: sh,
        left,
        top,
        to_original: Transform {
            sx,
            sy,
            ox: -(left as f64) * sx,
            oy: -(top as f64) * sy,
        },
    }
}

/// Reusable preprocessing state (the resizer and the raw frames' scratch images keep their
/// buffers between calls).
pub struct Preprocessor {
    input: InputSpec,
    resizer: Resizer,
    /// The CPU's vector unit, detected once (yuv.rs).
    arch: pulp::Arch,
    /// A raw frame box-reduced (yuv.rs), and then resized to the input (raw.rs).
    reduced: Vec<u8>,
    resized: Vec<u8>,
    /// lut[c][v] = (v / 255 − mean[c]) / std[c]
    lut: [[f32; 256]; 3],
    /// The same as scale, offset: lut[c][v] = v · norm[c][0] + norm[c][1].
    norm: [[f32; 2]; 3],
    pad: [f32; 3],
}

impl Preprocessor {
    pub fn new(input: &InputSpec) -> Self {
        let mut lut = [[0.0f32; 256]; 3];
        for (c, table) in lut.iter_mut().enumerate() {
            for (v, out) in table.iter_mut().enumerate() {
                *out = (v as f32 / 255.0 - input.mean[c]) / input.std[c];
            }
        }
        let pad = std::array::from_fn(|c| (input.pad_value - input.mean[c]) / input.std[c]);
        Preprocessor {
            input: input.clone(),
            resizer: Resizer::new(),
            arch: pulp::Arch::new(),
            reduced: Vec::new(),
            resized: Vec::new(),
            lut,
            norm: std::array::from_fn(|c| {
                let s = input.std[c];
                [1.0 / (255.0 * s), -input.mean[c] / s]
            }),
            pad,
        }
    }

    /// The model input this prepares for.
    pub fn input(&self) -> &InputSpec {
        &self.input
    }

    /// Number of floats one image takes in the batch tensor (3·H·W).
    pub fn slot_len(&self) -> usize {
        3 * self.input.width as usize * self.input.height as usize
    }

    /// Resizes and normalises `img` into `out` (one image's slot, CHW) and returns the
    /// placement whose transform maps detections back to `img`'s pixels.
    pub fn run(&mut self, img: &RgbImage, out: &mut [f32]) -> Result<Placement> {
        self.run_as(img, img.width(), img.height(), out)
    }

    /// [`Preprocessor::run`] for an image that stands for a `width`×`height` original (decoded
    /// at a reduced scale): the placement maps detections to the original's pixels.
    pub fn run_as(
        &mut self,
        img: &RgbImage,
        width: u32,
        height: u32,
        out: &mut [f32],
    ) -> Result<Placement> {
        self.run_window(img, width, height, &Window::whole(width, height), out)
    }

    /// [`Preprocessor::run_as`] for one window of the `width`×`height` original (in its
    /// pixels): only that part of `img` is resized into `out`, and the placement maps model
    /// pixels to the original's.
    pub fn run_window(
        &mut self,
        img: &RgbImage,
        width: u32,
        height: u32,
        window: &Window,
        out: &mut [f32],
    ) -> Result<Placement> {
        let (mw, mh) = (self.input.width as usize, self.input.height as usize);
        if out.len() != 3 * mw * mh {
            return Err(Error::Inference(format!(
                "tensor slot has {} floats, need {}",
                out.len(),
                3 * mw * mh
            )));
        }
        let mut p = placement_of(&self.input, window.width, window.height);
        p.to_original = tiles::to_frame(&p.to_original, window);
        let src = ImageRef::new(img.width(), img.height(), img.as_raw(), PixelType::U8x3)
            .map_err(|e| Error::InvalidImage(format!("image buffer: {e}")))?;
        let mut dst = Image::new(p.scaled_width, p.scaled_height, PixelType::U8x3);
        let mut opts =
            ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear));
        if *window != Window::whole(width, height) {
            // The window in `img`'s pixels (it may be decoded at a reduced scale).
            let (kx, ky) = (
                img.width() as f64 / width as f64,
                img.height() as f64 / height as f64,
            );
            opts = opts.crop(
                window.x * kx,
                window.y * ky,
                window.width * kx,
                window.height * ky,
            );
        }
        self.resizer
            .resize(&src, &mut dst, &opts)
            .map_err(|e| Error::InvalidImage(format!("resize failed: {e}")))?;
        self.write_slot(&p, dst.buffer(), out);
        Ok(p)
    }

    /// Writes `p.scaled_width`×`p.scaled_height` RGB pixels into `out` (CHW, normalised), at the
    /// placement's offset, with the padding value around them (letterbox).
    fn write_slot(&self, p: &Placement, rgb: &[u8], out: &mut [f32]) {
        self.write_rows(p, rgb, 3, out, |px, [r, g, b]| {
            for (i, px) in px.chunks_exact(3).enumerate() {
                r[i] = self.lut[0][px[0] as usize];
                g[i] = self.lut[1][px[1] as usize];
                b[i] = self.lut[2][px[2] as usize];
            }
        });
    }

    /// [`Preprocessor::write_slot`] for packed Y, U, V, 0 pixels (raw frames): converted to RGB
    /// in the same pass (yuv.rs).
    fn write_slot_yuvx(&self, p: &Placement, px: &[u8], out: &mut [f32]) {
        self.write_rows(p, px, 4, out, |px, planes| {
            yuv::yuvx_to_planes(self.arch, px, self.norm, planes)
        });
    }

    /// The placement's part of `out` (with the padding value around it), row by row: `write`
    /// gets each row of `px` (pixels of `size` bytes) and that row of the R, G and B planes.
    fn write_rows(
        &self,
        p: &Placement,
        px: &[u8],
        size: usize,
        out: &mut [f32],
        write: impl Fn(&[u8], [&mut [f32]; 3]),
    ) {
        let (mw, mh) = (self.input.width as usize, self.input.height as usize);
        let plane = mw * mh;
        let (r, rest) = out.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        if p.scaled_width as usize != mw || p.scaled_height as usize != mh {
            r.fill(self.pad[0]);
            g.fill(self.pad[1]);
            b.fill(self.pad[2]);
        }
        let sw = p.scaled_width as usize;
        for (row, px_row) in px.chunks_exact(sw * size).enumerate() {
            let start = (row + p.top as usize) * mw + p.left as usize;
            let span = start..start + sw;
            write(
                px_row,
                [&mut r[span.clone()], &mut g[span.clone()], &mut b[span]],
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::ImageFormat;
    use std::io::Cursor;

    fn input(resize: ResizeMode) -> InputSpec {
        InputSpec {
            name: "images".into(),
            width: 96,
            height: 64,
            resize,
            mean: [0.5, 0.5, 0.5],
            std: [0.25, 0.5, 1.0],
            pad_value: 0.5,
        }
    }

    #[test]
    fn a_window_is_resized_as_its_crop_would_be_and_maps_back_into_the_frame() {
        let img = RgbImage::from_fn(400, 300, |x, y| {
            image::Rgb([
                (x * 7 % 251) as u8,
                (y * 13 % 251) as u8,
                ((x + y) % 256) as u8,
            ])
        });
        let (x, y, w, h) = (120u32, 60u32, 192u32, 128u32);
        let crop = image::imageops::crop_imm(&img, x, y, w, h).to_image();
        for resize in [ResizeMode::Stretch, ResizeMode::Letterbox] {
            let mut pre = Preprocessor::new(&input(resize));
            let mut a = vec![0.0; pre.slot_len()];
            let mut b = vec![0.0; pre.slot_len()];
            let window = Window {
                x: x as f64,
                y: y as f64,
                width: w as f64,
                height: h as f64,
                inner: [true; 4],
            };
            let p = pre.run_window(&img, 400, 300, &window, &mut a).unwrap();
            let q = pre.run(&crop, &mut b).unwrap();
            // The same pixels but at the window's border, where the resize filter of the window
            // also reads the frame just outside it (the crop's resize cannot).
            let (mw, mh) = (96, 64);
            for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                let (col, row) = (i % mw, (i / mw) % mh);
                if col == 0 || row == 0 || col == mw - 1 || row == mh - 1 {
                    assert!((x - y).abs() < 0.1, "{resize:?} border {i}: {x} vs {y}");
                } else {
                    assert_eq!(x, y, "{resize:?} {i}");
                }
            }
            // Model pixel (0, 0) is the window's corner in the frame; the far corner its other.
            let t = p.to_original;
            let far = [
                (p.left + p.scaled_width) as f64,
                (p.top + p.scaled_height) as f64,
            ];
            let near = [p.left as f64, p.top as f64];
            assert_eq!(t.apply(near), [x as f64, y as f64]);
            assert_eq!(t.apply(far), [(x + w) as f64, (y + h) as f64]);
            assert_eq!(t.sx, q.to_original.sx);
        }
    }

    #[test]
    fn stretch_maps_each_axis() {
        let p = placement(&input(ResizeMode::Stretch), 192, 96);
        assert_eq!(
            p.to_original,
            Transform {
                sx: 2.0,
                sy: 1.5,
                ox: 0.0,
                oy: 0.0
            }
        );
    }

    #[test]
    fn letterbox_centres_and_pads() {
        // 300x100 into 96x64: scale 0.32 -> 96x32, 16 rows of padding above.
        let p = placement(&input(ResizeMode::Letterbox), 300, 100);
        assert_eq!(
            (p.scaled_width, p.scaled_height, p.left, p.top),
            (96, 32, 0, 16)
        );
        let corner = p.to_original.apply([0.0, 16.0]);
        assert_eq!(corner, [0.0, 0.0]);
        let far = p.to_original.apply([96.0, 48.0]);
        assert!((far[0] - 300.0).abs() < 1e-9 && (far[1] - 100.0).abs() < 1e-9);
        let mut pre = Preprocessor::new(&input(ResizeMode::Letterbox));
        let img = RgbImage::from_pixel(300, 100, image::Rgb([255, 0, 128]));
        let mut out = vec![f32::NAN; pre.slot_len()];
        pre.run(&img, &mut out).unwrap();
        let plane = 96 * 64;
        // Padding row: (0.5 - 0.5) / std = 0; image row: (1 - 0.5) / 0.25 = 2 in red.
        assert_eq!(out[0], 0.0);
        assert_eq!(out[20 * 96 + 5], 2.0);
        assert_eq!(out[plane + 20 * 96 + 5], -1.0);
        assert!(out.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn bad_bytes_are_refused_with_a_reason() {
        let e = decode_image(b"hello world, not an image", DEFAULT_LIMITS).unwrap_err();
        assert_eq!(e.code(), "invalid_image");
        // PNG headers declaring huge sizes and no data: refused before any decoding, by the
        // side limit or by the pixel limit.
        let header_only = |w: u32, h: u32| {
            let mut ihdr = b"IHDR".to_vec();
            ihdr.extend_from_slice(&w.to_be_bytes());
            ihdr.extend_from_slice(&h.to_be_bytes());
            ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
            let mut png = b"\x89PNG\r\n\x1a\n\x00\x00\x00\x0d".to_vec();
            png.extend_from_slice(&ihdr);
            png.extend_from_slice(&crc32(&ihdr).to_be_bytes());
            // An empty IDAT: the decoder reads the header up to the first image data.
            png.extend_from_slice(&[0, 0, 0, 0]);
            png.extend_from_slice(b"IDAT");
            png.extend_from_slice(&crc32(b"IDAT").to_be_bytes());
            png
        };
        for (w, h) in [(100_000, 100_000), (4_000_000, 16), (16, 8193)] {
            let e = decode_image(&header_only(w, h), DEFAULT_LIMITS).unwrap_err();
            assert!(matches!(e, Error::ImageSideTooLong { .. }), "{w}x{h}: {e}");
            assert_eq!(e.code(), "image_too_large");
        }
        let e = decode_image(&header_only(8000, 8000), DEFAULT_LIMITS).unwrap_err();
        assert!(matches!(e, Error::ImageTooLarge { .. }), "{e}");
    }

    #[test]
    fn truncated_images_are_refused_trailing_bytes_are_not() {
        let img = RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 7]));
        for format in [ImageFormat::Jpeg, ImageFormat::Png] {
            let mut buf = Cursor::new(Vec::new());
            img.write_to(&mut buf, format).unwrap();
            let bytes = buf.into_inner();
            assert!(decode_image(&bytes, DEFAULT_LIMITS).is_ok());
            let mut padded = bytes.clone();
            padded.extend_from_slice(&[0; 16]);
            if format == ImageFormat::Jpeg {
                assert!(decode_image(&padded, DEFAULT_LIMITS).is_ok());
            }
            // A PNG cut inside its final IEND chunk still holds every pixel; a JPEG cut there
            // has lost its end marker.
            let mut cuts = vec![bytes.len() / 4, bytes.len() / 2];
            if format == ImageFormat::Jpeg {
                cuts.push(bytes.len() - 2);
            }
            for keep in cuts {
                let e = decode_image(&bytes[..keep], DEFAULT_LIMITS).err();
                let code = e.as_ref().map(Error::code);
                assert_eq!(
                    code,
                    Some("invalid_image"),
                    "{format:?} cut at {keep}: {e:?}"
                );
            }
        }
    }

    /// A progressive JPEG with its last scan repeated until it has `scans` scans (libjpeg
    /// decodes such a file with a warning, one pass over every block per scan).
    fn with_scans(jpeg: &[u8], scans: usize) -> Vec<u8> {
        let last = memchr::memmem::rfind(jpeg, &[0xFF, 0xDA]).unwrap();
        let end = memchr::memmem::rfind(jpeg, &[0xFF, 0xD9]).unwrap();
        let have = memchr::memmem::find_iter(jpeg, &[0xFF, 0xDA]).count();
        let mut out = jpeg[..end].to_vec();
        for _ in have..scans {
            out.extend_from_slice(&jpeg[last..end]);
        }
        out.extend_from_slice(&jpeg[end..]);
        out
    }

    #[test]
    fn a_jpeg_of_more_scans_than_encoders_write_is_refused_from_its_markers() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/progressive_160x121.jpg"
        );
        let jpeg = std::fs::read(path).unwrap();
        let img = decode_image(&jpeg, DEFAULT_LIMITS).unwrap();
        assert_eq!(img.dimensions(), (160, 121));
        let scans_refused = |b: &[u8]| {
            decode_image(b, DEFAULT_LIMITS)
                .err()
                .is_some_and(|e| e.to_string().contains("scans; at most 100"))
        };
        assert!(!scans_refused(&jpeg));
        assert!(!scans_refused(&with_scans(&jpeg, MAX_JPEG_SCANS)));
        let many = with_scans(&jpeg, MAX_JPEG_SCANS + 1);
        assert!(scans_refused(&many));
        let e = decode_image(&many, DEFAULT_LIMITS).unwrap_err();
        assert_eq!(e.code(), "invalid_image");
        assert!(e.to_string().contains("has 101 scans"), "{e}");
    }

    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for b in data {
            c ^= *b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    fn sample() -> Vec<u8> {
        std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/synth_fv_1280x966.jpg"
        ))
        .unwrap()
    }

    #[test]
    fn jpegs_decode_at_the_smallest_dct_scale_that_covers_the_input() {
        let jpeg = sample();
        let mut inp = input(ResizeMode::Stretch);
        for ((w, h), got) in [
            ((272, 144), (320, 242)),  // 1/4
            ((160, 121), (160, 121)),  // 1/8 exactly covers it
            ((161, 121), (320, 242)),  // one pixel more: 1/4
            ((544, 288), (640, 483)),  // 1/2
            ((700, 288), (1280, 966)), // none: full size
        ] {
            (inp.width, inp.height) = (w, h);
            let d = decode_for(&jpeg, DEFAULT_LIMITS, &inp, true).unwrap();
            assert_eq!(d.image.dimensions(), got, "for {w}x{h}");
            assert_eq!((d.width, d.height), (1280, 966), "the original's size");
            let full = decode_for(&jpeg, DEFAULT_LIMITS, &inp, false).unwrap();
            assert_eq!(full.image.dimensions(), (1280, 966));
        }
        // Letterbox: the scaled image, not the whole input, must be covered.
        let mut lb = input(ResizeMode::Letterbox);
        (lb.width, lb.height) = (320, 320);
        let d = decode_for(&jpeg, DEFAULT_LIMITS, &lb, true).unwrap();
        assert_eq!(d.image.dimensions(), (320, 242));
        // PNGs have no DCT: full size.
        let png = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/white.png"
        ))
        .unwrap();
        let d = decode_for(&png, DEFAULT_LIMITS, &inp, true).unwrap();
        assert_eq!(d.image.dimensions(), (d.width, d.height));
    }

    #[test]
    fn a_scaled_decode_feeds_the_model_nearly_the_same_pixels() {
        let jpeg = sample();
        let mut inp = input(ResizeMode::Stretch);
        (inp.width, inp.height) = (272, 144);
        let mut pre = Preprocessor::new(&inp);
        let mut run = |dct| {
            let d = decode_for(&jpeg, DEFAULT_LIMITS, &inp, dct).unwrap();
            let mut out = vec![0.0f32; pre.slot_len()];
            let p = pre.run_as(&d.image, d.width, d.height, &mut out).unwrap();
            (out, p)
        };
        let ((a, pa), (b, pb)) = (run(false), run(true));
        assert_eq!(pa, pb, "the same mapping back to the original");
        // In grey levels: the normalised values times std · 255.
        let diff: Vec<f32> = a
            .iter()
            .zip(&b)
            .enumerate()
            .map(|(i, (x, y))| (x - y).abs() * inp.std[i / (272 * 144)] * 255.0)
            .collect();
        let mean = diff.iter().sum::<f32>() / diff.len() as f32;
        let max = diff.iter().cloned().fold(0.0, f32::max);
        eprintln!("scaled vs full decode: mean {mean:.3}, max {max:.1} grey levels");
        assert!(
            mean < 3.0 && max < 64.0,
            "mean {mean} max {max} grey levels"
        );
    }
}
