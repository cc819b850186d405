//! Tests of raw.rs: the layout checks and every format's conversion.

#![allow(clippy::unwrap_used)]

use crate::engine::contract::{InputSpec, ResizeMode};
use crate::engine::preprocess::raw::{PixelFormat, RawLayout};
use crate::engine::preprocess::yuv::yuv_to_rgb;
use crate::engine::preprocess::{DEFAULT_LIMITS, Preprocessor};

fn layout(format: PixelFormat, width: u32, height: u32, stride: u32) -> RawLayout {
    RawLayout {
        format,
        width,
        height,
        stride,
    }
}

#[test]
fn every_size_is_checked_before_reading() {
    let ok = layout(PixelFormat::Nv12, 1280, 966, 0);
    assert_eq!(ok.byte_len(), 1280 * 966 * 3 / 2);
    assert!(ok.check(1280 * 966 * 3 / 2, DEFAULT_LIMITS).is_ok());
    let padded = layout(PixelFormat::Nv12, 1280, 966, 1344);
    assert_eq!(padded.byte_len(), 1344 * 1449);
    for (l, len, want) in [
        (
            ok,
            1280 * 966,
            "needs 1854720 bytes, the buffer has 1236480",
        ),
        (ok, 1280 * 966 * 2, "needs 1854720 bytes"),
        (layout(PixelFormat::Nv12, 1281, 966, 0), 0, "must be even"),
        (layout(PixelFormat::Nv12, 1280, 967, 0), 0, "must be even"),
        (
            layout(PixelFormat::Yuyv, 1279, 966, 0),
            0,
            "width must be even",
        ),
        (layout(PixelFormat::Uyvy, 640, 0, 0), 0, "must be positive"),
        (
            layout(PixelFormat::Rgb8, 640, 480, 1000),
            0,
            "stride 1000 is shorter than a row (1920 bytes)",
        ),
        (layout(PixelFormat::Nv12, 640, 480, 641), 0, "odd"),
        (
            layout(PixelFormat::Bgr8, 9000, 2, 0),
            0,
            "over the limit of 8192",
        ),
        (layout(PixelFormat::Rgb8, 8000, 8000, 0), 0, "pixels"),
    ] {
        let e = l.check(len, DEFAULT_LIMITS).unwrap_err().to_string();
        assert!(e.contains(want), "{l:?} {len}: {e}");
    }
    // A stride × height that overflows u32 is computed in u64.
    let huge = layout(PixelFormat::Rgb8, 8192, 2000, u32::MAX);
    assert!(
        huge.check(0, DEFAULT_LIMITS)
            .unwrap_err()
            .to_string()
            .contains("needs")
    );
    assert!(PixelFormat::parse("nv12").is_ok());
    assert!(
        PixelFormat::parse("I420")
            .unwrap_err()
            .to_string()
            .contains("unknown pixel format")
    );
}

#[test]
fn limited_range_yuv_maps_to_rgb() {
    assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
    assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
    // BT.601 red (255, 0, 0) is Y 81, U 90, V 240.
    let [r, g, b] = yuv_to_rgb(81, 90, 240);
    assert!(r >= 254 && g <= 1 && b <= 1, "{r} {g} {b}");
}

