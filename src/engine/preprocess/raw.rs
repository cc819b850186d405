//! Raw camera frames (no JPEG): NV12, YUYV, UYVY, RGB8, BGR8 buffers as a camera's ISP hands
//! them over, checked against their declared layout and turned straight into the model input.
//!
//! Layouts (`stride` = bytes from one row to the next of the first plane; 0 = packed rows):
//! - **NV12**: a Y plane of `height` rows, then an interleaved UV plane of `height / 2` rows
//!   with the same stride (`width / 2` U, V pairs). Width and height must be even.
//! - **YUYV** / **UYVY**: packed 4:2:2, `2 · width` bytes a row (Y0 U Y1 V / U Y0 V Y1).
//!   Width must be even.
//! - **RGB8** / **BGR8**: `3 · width` bytes a row.
//!
//! The buffer must be exactly `stride · rows` bytes (NV12: `stride · height · 3 / 2`), and every
//! size is checked before anything is read. YUV is BT.601 limited range (Y 16–235), as OpenCV's
//! `COLOR_YUV2RGB_NV12` and most camera ISPs' video output.
//!
//! No full-size RGB image is made for the YUV formats. Shrunk by 2 or more, they are
//! box-averaged first into one small Y, U, V image (`yuv.rs`), which is resized as one
//! four-channel image; otherwise (or with `reduce` off) YUYV and UYVY are split into a luma
//! and a chroma plane (their one copy), the luma and chroma planes are each resized to the
//! model's input size (`fast_image_resize`'s bilinear convolution, as for decoded images). The
//! colour conversion runs on the small image. Conversion is affine, so converting after
//! resizing equals converting before, up to rounding and the clamp of out-of-range colours
//! (the cross-check against OpenCV + Pillow states the difference).

use fast_image_resize::images::{Image, ImageRef};
use fast_image_resize::{FilterType, PixelType, ResizeAlg, ResizeOptions, Resizer};

use crate::engine::error::{Error, Result};
use crate::engine::preprocess::yuv::{Yuv, box_factor, box_reduce, planes_to_rgb};
use crate::engine::preprocess::{ImageLimits, Placement, Preprocessor, placement};

/// A raw frame's pixel format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    Nv12,
    Yuyv,
    Uyvy,
    Rgb8,
    Bgr8,
}

impl PixelFormat {
    pub const ALL: [PixelFormat; 5] = [
        PixelFormat::Nv12,
        PixelFormat::Yuyv,
        PixelFormat::Uyvy,
        PixelFormat::Rgb8,
        PixelFormat::Bgr8,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            PixelFormat::Nv12 => "NV12",
            PixelFormat::Yuyv => "YUYV",
            PixelFormat::Uyvy => "UYVY",
            PixelFormat::Rgb8 => "RGB8",
            PixelFormat::Bgr8 => "BGR8",
        }
    }

    /// Parses a format name, any case (`nv12`, `NV12`, …).
    pub fn parse(s: &str) -> Result<PixelFormat> {
        PixelFormat::ALL
            .into_iter()
            .find(|f| f.as_str().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                Error::InvalidImage(format!(
                    "unknown pixel format {:?}; expected one of NV12, YUYV, UYVY, RGB8, BGR8",
                    s.chars().take(32).collect::<String>()
                ))
            })
    }

    /// Bytes of one row of `width` pixels in the first plane.
    fn row_bytes(self, width: u64) -> u64 {
        match self {
            PixelFormat::Nv12 => width,
            PixelFormat::Yuyv | PixelFormat::Uyvy => 2 * width,
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3 * width,
        }
    }
}

/// How a raw frame's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawLayout {
    pub format: PixelFormat,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next of the first plane; 0 = packed.
    pub stride: u32,
}

impl RawLayout {
    /// The stride in use (the packed row size when `stride` is 0).
    pub fn row_stride(&self) -> u64 {
        if self.stride == 0 {
            self.format.row_bytes(self.width as u64)
        } else {
            self.stride as u64
        }
    }

    /// The exact buffer size this layout needs.
    pub fn byte_len(&self) -> u64 {
        let rows = self.height as u64;
        let rows = match self.format {
            PixelFormat::Nv12 => rows + rows / 2,
            _ => rows,
        };
        self.row_stride() * rows
    }

