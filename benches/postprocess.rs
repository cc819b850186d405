//! Postprocessing one frame of a paper-size head: 544×288 input, strides 8/16/32, 3 anchors,
//! two classes, for each representation (polygon with 24 rays), from the raw head tensors to
//! JSON-ready detections in a 1280×966 camera image (optionally with COCO RLE masks).
//!
//! - `realistic`: 10 objects, each predicted by 6 neighbouring cells/anchors with nearly the
//!   same shape (60 candidates pass score 0.25; NMS at IoU 0.7 keeps 22–30: a neighbour
//!   cell cannot put the centre outside itself, so its copy is shifted), as a trained
//!   detector's head looks; targets ≤ 0.3 ms without masks and ≤ 1 ms with RLE masks per
//!   frame on one core.
//! - `worst`: every one of the 9639 cells × anchors passes the threshold, with shapes spread
//!   over the image; NMS stops at 300 kept.
//!
//! Run: `cargo bench --bench postprocess` (single-threaded: postprocessing never spawns).

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use fisheyedet::engine::contract::ModelSpec;
use fisheyedet::engine::decode::decode;
use fisheyedet::engine::detection::MaskFormat;
use fisheyedet::engine::model::HeadOutput;
use fisheyedet::engine::options::DetectOptions;
use fisheyedet::engine::pipeline::postprocess;
use fisheyedet::engine::preprocess::placement;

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

/// What a trained head looks like: 10 objects (20–110 px, input pixels) on the stride-16 head,
/// each predicted by 6 (cell, anchor) slots — all three anchors of its cell and anchor 1 of
/// three neighbouring cells — with nearly the same shape (centre offsets clamped to the
/// cell, sizes, angle and radii within a few percent): 60 candidates.
fn realistic(spec: &ModelSpec) -> Vec<HeadOutput> {
    let mut heads = heads(spec, |_, _, _, _, _| None);
    let cpa = spec.channels_per_anchor();
    let nc = spec.num_classes();
    let (gh, gw) = spec.head_size(1);
    let plane = gh * gw;
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let logit = |p: f32| (p / (1.0 - p)).ln();
    let head = &mut heads[1].data;
    for i in 0..10 {
        let (cx, cy) = (
            40.0 + 50.0 * i as f32 + 10.0 * rng.f(),
            50.0 + 190.0 * rng.f(),
        );
        let size = 20.0 + 90.0 * rng.f();
        let (w, h) = (size * (0.6 + 0.8 * rng.f()), size);
        let angle = 0.8 * (rng.f() - 0.5);
        let phase = 6.3 * rng.f();
        let (gx, gy) = ((cx / 16.0) as usize, (cy / 16.0) as usize);
        let slots = [
            (gx, gy, 0),
            (gx, gy, 1),
            (gx, gy, 2),
            (gx + 1, gy, 1),
            (gx.saturating_sub(1), gy, 1),
            (gx, gy + 1, 1),
        ];
        for (x, y, a) in slots {
            let (x, y) = (x.min(gw - 1), y.min(gh - 1));
            let anchor = spec.anchors[1][a];
            let base = a * cpa * plane + y * gw + x;
            let mut set = |c: usize, v: f32| head[base + c * plane] = v;
            let jitter = |rng: &mut Rng| 1.0 + 0.06 * (rng.f() - 0.5);
            set(0, logit((cx / 16.0 - x as f32).clamp(0.05, 0.95)));
            set(1, logit((cy / 16.0 - y as f32).clamp(0.05, 0.95)));
            set(2, (w * jitter(&mut rng) / anchor[0]).ln());
            set(3, (h * jitter(&mut rng) / anchor[1]).ln());
            set(4, 1.5 + 2.0 * rng.f());
            set(5 + (i % 2), 2.0);
            set(5 + (1 - i % 2), -1.0);
            match spec.representation {
                fisheyedet::engine::contract::Representation::Polygon => {
                    let unit = (anchor[0] * anchor[1]).sqrt() / 2.0;
                    let rays = spec.rays as usize;
                    for k in 0..rays {
                        let t = std::f32::consts::TAU * k as f32 / rays as f32;
                        let r =
                            size / 2.0 * (0.75 + 0.25 * (3.0 * t + phase).sin()) * jitter(&mut rng);
                        set(5 + nc + k, (r / unit).ln());
                    }
                }
                fisheyedet::engine::contract::Representation::Box => {}
                _ => set(5 + nc, (angle + 0.02 * (rng.f() - 0.5)).atanh()),
            }
        }
    }
    heads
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
                let n = postprocess(&spec, heads, 0, &place, 1280, 966, &opts)
                    .unwrap()
                    .len();
                let name = format!(
                    "{rep}/{case}/{}",
                    if masks == MaskFormat::Rle {
                        "rle"
                    } else {
                        "no_masks"
                    }
                );
                let views: Vec<_> = heads.iter().map(|h| h.view(0)).collect();
                let cands = decode(&spec, &views, opts.score_threshold).len();
                eprintln!("{name}: {cands} candidates, {n} detections");
                if *case == "worst" && rep != "polygon" && masks == MaskFormat::Rle {
                    continue; // keep the run short: the polygon worst case is the one asked for
                }
                g.bench_function(BenchmarkId::from_parameter(name), |b| {
                    b.iter(|| {
                        postprocess(&spec, black_box(heads), 0, &place, 1280, 966, &opts).unwrap()
                    })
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
