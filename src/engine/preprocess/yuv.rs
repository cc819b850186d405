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
/// a packed (`width`/k)×(`height`/k) image of Y, U, V, 0 pixels in `out`, each the rounded
/// mean of its k×k block (k = 2, 4 or 8; the chroma over the same area). Rows and columns past
/// the last whole block are dropped.
///
/// Compiled twice: for the CPU's best vector unit (AVX2 where it has one, picked at run time by
/// `pulp`, so the binary still runs on any x86-64), and plain. The loops are written for the
/// compiler to vectorise; built for baseline x86-64 (SSE2) they took 1.6–2× as long in a
/// scratch loop here.
#[allow(clippy::too_many_arguments)]
pub(super) fn box_reduce(
    arch: pulp::Arch,
    data: &[u8],
    yuv: Yuv,
    width: usize,
    height: usize,
    stride: usize,
    k: usize,
    out: &mut Vec<u8>,
) {
    struct Reduce<'a> {
        data: &'a [u8],
        yuv: Yuv,
        size: (usize, usize, usize),
        k: usize,
        out: &'a mut Vec<u8>,
    }
    impl pulp::WithSimd for Reduce<'_> {
        type Output = ();
        // Inlined into pulp's target-feature functions, so the loops below are compiled
        // with their features.
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) {
            let (w, h, st) = self.size;
            match self.k {
                2 => reduce::<2>(self.data, self.yuv, w, h, st, self.out),
                4 => reduce::<4>(self.data, self.yuv, w, h, st, self.out),
                _ => reduce::<8>(self.data, self.yuv, w, h, st, self.out),
            }
        }
    }
    arch.dispatch(Reduce {
        data,
        yuv,
        size: (width, height, stride),
        k,
        out,
    });
}