    /// Checks the layout against the limits and a buffer of `len` bytes, before anything is
    /// read: sizes, even sides where chroma is subsampled, the stride, the buffer's length.
    pub fn check(&self, len: usize, limits: ImageLimits) -> Result<()> {
        let (f, w, h) = (self.format.as_str(), self.width, self.height);
        if w == 0 || h == 0 {
            return Err(Error::InvalidImage(format!(
                "{f} frame is {w}x{h}: width and height must be positive"
            )));
        }
        if w > limits.max_side || h > limits.max_side {
            return Err(Error::ImageSideTooLong {
                width: w,
                height: h,
                max_side: limits.max_side,
            });
        }
        if w as u64 * h as u64 > limits.max_pixels {
            return Err(Error::ImageTooLarge {
                width: w,
                height: h,
                max_pixels: limits.max_pixels,
            });
        }
        match self.format {
            PixelFormat::Nv12 if w % 2 == 1 || h % 2 == 1 => {
                return Err(Error::InvalidImage(format!(
                    "NV12 frame is {w}x{h}: its chroma is subsampled 2x2, so width and height must be even"
                )));
            }
            PixelFormat::Yuyv | PixelFormat::Uyvy if w % 2 == 1 => {
                return Err(Error::InvalidImage(format!(
                    "{f} frame is {w}x{h}: its chroma is subsampled 2x1, so the width must be even"
                )));
            }
            _ => {}
        }
        let need_row = self.format.row_bytes(w as u64);
        if self.stride != 0 && (self.stride as u64) < need_row {
            return Err(Error::InvalidImage(format!(
                "{f} frame {w}x{h}: stride {} is shorter than a row ({need_row} bytes)",
                self.stride
            )));
        }
        if self.format == PixelFormat::Nv12 && self.row_stride() % 2 == 1 {
            return Err(Error::InvalidImage(format!(
                "NV12 frame {w}x{h}: stride {} is odd; the UV plane's pairs need an even stride",
                self.stride
            )));
        }
        let want = self.byte_len();
        if len as u64 != want {
            return Err(Error::InvalidImage(format!(
                "{f} frame {w}x{h} with stride {} needs {want} bytes, the buffer has {len}",
                self.row_stride()
            )));
        }
        Ok(())
    }
}

/// An RGB image as the NV12 frame a camera would hand over (BT.601 limited range, chroma
/// averaged over each 2×2 block; an odd last row or column is dropped): for benchmarks and
/// tests that need camera frames.
pub fn nv12_of(rgb: &image::RgbImage) -> (RawLayout, Vec<u8>) {
    let (w, h) = (rgb.width() as usize & !1, rgb.height() as usize & !1);
    let px = |x: usize, y: usize| rgb.get_pixel(x as u32, y as u32).0.map(f32::from);
    let mut data = Vec::with_capacity(w * h * 3 / 2);
    for y in 0..h {
        for x in 0..w {
            let [r, g, b] = px(x, y);
            data.push((16.0 + 0.257 * r + 0.504 * g + 0.098 * b).round() as u8);
        }
    }
    for y in (0..h).step_by(2) {
        for x in (0..w).step_by(2) {
            let q = [px(x, y), px(x + 1, y), px(x, y + 1), px(x + 1, y + 1)];
            let [r, g, b] = [0, 1, 2].map(|c| q.iter().map(|p| p[c]).sum::<f32>() / 4.0);
            data.push((128.0 - 0.148 * r - 0.291 * g + 0.439 * b).round() as u8);
            data.push((128.0 + 0.439 * r - 0.368 * g - 0.071 * b).round() as u8);
        }
    }
    let layout = RawLayout {
        format: PixelFormat::Nv12,
        width: w as u32,
        height: h as u32,
        stride: 0,
    };
    (layout, data)
}

