//! Preprocessing one camera frame: decode a 1280×966 JPEG, resize to 544×288 (Pillow-style
//! bilinear), normalise into its slot of the float batch tensor. Also each step alone, and raw
//! NV12, YUYV and RGB8 frames into the bundled graphs' 272×144 input.
//!
//! Run: `cargo bench --bench preprocess`.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use fisheyedet::engine::contract::{InputSpec, ResizeMode};
use fisheyedet::engine::preprocess::{
    DEFAULT_LIMITS, PixelFormat, Preprocessor, RawLayout, decode_for, decode_image, nv12_of,
};

fn bench(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/sample_1280x966.jpg"
    );
    let jpeg = std::fs::read(path).expect("sample image");
    let input = InputSpec {
        name: "images".into(),
        width: 544,
        height: 288,
        resize: ResizeMode::Stretch,
        mean: [0.485, 0.456, 0.406],
        std: [0.229, 0.224, 0.225],
        pad_value: 0.0,
    };
    let mut pre = Preprocessor::new(&input);
    let mut slot = vec![0.0f32; pre.slot_len()];
    let img = decode_image(&jpeg, DEFAULT_LIMITS).expect("sample decodes");
    let mut g = c.benchmark_group("preprocess");
    g.bench_function("decode_resize_normalise_1280x966_jpeg", |b| {
        b.iter(|| {
            let img = decode_image(black_box(&jpeg), DEFAULT_LIMITS).expect("decodes");
            pre.run(&img, &mut slot).expect("fits")
        })
    });
    g.bench_function("decode_only", |b| {
        b.iter(|| decode_image(black_box(&jpeg), DEFAULT_LIMITS).expect("decodes"))
    });
    g.bench_function("resize_normalise_only", |b| {
        b.iter(|| pre.run(black_box(&img), &mut slot).expect("fits"))
    });
    // The bundled graphs' 272x144 input: the whole preprocessing at full size and with the
    // JPEG decoded at 1/4 (320x242) by its DCT.
    let small = InputSpec {
        width: 272,
        height: 144,
        ..input.clone()
    };
    let mut pre = Preprocessor::new(&small);
    let mut slot = vec![0.0f32; pre.slot_len()];
    // The front camera of the synthetic four-camera set that the load tests and compare.sh
    // send (99.6 KB; the sample above is a denser 251.6 KB, and entropy decoding grows with
    // the file).
    let fv = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/synth_fv_1280x966.jpg"
    ))
    .expect("synthetic front camera");
    for (name, file, dct) in [
        ("for_272x144_full_decode", &jpeg, false),
        ("for_272x144_dct_scaled", &jpeg, true),
        ("synth_fv_for_272x144_full_decode", &fv, false),
        ("synth_fv_for_272x144_dct_scaled", &fv, true),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let d = decode_for(black_box(file), DEFAULT_LIMITS, &small, dct).expect("decodes");
                pre.run_as(&d.image, d.width, d.height, &mut slot)
                    .expect("fits")
            })
        });
    }
    // What libjpeg-turbo alone takes for the same file at full size, 1/4 and 1/8 (no header
    // checks, no resize): at 1/8 only the DC coefficients are transformed, so that time is almost all
    // entropy (Huffman) decoding, which no DCT scale skips: the floor of any JPEG path here.
    let header = turbojpeg::read_header(&jpeg).unwrap();
    for denom in [1usize, 4, 8] {
        let (w, h) = (header.width.div_ceil(denom), header.height.div_ceil(denom));
        let mut pixels = vec![0u8; w * h * 3];
        let mut d = turbojpeg::Decompressor::new().unwrap();
        g.bench_function(format!("libjpeg_turbo_alone_1_{denom}"), |b| {
            b.iter(|| {
                let out = turbojpeg::Image {
                    pixels: pixels.as_mut_slice(),
                    width: w,
                    pitch: w * 3,
                    height: h,
                    format: turbojpeg::PixelFormat::RGB,
                };
                d.decompress(black_box(&jpeg), out).unwrap()
            })
        });
    }
    // Raw frames (no JPEG) of the same 1280x966 picture into the 272x144 input: NV12 (the
    // target: at most 0.6 ms), YUYV, and RGB8 for comparison.
    let rgb = decode_image(&fv, DEFAULT_LIMITS).expect("decodes");
    let (layout, nv12) = nv12_of(&rgb);
    // YUYV from the NV12 planes: each row takes its pair's chroma from the 2x2 block's.
    let (w, h) = (1280usize, 966usize);
    let (luma, chroma) = nv12.split_at(w * h);
    let yuyv: Vec<u8> = (0..h)
        .flat_map(|y| (0..w).step_by(2).map(move |x| (x, y)))
        .flat_map(|(x, y)| {
            let c = (y / 2) * w + x;
            [
                luma[y * w + x],
                chroma[c],
                luma[y * w + x + 1],
                chroma[c + 1],
            ]
        })
        .collect();
    // The YUV formats both ways: box-reduced first (the default, as JPEGs are DCT-scaled) and
    // from their full-size planes (`--jpeg-dct-scaling false`).
    for (name, format, data, reduce) in [
        ("raw_nv12_1280x966_for_272x144", layout.format, &nv12, true),
        (
            "raw_nv12_1280x966_for_272x144_full_planes",
            layout.format,
            &nv12,
            false,
        ),
        (
            "raw_yuyv_1280x966_for_272x144",
            PixelFormat::Yuyv,
            &yuyv,
            true,
        ),
        (
            "raw_yuyv_1280x966_for_272x144_full_planes",
            PixelFormat::Yuyv,
            &yuyv,
            false,
        ),
        (
            "raw_rgb8_1280x966_for_272x144",
            PixelFormat::Rgb8,
            rgb.as_raw(),
            true,
        ),
    ] {
        let layout = RawLayout {
            format,
            width: 1280,
            height: 966,
            stride: 0,
        };
        g.bench_function(name, |b| {
            b.iter(|| {
                pre.run_raw(&layout, black_box(data), DEFAULT_LIMITS, reduce, &mut slot)
                    .expect("fits")
            })
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