/// [`box_reduce`] for one k, so that the block sums unroll and the divisions are shifts.
#[inline(always)]
fn reduce<const K: usize>(
    data: &[u8],
    yuv: Yuv,
    width: usize,
    height: usize,
    stride: usize,
    out: &mut Vec<u8>,
) {
    let (ow, oh) = (width / K, height / K);
    // The caller's buffer, kept between frames, so the ~300 KB image is not allocated anew.
    out.clear();
    out.resize(ow * oh * 4, 0);
    let row_len = match yuv {
        Yuv::Nv12 => width,
        Yuv::Packed422(_) => 2 * width,
    };
    // Column sums of a block's rows: luma (or the packed rows), and NV12's chroma rows.
    let (mut sums, mut chroma) = (vec![0u16; row_len], vec![0u16; width]);
    let ky = (K * K) as u32;
    let uv = &data[stride * height..];
    for (r, o) in out.chunks_exact_mut(ow * 4).enumerate() {
        let rows: [&[u8]; K] = std::array::from_fn(|i| &data[(K * r + i) * stride..][..row_len]);
        column_sums(&mut sums, &rows);
        match yuv {
            Yuv::Nv12 => {
                let rows: [&[u8]; K] =
                    std::array::from_fn(|i| &uv[(K / 2 * r + i % (K / 2)) * stride..][..width]);
                column_sums(&mut chroma, &rows[..K / 2]);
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
}

/// `sums[j]` = the sum of `rows[i][j]` over the rows, two rows a pass and no separate zeroing
/// (the zeroing was a memset call in the profile; the reduction of an NV12 frame at k = 4 went
/// 0.30 → 0.23 ms in a scratch loop, AVX2 build, median of 7).
#[inline(always)]
fn column_sums(sums: &mut [u16], rows: &[&[u8]]) {
    for (i, pair) in rows.chunks(2).enumerate() {
        match (i, pair) {
            (0, [a, b]) => {
                for ((s, x), y) in sums.iter_mut().zip(*a).zip(*b) {
                    *s = *x as u16 + *y as u16;
                }
            }
            (_, [a, b]) => {
                for ((s, x), y) in sums.iter_mut().zip(*a).zip(*b) {
                    *s += *x as u16 + *y as u16;
                }
            }
            (0, [a]) => {
                for (s, x) in sums.iter_mut().zip(*a) {
                    *s = *x as u16;
                }
            }
            (_, [a]) => {
                for (s, x) in sums.iter_mut().zip(*a) {
                    *s += *x as u16;
                }
            }
            _ => {}
        }
    }
}

/// Packed Y, U, V, 0 pixels → RGB, normalised (`norm[c]` = scale, offset: v ↦ v · scale +
/// offset), into one row of each of the slot's three planes. The conversion is
/// [`yuv_to_rgb`]'s, in f32 (no rounding to whole grey levels between the two steps), so that
/// it vectorises; compiled for the CPU's vector unit as [`box_reduce`].
pub(super) fn yuvx_to_planes(
    arch: pulp::Arch,
    px: &[u8],
    norm: [[f32; 2]; 3],
    planes: [&mut [f32]; 3],
) {
    struct Convert<'a> {
        px: &'a [u8],
        norm: [[f32; 2]; 3],
        planes: [&'a mut [f32]; 3],
    }
    impl pulp::WithSimd for Convert<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) {
            let [[sr, or], [sg, og], [sb, ob]] = self.norm;
            let [r, g, b] = self.planes;
            let px = self.px.chunks_exact(4);
            for (((q, r), g), b) in px.zip(r.iter_mut()).zip(g.iter_mut()).zip(b.iter_mut()) {
                let c = (q[0] as f32 - 16.0) * (76284.0 / 65536.0);
                let (d, e) = (q[1] as f32 - 128.0, q[2] as f32 - 128.0);
                let clamp = |x: f32| x.clamp(0.0, 255.0);
                *r = clamp(c + e * (104595.0 / 65536.0)) * sr + or;
                *g = clamp(c - d * (25624.0 / 65536.0) - e * (53281.0 / 65536.0)) * sg + og;
                *b = clamp(c + d * (132186.0 / 65536.0)) * sb + ob;
            }
        }
    }
    arch.dispatch(Convert { px, norm, planes });
}

/// Interleaved RGB from a luma plane and an interleaved chroma plane of the same size.
pub(super) fn planes_to_rgb(y: &[u8], uv: &[u8]) -> Vec<u8> {
    let mut rgb = vec![0u8; 3 * y.len()];
    for ((px, y), uv) in rgb.chunks_exact_mut(3).zip(y).zip(uv.chunks_exact(2)) {
        px.copy_from_slice(&yuv_to_rgb(*y, uv[0], uv[1]));
    }
    rgb
}

#[cfg(test)]
mod tests {
    use super::{Yuv, box_reduce, yuv_to_rgb, yuvx_to_planes};

    /// Each block's mean, computed the plain way, sample by sample.
    fn reference(data: &[u8], yuv: Yuv, w: usize, h: usize, stride: usize, k: usize) -> Vec<u8> {
        let mut out = Vec::new();
        for by in 0..h / k {
            for bx in 0..w / k {
                let (mut s, mut n) = ([0u32; 3], [0u32; 3]);
                for y in by * k..(by + 1) * k {
                    for x in bx * k..(bx + 1) * k {
                        let (l, u, v) = match yuv {
                            Yuv::Nv12 => {
                                let c = stride * h + (y / 2) * stride + (x / 2) * 2;
                                (data[y * stride + x], data[c], data[c + 1])
                            }
                            Yuv::Packed422([y0, u0, y1, v0]) => {
                                let q = y * stride + (x / 2) * 4;
                                let l = if x % 2 == 0 { y0 } else { y1 };
                                (data[q + l], data[q + u0], data[q + v0])
                            }
                        };
                        // Chroma once per sample it has (NV12: per 2×2, packed: per 2×1).
                        let chroma_here = match yuv {
                            Yuv::Nv12 => x % 2 == 0 && y % 2 == 0,
                            Yuv::Packed422(_) => x % 2 == 0,
                        };
                        s[0] += l as u32;
                        n[0] += 1;
                        if chroma_here {
                            s[1] += u as u32;
                            s[2] += v as u32;
                            n[1] += 1;
                            n[2] += 1;
                        }
                    }
                }
                let mean = |c: usize| ((s[c] + n[c] / 2) / n[c]) as u8;
                out.extend([mean(0), mean(1), mean(2), 0]);
            }
        }
        out
    }

    /// The vectorised build (AVX2 where the CPU has it) and the plain one give the same bytes
    /// as the sample-by-sample means, for every k, both layouts, padded strides and sizes that
    /// leave partial blocks.
    #[test]
    fn box_reduction_is_the_block_mean_on_every_vector_unit() {
        let (w, h) = (166usize, 102usize);
        for (yuv, stride) in [
            (Yuv::Nv12, 170),
            (Yuv::Packed422([0, 1, 2, 3]), 2 * w),
            (Yuv::Packed422([1, 0, 3, 2]), 2 * w + 6),
        ] {
            let rows = match yuv {
                Yuv::Nv12 => h + h / 2,
                Yuv::Packed422(_) => h,
            };
            let data: Vec<u8> = (0..stride * rows)
                .map(|i| (i.wrapping_mul(2654435761) >> 7) as u8)
                .collect();
            for k in [2, 4, 8] {
                let want = reference(&data, yuv, w, h, stride, k);
                for arch in [pulp::Arch::new(), pulp::Arch::Scalar] {
                    let mut got = vec![7u8; 3];
                    box_reduce(arch, &data, yuv, w, h, stride, k, &mut got);
                    assert_eq!(got, want, "k = {k}, {arch:?}");
                }
            }
        }
    }

    #[test]
    fn one_pass_conversion_matches_the_fixed_point_one() {
        let px: Vec<u8> = (0..4 * 300).map(|i| (i * 37 % 251) as u8).collect();
        let norm = [[1.0 / 255.0, 0.0]; 3];
        for arch in [pulp::Arch::new(), pulp::Arch::Scalar] {
            let (mut r, mut g, mut b) = (vec![0f32; 300], vec![0f32; 300], vec![0f32; 300]);
            yuvx_to_planes(arch, &px, norm, [&mut r, &mut g, &mut b]);
            for (i, q) in px.chunks_exact(4).enumerate() {
                let want = yuv_to_rgb(q[0], q[1], q[2]);
                for (c, got) in [r[i], g[i], b[i]].into_iter().enumerate() {
                    // The fixed-point path rounds to a whole grey level; this one does not.
                    let d = (got * 255.0 - want[c] as f32).abs();
                    assert!(d <= 0.5 + 1e-3, "pixel {i} channel {c}: {d} ({arch:?})");
                }
            }
        }
    }
}