impl Preprocessor {
    /// Resizes, converts and normalises a raw frame (checked with [`RawLayout::check`]) into
    /// `out` (one image's slot, CHW); returns the placement that maps detections back to the
    /// frame's pixels. `reduce`: shrink YUV frames through a box reduction first (yuv.rs; the
    /// raw frames' counterpart of JPEG DCT scaling), else resize their full-size planes.
    pub fn run_raw(
        &mut self,
        layout: &RawLayout,
        data: &[u8],
        limits: ImageLimits,
        reduce: bool,
        out: &mut [f32],
    ) -> Result<Placement> {
        layout.check(data.len(), limits)?;
        let input = self.input().clone();
        let (mw, mh) = (input.width as usize, input.height as usize);
        if out.len() != 3 * mw * mh {
            return Err(Error::Inference(format!(
                "tensor slot has {} floats, need {}",
                out.len(),
                3 * mw * mh
            )));
        }
        let p = placement(&input, layout.width, layout.height);
        let (sw, sh) = (p.scaled_width, p.scaled_height);
        let (w, h, stride) = (layout.width, layout.height, layout.row_stride() as u32);
        let yuv = match layout.format {
            PixelFormat::Nv12 => Some(Yuv::Nv12),
            PixelFormat::Yuyv => Some(Yuv::Packed422([0, 1, 2, 3])),
            PixelFormat::Uyvy => Some(Yuv::Packed422([1, 0, 3, 2])),
            _ => None,
        };
        let k = box_factor(w, h, sw, sh);
        if let (Some(yuv), true) = (yuv, reduce && k > 1) {
            // Box-averaged by k first (yuv.rs), then resized as one four-channel image.
            let (fw, fh, st) = (w as usize, h as usize, stride as usize);
            box_reduce(
                self.arch,
                data,
                yuv,
                fw,
                fh,
                st,
                k as usize,
                &mut self.reduced,
            );
            let (rw, rh) = (w / k, h / k);
            let src = (&self.reduced[..], rw, rh, rw);
            resize_into(
                &mut self.resizer,
                PixelType::U8x4,
                src,
                sw,
                sh,
                &mut self.resized,
            )?;
            self.write_slot_yuvx(&p, &self.resized, out);
            return Ok(p);
        }
        let rgb = self.raw_rgb(layout, data, sw, sh)?;
        self.write_slot(&p, &rgb, out);
        Ok(p)
    }

    /// A raw frame as a full-size RGB image (for tiled detection, whose windows are cut from
    /// it as from a decoded JPEG); `limits` are checked first, before anything is allocated.
    pub fn raw_image(
        &mut self,
        layout: &RawLayout,
        data: &[u8],
        limits: ImageLimits,
    ) -> Result<image::RgbImage> {
        layout.check(data.len(), limits)?;
        let (w, h) = (layout.width, layout.height);
        let rgb = self.raw_rgb(layout, data, w, h)?;
        image::RgbImage::from_raw(w, h, rgb)
            .ok_or_else(|| Error::Inference(format!("raw frame: no {w}x{h} RGB image")))
    }

    /// The frame's pixels resized to `sw`×`sh`, RGB, sw·sh·3 bytes (`layout` checked).
    fn raw_rgb(&mut self, layout: &RawLayout, data: &[u8], sw: u32, sh: u32) -> Result<Vec<u8>> {
        let (w, h, stride) = (layout.width, layout.height, layout.row_stride() as u32);
        Ok(match layout.format {
            PixelFormat::Nv12 => {
                let (y_plane, uv_plane) = data.split_at((stride * h) as usize);
                let y = resize(
                    &mut self.resizer,
                    PixelType::U8,
                    y_plane,
                    stride,
                    h,
                    w,
                    sw,
                    sh,
                )?;
                let uv = resize(
                    &mut self.resizer,
                    PixelType::U8x2,
                    uv_plane,
                    stride / 2,
                    h / 2,
                    w / 2,
                    sw,
                    sh,
                )?;
                planes_to_rgb(&y, &uv)
            }
            PixelFormat::Yuyv | PixelFormat::Uyvy => {
                // Split into a full-width luma plane and a half-width chroma plane (the one
                // copy these formats need), then as NV12 with chroma at full height.
                let (y0, u, y1, v) = if layout.format == PixelFormat::Yuyv {
                    (0, 1, 2, 3)
                } else {
                    (1, 0, 3, 2)
                };
                let cw = (w / 2) as usize;
                let (mut luma, mut chroma) = (
                    vec![0u8; 2 * cw * h as usize],
                    vec![0u8; 2 * cw * h as usize],
                );
                for (r, row) in data.chunks(stride as usize).take(h as usize).enumerate() {
                    let (l, c) = (
                        &mut luma[r * 2 * cw..(r + 1) * 2 * cw],
                        &mut chroma[r * 2 * cw..(r + 1) * 2 * cw],
                    );
                    for (k, q) in row[..4 * cw].chunks_exact(4).enumerate() {
                        l[2 * k] = q[y0];
                        l[2 * k + 1] = q[y1];
                        c[2 * k] = q[u];
                        c[2 * k + 1] = q[v];
                    }
                }
                let y = resize(&mut self.resizer, PixelType::U8, &luma, w, h, w, sw, sh)?;
                let uv = resize(
                    &mut self.resizer,
                    PixelType::U8x2,
                    &chroma,
                    w / 2,
                    h,
                    w / 2,
                    sw,
                    sh,
                )?;
                planes_to_rgb(&y, &uv)
            }
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => {
                let mut px = resize(
                    &mut self.resizer,
                    PixelType::U8x3,
                    data,
                    stride / 3,
                    h,
                    w,
                    sw,
                    sh,
                )?;
                if layout.format == PixelFormat::Bgr8 {
                    px.chunks_exact_mut(3).for_each(|c| c.swap(0, 2));
                }
                px
            }
        })
    }
}

