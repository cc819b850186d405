//! Decoding: the image's header checked against the limits before any pixel is decoded,
//! JPEGs through libjpeg-turbo (at a reduced DCT scale when the model input is much smaller),
//! PNGs through the `image` crate.

use std::io::Cursor;

use image::{ImageFormat, ImageReader, RgbImage};

use crate::engine::contract::InputSpec;
use crate::engine::error::{Error, Result};

use super::placement;

/// Default pixel limit: 20 MiP (21 MP), above any automotive camera (1280×966 to 20 MP), far
/// below a decompression bomb.
pub const DEFAULT_MAX_PIXELS: u64 = 20 * 1024 * 1024;

/// Default limit on each side: 8192 pixels. Without it a 4,000,000×16 image passes the pixel
/// limit and costs seconds of resizing and mask work per detection column.
pub const DEFAULT_MAX_SIDE: u32 = 8192;

/// What an image may declare in its header before any pixel is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageLimits {
    pub max_pixels: u64,
    pub max_side: u32,
}

pub const DEFAULT_LIMITS: ImageLimits = ImageLimits {
    max_pixels: DEFAULT_MAX_PIXELS,
    max_side: DEFAULT_MAX_SIDE,
};

impl Default for ImageLimits {
    fn default() -> Self {
        DEFAULT_LIMITS
    }
}

/// Decodes a JPEG or PNG image to RGB. The header is read first: an image that declares more
/// than the limits allow is refused before its pixels are decoded.
pub fn decode_image(bytes: &[u8], limits: ImageLimits) -> Result<RgbImage> {
    let (format, width, height) = header(bytes, limits)?;
    decode_at(bytes, format, width, height, 1)
}

/// A decoded camera image and the size of the original it stands for: the same as the
/// image's, unless the JPEG was decoded at a reduced DCT scale.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub image: RgbImage,
    pub width: u32,
    pub height: u32,
}

/// Decodes for a model input: a JPEG is decoded at the smallest DCT scale (1/8, 1/4 or 1/2)
/// that still gives at least as many pixels as the model's resized image in both axes, which
/// skips most of the inverse DCT and colour conversion; the resize then goes on from there.
/// PNGs, and JPEGs no scale fits, are decoded at full size. `dct_scaling: false` always
/// decodes at full size.
pub fn decode_for(
    bytes: &[u8],
    limits: ImageLimits,
    input: &InputSpec,
    dct_scaling: bool,
) -> Result<Decoded> {
    let (format, width, height) = header(bytes, limits)?;
    let p = placement(input, width, height);
    let denom = [8u32, 4, 2]
        .into_iter()
        .find(|d| width.div_ceil(*d) >= p.scaled_width && height.div_ceil(*d) >= p.scaled_height)
        .filter(|_| dct_scaling)
        .unwrap_or(1);
    Ok(Decoded {
        image: decode_at(bytes, format, width, height, denom)?,
        width,
        height,
    })
}

/// A JPEG goes to libjpeg-turbo at 1/`denom` of its size (at full size too: it decodes this
/// project's 1280×966 sample in 6.9 ms where the `image` crate's decoder takes 9.6); what
/// libjpeg-turbo refuses, and every PNG, goes to the `image` crate at full size, so what is
/// accepted does not depend on the decoder or the scale.
fn decode_at(
    bytes: &[u8],
    format: ImageFormat,
    width: u32,
    height: u32,
    denom: u32,
) -> Result<RgbImage> {
    if format == ImageFormat::Jpeg
        && let Some(img) = decode_jpeg_turbo(bytes, width, height, denom)
    {
        return Ok(img);
    }
    decode_full(bytes, format, width, height)
}

/// The format and size from the header, refusing other formats, empty images and more than
/// the limits.
pub(super) fn header(bytes: &[u8], limits: ImageLimits) -> Result<(ImageFormat, u32, u32)> {
    let ImageLimits {
        max_pixels,
        max_side,
    } = limits;
    let r = reader(bytes)?;
    let format = r.format().unwrap_or(ImageFormat::Png);
    let (width, height) = r
        .into_dimensions()
        .map_err(|e| Error::InvalidImage(format!("could not read the image header: {e}")))?;
    if width == 0 || height == 0 {
        return Err(Error::InvalidImage(format!("image is {width}x{height}")));
    }
    if width > max_side || height > max_side {
        return Err(Error::ImageSideTooLong {
            width,
            height,
            max_side,
        });
    }
    if width as u64 * height as u64 > max_pixels {
        return Err(Error::ImageTooLarge {
            width,
            height,
            max_pixels,
        });
    }
    if format == ImageFormat::Jpeg {
        check_jpeg_markers(bytes)?;
    }
    Ok((format, width, height))
}

