//! Preprocessing one camera frame: decode a 1280×966 JPEG, resize to 544×288 (Pillow-style
//! bilinear), normalise into its slot of the float batch tensor. Also each step alone.
//!
//! Run: `cargo bench --bench preprocess`.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use fisheyedet::engine::contract::{InputSpec, ResizeMode};
use fisheyedet::engine::preprocess::{DEFAULT_LIMITS, Preprocessor, decode_for, decode_image};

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
    for (name, dct) in [
        ("for_272x144_full_decode", false),
        ("for_272x144_dct_scaled", true),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let d = decode_for(black_box(&jpeg), DEFAULT_LIMITS, &small, dct).expect("decodes");
                pre.run_as(&d.image, d.width, d.height, &mut slot)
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