/// Resizes the `width`×`height` top-left part of an image whose rows hold `row_pixels` pixels
/// of `pixel` to `sw`×`sh`.
#[allow(clippy::too_many_arguments)]
fn resize(
    resizer: &mut Resizer,
    pixel: PixelType,
    data: &[u8],
    row_pixels: u32,
    height: u32,
    width: u32,
    sw: u32,
    sh: u32,
) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    resize_into(
        resizer,
        pixel,
        (data, row_pixels, height, width),
        sw,
        sh,
        &mut out,
    )?;
    Ok(out)
}

/// [`resize`] of `(data, row_pixels, height, width)` into `out`, whose memory is reused. Rows
/// with padding (a stride wider than `width` pixels, or not a whole number of pixels: an RGB
/// row padded to 64 bytes) are packed first: the resizer's filter reads the pixels next to a
/// crop box where the image has them, so the padding would bleed into the right edge.
fn resize_into(
    resizer: &mut Resizer,
    pixel: PixelType,
    (data, row_pixels, height, width): (&[u8], u32, u32, u32),
    sw: u32,
    sh: u32,
    out: &mut Vec<u8>,
) -> Result<()> {
    let size = pixel.size() as u32;
    let bytes_per_row = (data.len() as u32).checked_div(height).unwrap_or(0);
    let packed;
    let (src_bytes, src_row) = if row_pixels == width && row_pixels * size == bytes_per_row {
        (&data[..(bytes_per_row * height) as usize], row_pixels)
    } else {
        let row = (width * size) as usize;
        packed = data
            .chunks(bytes_per_row as usize)
            .take(height as usize)
            .flat_map(|r| &r[..row])
            .copied()
            .collect::<Vec<u8>>();
        (&packed[..], width)
    };
    let src = ImageRef::new(src_row, height, src_bytes, pixel)
        .map_err(|e| Error::InvalidImage(format!("raw frame buffer: {e}")))?;
    let mut buf = std::mem::take(out);
    buf.clear();
    buf.resize((sw * sh * size) as usize, 0);
    let mut dst = Image::from_vec_u8(sw, sh, buf, pixel)
        .map_err(|e| Error::InvalidImage(format!("resize target: {e}")))?;
    let opts = ResizeOptions::new()
        .resize_alg(ResizeAlg::Convolution(FilterType::Bilinear))
        // The fourth byte of a U8x4 pixel is padding (yuv.rs), not alpha.
        .use_alpha(false)
        .crop(0.0, 0.0, width as f64, height as f64);
    resizer
        .resize(&src, &mut dst, &opts)
        .map_err(|e| Error::InvalidImage(format!("resize failed: {e}")))?;
    *out = dst.into_vec();
    Ok(())
}

#[cfg(test)]
#[path = "raw_tests.rs"]
mod tests;
