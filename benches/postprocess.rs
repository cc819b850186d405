//! Postprocessing one frame of a paper-size head: 544×288 input, strides 8/16/32, 3 anchors,
//! two classes, for each representation (polygon with 24 rays), from the raw head tensors to
//! JSON-ready detections in a 1280×966 camera image (optionally with COCO RLE masks).
//!
//! - `realistic`: 10 objects, each found by 5–6 neighbouring cells/anchors (57 candidates
//!   pass score 0.25), as a trained detector's head looks; targets ≤ 0.3 ms without masks and
//!   ≤ 1 ms with RLE masks per frame on one core.
//! - `worst`: every one of the 9639 cells × anchors passes the threshold, with shapes spread
//!   over the image; NMS stops at 300 kept.
//!
//! Run: `cargo bench --bench postprocess` (single-threaded: postprocessing never spawns).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use fisheyedet::contract::ModelSpec;
use fisheyedet::detection::MaskFormat;
use fisheyedet::detector::{DetectOptions, postprocess};
use fisheyedet::model::HeadOutput;
use fisheyedet::preprocess::placement;

fn spec(representation: &str, rays: u32) -> ModelSpec {
    ModelSpec::from_json(&format!(
        r#"{{"schema_version": 1, "name": "bench", "representation": "{representation}", "rays": {rays},
        "classes": ["vehicle", "pedestrian"],
        "input": {{"name": "images", "width": 544, "height": 288, "resize": "stretch",
                  "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225]}},
        "strides": [8, 16, 32],
        "anchors": [[[10, 13], [16, 30], [33, 23]], [[30, 61], [62, 45], [59, 119]], [[116, 90], [156, 198], [373, 326]]],
        "outputs": ["s8", "s16", "s32"]}}"#
    ))
    .expect("bench spec is valid")
}

/// xorshift, so the tensors are the same on every run.
struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Raw heads with every objectness logit at −9 except the cells `hot` sets.
fn heads(
    spec: &ModelSpec,
    hot: impl Fn(usize, usize, usize, usize, &mut Rng) -> Option<f32>,
) -> Vec<HeadOutput> {
    let cpa = spec.channels_per_anchor();
    let mut rng = Rng(0x2545_F491_4F6C_DD1D);
    (0..spec.strides.len())
        .map(|h| {
            let (gh, gw) = spec.head_size(h);
            let plane = gh * gw;
            let mut data = vec![0.0f32; 3 * cpa * plane];
            for a in 0..3 {
                for idx in 0..plane {
                    let at = |c: usize| (a * cpa + c) * plane + idx;
                    for c in 0..cpa {
                        data[at(c)] = (rng.f() - 0.5) * 0.6; // offsets, sizes, angle, radii
                    }
                    data[at(4)] = hot(h, a, idx / gw, idx % gw, &mut rng).unwrap_or(-9.0);
                    data[at(5)] = 2.0 * rng.f(); // class logits
                    data[at(6)] = 2.0 * rng.f();
                }
            }
            HeadOutput {
                data,
                shape: [1, 3 * cpa, gh, gw],
            }
        })
        .collect()
}

/// 10 objects on the stride-16 head, each seen by its cell, two neighbours and all anchors of
/// its cell (5–6 candidates each): 57 candidates in all.
fn realistic(spec: &ModelSpec) -> Vec<HeadOutput> {
    let objects: [(usize, usize); 10] = [
        (3, 4),
        (3, 12),
        (5, 20),
        (8, 28),
        (10, 6),
        (12, 15),
        (14, 24),
        (6, 30),
        (15, 2),
        (9, 11),
    ];
    heads(spec, move |h, a, y, x, rng| {
        if h != 1 {
            return None;
        }
        objects.iter().enumerate().find_map(|(i, &(oy, ox))| {
            let own = y == oy && x == ox;
            let side = a == 1 && y == oy && (x == ox + 1 || (i % 3 != 0 && x + 1 == ox));
            (own || side).then(|| 1.5 + 2.0 * rng.f())
        })
    })
}

fn worst(spec: &ModelSpec) -> Vec<HeadOutput> {
    heads(spec, |_, _, _, _, rng| Some(1.0 + 3.0 * rng.f()))
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("postprocess");
    for (rep, rays) in [
        ("polygon", 24),
        ("box", 0),
        ("oriented_box", 0),
        ("ellipse", 0),
    ] {
        let spec = spec(rep, rays);
        let place = placement(&spec.input, 1280, 966);
        let cases = [("realistic", realistic(&spec)), ("worst", worst(&spec))];
        for (case, heads) in &cases {
            for masks in [MaskFormat::None, MaskFormat::Rle] {
                let opts = DetectOptions {
                    masks,
                    ..DetectOptions::default()
                };
                let n = postprocess(&spec, heads, 0, &place, 1280, 966, &opts).len();
                let name = format!(
                    "{rep}/{case}/{}",
                    if masks == MaskFormat::Rle {
                        "rle"
                    } else {
                        "no_masks"
                    }
                );
                eprintln!("{name}: {n} detections");
                if *case == "worst" && rep != "polygon" && masks == MaskFormat::Rle {
                    continue; // keep the run short: the polygon worst case is the one asked for
                }
                g.bench_function(BenchmarkId::from_parameter(name), |b| {
                    b.iter(|| postprocess(&spec, black_box(heads), 0, &place, 1280, 966, &opts))
                });
            }
        }
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