fn reader(bytes: &[u8]) -> Result<ImageReader<Cursor<&[u8]>>> {
    let r = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::InvalidImage(format!("could not read the image: {e}")))?;
    match r.format() {
        Some(ImageFormat::Jpeg) | Some(ImageFormat::Png) => Ok(r),
        Some(f) => Err(Error::InvalidImage(format!(
            "{f:?} images are not supported (send JPEG or PNG)"
        ))),
        None => Err(Error::InvalidImage(
            "the data is not a JPEG or PNG image".into(),
        )),
    }
}

fn decode_full(bytes: &[u8], format: ImageFormat, width: u32, height: u32) -> Result<RgbImage> {
    let mut r = reader(bytes)?;
    r.set_format(format);
    let mut limits = image::Limits::default();
    // Room for the decoded image in its widest pixel format (16-bit RGBA) plus decoder state.
    limits.max_alloc = Some(width as u64 * height as u64 * 8 + (64 << 20));
    r.limits(limits);
    let img = r
        .decode()
        .map_err(|e| Error::InvalidImage(format!("the image is corrupt or truncated: {e}")))?;
    Ok(img.into_rgb8())
}

/// A JPEG decoded at 1/`denom` of its size (1, 2, 4 or 8) by libjpeg-turbo with its SIMD
/// paths (`tjDecompress2` picks the scaled inverse DCT from the output size). `None` when it
/// refuses the data.
fn decode_jpeg_turbo(bytes: &[u8], width: u32, height: u32, denom: u32) -> Option<RgbImage> {
    let (w, h) = (width.div_ceil(denom), height.div_ceil(denom));
    let mut pixels = vec![0u8; w as usize * h as usize * 3];
    let out = turbojpeg::Image {
        pixels: pixels.as_mut_slice(),
        width: w as usize,
        pitch: w as usize * 3,
        height: h as usize,
        format: turbojpeg::PixelFormat::RGB,
    };
    DECOMPRESSOR.with_borrow_mut(|d| {
        if d.is_none() {
            *d = turbojpeg::Decompressor::new().ok();
        }
        d.as_mut()?.decompress(bytes, out).ok()
    })?;
    RgbImage::from_raw(w, h, pixels)
}

thread_local! {
    /// One libjpeg-turbo decompressor per decoding thread, kept between frames: creating one
    /// allocates libjpeg's state and tables each time.
    static DECOMPRESSOR: std::cell::RefCell<Option<turbojpeg::Decompressor>> =
        const { std::cell::RefCell::new(None) };
}

/// Most scans (start-of-scan markers) a JPEG may have: the scan-script limit of libjpeg's own
/// `cjpeg`; encoders write 1 (baseline) or about 10 (progressive). An EXIF thumbnail's scan
/// counts too.
pub const MAX_JPEG_SCANS: usize = 100;

/// The start-of-scan markers (FF DA) of a JPEG, one pass: at most [`MAX_JPEG_SCANS`], and
/// the last followed by the end-of-image marker (FF D9). Inside entropy-coded data every 0xFF
/// is followed by 0x00 or a restart marker, so an FF D9 after the last start-of-scan is the
/// real end; trailing bytes after it are allowed. Written here because the decoders report
/// neither: they fill a truncated scan with grey and succeed, and each scan of a progressive
/// JPEG is a pass over every block (a frame of thousands of tiny scans, duplicated refinement
/// scans that decode with a warning, costs seconds inside the body limit). memchr's SIMD
/// search keeps this to microseconds.
fn check_jpeg_markers(bytes: &[u8]) -> Result<()> {
    let (mut scans, mut last_sos) = (0usize, None);
    for i in memchr::memmem::find_iter(bytes, &[0xFF, 0xDA]) {
        scans += 1;
        last_sos = Some(i);
    }
    if scans > MAX_JPEG_SCANS {
        return Err(Error::InvalidImage(format!(
            "the JPEG has {scans} scans; at most {MAX_JPEG_SCANS} are accepted (a baseline JPEG has 1, a progressive one about 10)"
        )));
    }
    let ends = last_sos.is_some_and(|sos| {
        memchr::memmem::rfind(bytes, &[0xFF, 0xD9]).is_some_and(|end| end > sos)
    });
    if !ends {
        return Err(Error::InvalidImage(
            "the JPEG is truncated (no end-of-image marker after its last scan)".into(),
        ));
    }
    Ok(())
}