/// Every format of the same picture gives the same model input as the RGB8 frame, within
/// rounding (the RGB path rounds twice, the YUV paths three times: up to 4 grey levels);
/// strides pad rows with garbage that is never read.
#[test]
fn every_format_of_one_picture_feeds_the_same_input() {
    let (w, h) = (64u32, 48u32);
    let input = InputSpec {
        name: "images".into(),
        width: 32,
        height: 24,
        resize: ResizeMode::Stretch,
        mean: [0.0; 3],
        std: [1.0; 3],
        pad_value: 0.0,
    };
    // A grey picture with smooth gradients: subsampled chroma loses nothing of it.
    let yuv =
        |x: u32, y: u32| -> [u8; 3] { [(40 + x * 2) as u8, (100 + y) as u8, (150 - x / 2) as u8] };
    let rgb: Vec<u8> = (0..h)
        .flat_map(|y| {
            (0..w).flat_map(move |x| {
                let [yy, u, v] = yuv(x, y);
                yuv_to_rgb(yy, u, v)
            })
        })
        .collect();
    let mut pre = Preprocessor::new(&input);
    let mut run = |l: RawLayout, data: &[u8], reduce: bool| {
        let mut out = vec![0.0f32; pre.slot_len()];
        pre.run_raw(&l, data, DEFAULT_LIMITS, reduce, &mut out)
            .unwrap();
        out
    };
    let want = run(layout(PixelFormat::Rgb8, w, h, 0), &rgb, false);
    let pad = |row: &[u8], stride: usize| {
        let mut r = row.to_vec();
        r.resize(stride, 0xAB);
        r
    };
    let bgr: Vec<u8> = rgb.chunks(3).flat_map(|c| [c[2], c[1], c[0]]).collect();
    let rgb_padded: Vec<u8> = rgb
        .chunks(3 * w as usize)
        .flat_map(|r| pad(r, 3 * w as usize + 7))
        .collect();
    let mut nv12: Vec<u8> = (0..h)
        .flat_map(|y| pad(&(0..w).map(|x| yuv(x, y)[0]).collect::<Vec<_>>(), 70))
        .collect();
    for y in (0..h).step_by(2) {
        let row: Vec<u8> = (0..w)
            .step_by(2)
            .flat_map(|x| {
                let [_, u, v] = yuv(x, y);
                [u, v]
            })
            .collect();
        nv12.extend(pad(&row, 70));
    }
    let yuyv: Vec<u8> = (0..h)
        .flat_map(|y| {
            (0..w).step_by(2).flat_map(move |x| {
                let ([y0, u, v], [y1, ..]) = (yuv(x, y), yuv(x + 1, y));
                [y0, u, y1, v]
            })
        })
        .collect();
    let uyvy: Vec<u8> = yuyv
        .chunks(4)
        .flat_map(|q| [q[1], q[0], q[3], q[2]])
        .collect();
    let cases = [
        ("BGR8", layout(PixelFormat::Bgr8, w, h, 0), &bgr),
        (
            "RGB8 padded",
            layout(PixelFormat::Rgb8, w, h, 3 * w + 7),
            &rgb_padded,
        ),
        ("NV12 padded", layout(PixelFormat::Nv12, w, h, 70), &nv12),
        ("YUYV", layout(PixelFormat::Yuyv, w, h, 0), &yuyv),
        ("UYVY", layout(PixelFormat::Uyvy, w, h, 0), &uyvy),
    ];
    // Both ways to shrink the YUV formats: full-size planes, and box-reduced by 2 first.
    for ((name, l, data), reduce) in cases.iter().flat_map(|c| [(c, false), (c, true)]) {
        let got = run(*l, data, reduce);
        let max = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs() * 255.0)
            .fold(0.0, f32::max);
        assert!(
            max <= 4.0 + 1e-4,
            "{name} (reduced: {reduce}): max difference {max} grey levels"
        );
    }
    // At full size (tiled detection's image of a raw frame): the picture itself, RGB8
    // exactly, the YUV formats within the rounding of their conversion.
    let mut full = |l: &RawLayout, data: &[u8]| pre.raw_image(l, data, DEFAULT_LIMITS).unwrap();
    let exact = full(&layout(PixelFormat::Rgb8, w, h, 3 * w + 7), &rgb_padded);
    assert_eq!((exact.dimensions(), exact.as_raw()), ((w, h), &rgb));
    for (name, l, data) in &cases {
        let img = full(l, data);
        assert_eq!(img.dimensions(), (w, h), "{name}");
        let max = img
            .as_raw()
            .iter()
            .zip(&rgb)
            .map(|(a, b)| a.abs_diff(*b))
            .max();
        assert!(max <= Some(3), "{name}: max difference {max:?} grey levels");
    }
    let short = layout(PixelFormat::Nv12, w, h, 70);
    assert!(pre.raw_image(&short, &nv12[..100], DEFAULT_LIMITS).is_err());
}
