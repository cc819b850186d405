//! YUV (BT.601 limited range) for raw camera frames: the colour conversion, and the box
//! reduction the YUV formats are shrunk through.
//!
//! Why by hand: a camera frame is shrunk 4–5× to the model input, and `fast_image_resize`'s
//! one- and two-channel convolutions (the Y and UV planes) took 0.33 and 0.34 ms here for a
//! 1280×966 frame, and its four-channel path 0.17–0.24 ms on a quarter of the pixels. So,
//! as JPEGs are decoded at the smallest DCT scale that covers the input (decode.rs), a frame
//! is first box-averaged by the largest k of 2, 4, 8 that leaves it at least the input's size,
//! into one packed Y, U, V, 0 image (one pass over the frame), which the
//! bilinear convolution then takes to the input size. A block reduction sees what a DCT-scaled
//! decode sees (the tests state the difference from the full-size resize); with JPEG DCT
//! scaling turned off, raw frames too take the full-size planes (raw.rs).

/// BT.601 limited range → RGB, in 16.16 fixed point: R = 1.164 (Y − 16) + 1.596 (V − 128),
/// G = 1.164 (Y − 16) − 0.392 (U − 128) − 0.813 (V − 128), B = 1.164 (Y − 16) + 2.017 (U − 128).
#[inline]
pub(super) fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = (y as i32 - 16) * 76284;
    let (d, e) = (u as i32 - 128, v as i32 - 128);
    let clamp = |x: i32| ((x + 32768) >> 16).clamp(0, 255) as u8;
    [
        clamp(c + 104595 * e),
        clamp(c - 25624 * d - 53281 * e),
        clamp(c + 132186 * d),
    ]
}

/// The box factor for a `width`×`height` frame shrunk to `sw`×`sh`: the largest of 8, 4, 2
/// that leaves the reduced frame at least the input's size, or 1 (none).
pub(super) fn box_factor(width: u32, height: u32, sw: u32, sh: u32) -> u32 {
    [8, 4, 2]
        .into_iter()
        .find(|k| width / k >= sw && height / k >= sh)
        .unwrap_or(1)
}

/// Where a YUV frame's samples are: NV12 (a Y plane, then a half-height plane of U, V pairs),
/// or packed 4:2:2 with the byte positions of `y0`, `u`, `y1`, `v` in each 4-byte pair.
#[derive(Clone, Copy)]
pub(super) enum Yuv {
    Nv12,
    Packed422([usize; 4]),
}

/// A YUV frame (`width`×`height`, rows `stride` bytes apart; sizes checked by the caller) as
/// a packed (`width`/k)×(`height`/k) image of Y, U, V, 0 pixels, each the rounded mean of its
/// k×k block (k = 2, 4 or 8; the chroma over the same area). Rows and columns past the last
/// whole block are dropped.
pub(super) fn box_reduce(
    data: &[u8],
    yuv: Yuv,
    width: usize,
    height: usize,
    stride: usize,
    k: usize,
) -> Vec<u8> {
    match k {
        2 => reduce::<2>(data, yuv, width, height, stride),
        4 => reduce::<4>(data, yuv, width, height, stride),
        _ => reduce::<8>(data, yuv, width, height, stride),
    }
}

/// [`box_reduce`] for one k, so that the block sums unroll and the divisions are shifts.
fn reduce<const K: usize>(
    data: &[u8],
    yuv: Yuv,
    width: usize,
    height: usize,
    stride: usize,
) -> Vec<u8> {
    let (ow, oh) = (width / K, height / K);
    let mut out = vec![0u8; ow * oh * 4];
    let row_len = match yuv {
        Yuv::Nv12 => width,
        Yuv::Packed422(_) => 2 * width,
    };
    // Column sums of a block's rows: luma (or the packed rows), and NV12's chroma rows.
    let (mut sums, mut chroma) = (vec![0u16; row_len], vec![0u16; width]);
    let add = |acc: &mut [u16], row: &[u8]| {
        for (a, v) in acc.iter_mut().zip(row) {
            *a += *v as u16;
        }
    };
    let ky = (K * K) as u32;
    for (r, o) in out.chunks_exact_mut(ow * 4).enumerate() {
        sums.fill(0);
        for i in 0..K {
            add(&mut sums, &data[(K * r + i) * stride..][..row_len]);
        }
        match yuv {
            Yuv::Nv12 => {
                chroma.fill(0);
                let uv = &data[stride * height..];
                for i in 0..K / 2 {
                    add(&mut chroma, &uv[(K / 2 * r + i) * stride..][..width]);
                }
                // (K/2)² samples of U and of V per block.
                let kc = (K * K / 4) as u32;
                for ((px, y), c) in o
                    .chunks_exact_mut(4)
                    .zip(sums.chunks_exact(K))
                    .zip(chroma.chunks_exact(K))
                {
                    let y: u32 = y.iter().map(|v| *v as u32).sum();
                    let (mut u, mut v) = (0u32, 0u32);
                    for pair in c.chunks_exact(2) {
                        u += pair[0] as u32;
                        v += pair[1] as u32;
                    }
                    px[0] = ((y + ky / 2) / ky) as u8;
                    px[1] = ((u + kc / 2) / kc) as u8;
                    px[2] = ((v + kc / 2) / kc) as u8;
                }
            }
            Yuv::Packed422([y0, u0, y1, v0]) => {
                // K rows of K/2 chroma samples each per block.
                let kc = (K * K / 2) as u32;
                for (px, q) in o.chunks_exact_mut(4).zip(sums.chunks_exact(2 * K)) {
                    let (mut y, mut u, mut v) = (0u32, 0u32, 0u32);
                    for q in q.chunks_exact(4) {
                        y += q[y0] as u32 + q[y1] as u32;
                        u += q[u0] as u32;
                        v += q[v0] as u32;
                    }
                    px[0] = ((y + ky / 2) / ky) as u8;
                    px[1] = ((u + kc / 2) / kc) as u8;
                    px[2] = ((v + kc / 2) / kc) as u8;
                }
            }
        }
    }
    out
}

/// Packed Y, U, V, 0 pixels → packed RGB.
pub(super) fn yuvx_to_rgb(px: &[u8]) -> Vec<u8> {
    let mut rgb = vec![0u8; px.len() / 4 * 3];
    for (o, p) in rgb.chunks_exact_mut(3).zip(px.chunks_exact(4)) {
        o.copy_from_slice(&yuv_to_rgb(p[0], p[1], p[2]));
    }
    rgb
}

/// Interleaved RGB from a luma plane and an interleaved chroma plane of the same size.
pub(super) fn planes_to_rgb(y: &[u8], uv: &[u8]) -> Vec<u8> {
    let mut rgb = vec![0u8; 3 * y.len()];
    for ((px, y), uv) in rgb.chunks_exact_mut(3).zip(y).zip(uv.chunks_exact(2)) {
        px.copy_from_slice(&yuv_to_rgb(*y, uv[0], uv[1]));
    }
    rgb
}
