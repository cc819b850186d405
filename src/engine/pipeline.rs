//! THE path of a batch of frames through the engine: prepare (decode, resize, normalise) →
//! infer (ONNX Runtime) → postprocess (decode heads, NMS, detections in original pixels).
//! The CLI and the evaluation call [`Pipeline::detect`]; the server runs the same stages
//! apart ([`prepare_encoded`] in its CPU pool, [`Pipeline::infer`] and
//! [`Pipeline::postprocess`] on its inference workers), so every caller gets the same answers.

use std::time::{Duration, Instant};

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::engine::contract::ModelSpec;
use crate::engine::decode::{Candidate, decode};
use crate::engine::detection::{Detection, MaskFormat, to_detection};
use crate::engine::error::{Error, Result};
use crate::engine::model::{HeadOutput, Model};
use crate::engine::nms::nms;
use crate::engine::options::DetectOptions;
use crate::engine::preprocess::{
    ImageLimits, Placement, Preprocessor, RawLayout, decode_for, placement,
};
use crate::engine::tiles::{self, Tiling, Window};
use crate::geometry::shape::Transform;

/// One frame ready for the model: its slot of the batch tensor (3·H·W floats) and how the
/// model's pixels map back to the original image. A tiled frame ([`prepare_tiled`]) has a slot
/// per window: the whole frame first, then the grid; `placement` is the whole frame's.
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    pub tensor: Vec<f32>,
    pub placement: Placement,
    pub width: u32,
    pub height: u32,
    /// The windows of a tiled frame, in slot order, with their placements (empty: one slot, the
    /// whole frame).
    pub windows: Vec<(Window, Placement)>,
}

impl PreparedFrame {
    /// Slots of the batch tensor this frame takes.
    pub fn slots(&self) -> usize {
        self.windows.len().max(1)
    }
}

/// The first slot of each frame in a batch of `frames`.
pub fn first_slots<'a>(frames: impl Iterator<Item = &'a PreparedFrame>) -> Vec<usize> {
    let mut next = 0;
    frames
        .map(|f| {
            let first = next;
            next += f.slots();
            first
        })
        .collect()
}

/// Decodes a JPEG or PNG at full size (the windows need every pixel) and prepares it whole and
/// as `tiling`'s windows ([`crate::engine::tiles`]), a slot each.
pub fn prepare_tiled(
    pre: &mut Preprocessor,
    bytes: &[u8],
    limits: ImageLimits,
    tiling: Tiling,
) -> Result<PreparedFrame> {
    let d = decode_for(bytes, limits, pre.input(), false)?;
    tile_image(pre, &d.image, (d.width, d.height), tiling)
}

/// An image of a `width`×`height` frame prepared whole and as `tiling`'s windows, a slot each.
fn tile_image(
    pre: &mut Preprocessor,
    image: &RgbImage,
    (width, height): (u32, u32),
    tiling: Tiling,
) -> Result<PreparedFrame> {
    let slot = pre.slot_len();
    let ws = tiles::windows(width, height, tiling);
    let mut tensor = vec![0.0f32; slot * ws.len()];
    let mut windows = Vec::with_capacity(ws.len());
    for (w, out) in ws.into_iter().zip(tensor.chunks_exact_mut(slot)) {
        let p = pre.run_window(image, width, height, &w, out)?;
        windows.push((w, p));
    }
    Ok(PreparedFrame {
        tensor,
        placement: placement(pre.input(), width, height),
        width,
        height,
        windows,
    })
}

/// A JPEG or PNG prepared as `tiles` asks: whole ([`prepare_encoded`]) or tiled
/// ([`prepare_tiled`]). The CLI, the server and `process` all choose here.
pub fn prepare_image(
    pre: &mut Preprocessor,
    bytes: &[u8],
    limits: ImageLimits,
    dct_scaling: bool,
    tiles: Option<Tiling>,
) -> Result<PreparedFrame> {
    match tiles {
        Some(t) => prepare_tiled(pre, bytes, limits, t),
        None => prepare_encoded(pre, bytes, limits, dct_scaling),
    }
}

/// Resizes and normalises one decoded image for a model input.
pub fn prepare(pre: &mut Preprocessor, img: &RgbImage) -> Result<PreparedFrame> {
    let mut tensor = vec![0.0f32; pre.slot_len()];
    let placement = pre.run(img, &mut tensor)?;
    Ok(PreparedFrame {
        tensor,
        placement,
        width: img.width(),
        height: img.height(),
        windows: Vec::new(),
    })
}

/// Decodes a JPEG or PNG (refusing what exceeds `limits` from its header; JPEGs at a reduced
/// DCT scale when `dct_scaling` and the model input allows it) and prepares it.
pub fn prepare_encoded(
    pre: &mut Preprocessor,
    bytes: &[u8],
    limits: ImageLimits,
    dct_scaling: bool,
) -> Result<PreparedFrame> {
    let d = decode_for(bytes, limits, pre.input(), dct_scaling)?;
    let mut tensor = vec![0.0f32; pre.slot_len()];
    let placement = pre.run_as(&d.image, d.width, d.height, &mut tensor)?;
    Ok(PreparedFrame {
        tensor,
        placement,
        width: d.width,
        height: d.height,
        windows: Vec::new(),
    })
}

/// Prepares a raw camera frame (NV12, YUYV, UYVY, RGB8, BGR8) laid out as `layout` says; the
/// layout is checked against `bytes` and `limits` before anything is read. `reduce` (the
/// server's `--jpeg-dct-scaling`): YUV frames are box-reduced before the resize, as JPEGs are
/// decoded at a reduced DCT scale. With `tiles`, the frame is made a full-size RGB image and
/// prepared as [`prepare_tiled`] prepares a decoded one.
pub fn prepare_raw(
    pre: &mut Preprocessor,
    layout: &RawLayout,
    bytes: &[u8],
    limits: ImageLimits,
    reduce: bool,
    tiles: Option<Tiling>,
) -> Result<PreparedFrame> {
    if let Some(t) = tiles {
        let image = pre.raw_image(layout, bytes, limits)?;
        return tile_image(pre, &image, (layout.width, layout.height), t);
    }
    let mut tensor = vec![0.0f32; pre.slot_len()];
    let placement = pre.run_raw(layout, bytes, limits, reduce, &mut tensor)?;
    Ok(PreparedFrame {
        tensor,
        placement,
        width: layout.width,
        height: layout.height,
        windows: Vec::new(),
    })
}

/// Where the time of one frame (or one call) went, in milliseconds. The server reports the
/// slowest frame's stages for a frame set; the CLI reports its one batch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Waiting in the server's batch queue (0 outside the server).
    pub queue_ms: f64,
    pub preprocess_ms: f64,
    pub inference_ms: f64,
    pub postprocess_ms: f64,
    /// Frames in the (largest) batch the frames ran in.
    pub batch_size: usize,
}

impl Timings {
    /// Each stage the slower of the two (a frame set's timings from its frames').
    pub fn max(self, o: Timings) -> Timings {
        Timings {
            queue_ms: self.queue_ms.max(o.queue_ms),
            preprocess_ms: self.preprocess_ms.max(o.preprocess_ms),
            inference_ms: self.inference_ms.max(o.inference_ms),
            postprocess_ms: self.postprocess_ms.max(o.postprocess_ms),
            batch_size: self.batch_size.max(o.batch_size),
        }
    }
}

/// Milliseconds of a duration, as [`Timings`] holds them.
pub fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

/// Detections for one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageDetections {
    pub width: u32,
    pub height: u32,
    pub detections: Vec<Detection>,
}

/// A model and what it takes to run it end to end.
pub struct Pipeline {
    pub model: Model,
    pre: Preprocessor,
}

impl Pipeline {
    pub fn new(model: Model) -> Self {
        let pre = Preprocessor::new(&model.spec.input);
        Pipeline { model, pre }
    }

    pub fn spec(&self) -> &ModelSpec {
        &self.model.spec
    }

    /// Runs `frames` through ONNX Runtime as one batch (a slot per window of a tiled frame).
    pub fn infer<'a>(
        &mut self,
        frames: impl ExactSizeIterator<Item = &'a PreparedFrame>,
    ) -> Result<Vec<HeadOutput>> {
        let mut input = Vec::with_capacity(frames.len() * self.pre.slot_len());
        let mut n = 0;
        for f in frames {
            input.extend_from_slice(&f.tensor);
            n += f.slots();
        }
        self.model.run(input, n)
    }

    /// Decode + NMS + mapping to the original image for the frame whose first slot of a
    /// batch's heads is `slot` ([`first_slots`]; a frame's index when no frame is tiled).
    pub fn postprocess(
        &self,
        heads: &[HeadOutput],
        slot: usize,
        frame: &PreparedFrame,
        opts: &DetectOptions,
    ) -> Result<ImageDetections> {
        Ok(ImageDetections {
            width: frame.width,
            height: frame.height,
            detections: postprocess_frame(&self.model.spec, heads, slot, frame, opts)?,
        })
    }

    /// Runs decoded `images` through the model as one batch: every stage, in this thread.
    pub fn detect(
        &mut self,
        images: &[RgbImage],
        opts: &DetectOptions,
    ) -> Result<(Vec<ImageDetections>, Timings)> {
        self.detect_each(images, opts, prepare)
    }

    /// Runs encoded JPEG/PNG `images` through the model as one batch, decoding them as the
    /// server does ([`prepare_encoded`]).
    pub fn detect_encoded(
        &mut self,
        images: &[&[u8]],
        limits: ImageLimits,
        dct_scaling: bool,
        opts: &DetectOptions,
    ) -> Result<(Vec<ImageDetections>, Timings)> {
        self.detect_each(images, opts, |pre, b| {
            prepare_encoded(pre, b, limits, dct_scaling)
        })
    }

    /// [`Pipeline::detect_encoded`] with each image also run as `tiling`'s windows
    /// ([`prepare_tiled`]), in one batch.
    pub fn detect_tiled_encoded(
        &mut self,
        images: &[&[u8]],
        limits: ImageLimits,
        tiling: Tiling,
        opts: &DetectOptions,
    ) -> Result<(Vec<ImageDetections>, Timings)> {
        self.detect_each(images, opts, |pre, b| prepare_tiled(pre, b, limits, tiling))
    }

    /// [`prepare_image`] with this pipeline's preprocessor.
    pub fn prepare_image(
        &mut self,
        bytes: &[u8],
        limits: ImageLimits,
        dct_scaling: bool,
        tiles: Option<Tiling>,
    ) -> Result<PreparedFrame> {
        prepare_image(&mut self.pre, bytes, limits, dct_scaling, tiles)
    }

    /// Prepares each of `items` (after checking `opts`), then runs them as one batch.
    fn detect_each<T>(
        &mut self,
        items: &[T],
        opts: &DetectOptions,
        mut prepare: impl FnMut(&mut Preprocessor, &T) -> Result<PreparedFrame>,
    ) -> Result<(Vec<ImageDetections>, Timings)> {
        opts.validate()?;
        let t0 = Instant::now();
        let frames = items
            .iter()
            .map(|it| prepare(&mut self.pre, it))
            .collect::<Result<Vec<_>>>()?;
        self.run_prepared(&frames, opts, t0)
    }

    /// [`prepare_encoded`] with this pipeline's preprocessor.
    pub fn prepare_encoded(
        &mut self,
        bytes: &[u8],
        limits: ImageLimits,
        dct_scaling: bool,
    ) -> Result<PreparedFrame> {
        prepare_encoded(&mut self.pre, bytes, limits, dct_scaling)
    }

    /// Inference and postprocessing of frames prepared since `t0` (their preprocessing time).
    pub fn run_prepared(
        &mut self,
        frames: &[PreparedFrame],
        opts: &DetectOptions,
        t0: Instant,
    ) -> Result<(Vec<ImageDetections>, Timings)> {
        opts.validate()?;
        if frames.is_empty() {
            return Ok((Vec::new(), Timings::default()));
        }
        let t1 = Instant::now();
        let heads = self.infer(frames.iter())?;
        let t2 = Instant::now();
        let results = frames
            .iter()
            .zip(first_slots(frames.iter()))
            .map(|(f, slot)| self.postprocess(&heads, slot, f, opts))
            .collect::<Result<Vec<_>>>()?;
        let timings = Timings {
            queue_ms: 0.0,
            preprocess_ms: ms(t1 - t0),
            inference_ms: ms(t2 - t1),
            postprocess_ms: ms(t2.elapsed()),
            batch_size: frames.len(),
        };
        Ok((results, timings))
    }
}

/// Decode + NMS + mapping for batch element `i` of a model run (the postprocessing stage on
/// its own: the benchmarks and the golden test feed it raw heads).
pub fn postprocess(
    spec: &ModelSpec,
    heads: &[HeadOutput],
    i: usize,
    placement: &Placement,
    width: u32,
    height: u32,
    opts: &DetectOptions,
) -> Result<Vec<Detection>> {
    let views: Vec<_> = heads.iter().map(|h| h.view(i)).collect();
    let cands = decode(spec, &views, opts.score_threshold);
    let kept = nms(cands, &opts.nms);
    detections(spec, &kept, &placement.to_original, width, height, opts)
}

/// Kept candidates as detections in the `width`×`height` original, through `to_original`
/// (after refusing RLE masks over the column limit).
fn detections(
    spec: &ModelSpec,
    kept: &[Candidate],
    to_original: &Transform,
    width: u32,
    height: u32,
    opts: &DetectOptions,
) -> Result<Vec<Detection>> {
    if opts.masks == MaskFormat::Rle {
        check_mask_columns(kept, to_original, width, opts.max_mask_columns)?;
    }
    Ok(kept
        .iter()
        .map(|c| to_detection(spec, c, to_original, width, height, opts.masks))
        .collect())
}

/// [`postprocess`] for a prepared frame whose first slot of `heads` is `slot` (tiled or not).
pub fn postprocess_frame(
    spec: &ModelSpec,
    heads: &[HeadOutput],
    slot: usize,
    frame: &PreparedFrame,
    opts: &DetectOptions,
) -> Result<Vec<Detection>> {
    if frame.windows.is_empty() {
        postprocess(
            spec,
            heads,
            slot,
            &frame.placement,
            frame.width,
            frame.height,
            opts,
        )
    } else {
        postprocess_tiled(spec, heads, slot, frame, opts)
    }
}

/// [`postprocess`] for a tiled frame whose slots start at `first` (the whole frame first):
/// every window's candidates in the frame's pixels, without those its inner edges cut or the
/// whole frame has no evidence of, merged by one NMS, then without fragments
/// ([`crate::engine::tiles`]).
fn postprocess_tiled(
    spec: &ModelSpec,
    heads: &[HeadOutput],
    first: usize,
    frame: &PreparedFrame,
    opts: &DetectOptions,
) -> Result<Vec<Detection>> {
    let mut all = Vec::new();
    let mut evidence = Vec::new();
    for (k, (w, p)) in frame.windows.iter().enumerate() {
        let views: Vec<_> = heads.iter().map(|h| h.view(first + k)).collect();
        if k == 0 {
            // The whole frame, decoded down to the evidence score.
            let low = opts.score_threshold.min(tiles::EVIDENCE_SCORE);
            let whole = tiles::window_candidates(decode(spec, &views, low), &p.to_original, w);
            evidence = tiles::evidence(&whole);
            all.extend(
                whole
                    .into_iter()
                    .filter(|c| c.score >= opts.score_threshold),
            );
        } else {
            let cands = decode(spec, &views, opts.score_threshold);
            let cands = tiles::window_candidates(cands, &p.to_original, w);
            all.extend(tiles::confirmed(cands, &evidence));
        }
    }
    let kept = tiles::drop_fragments(nms(all, &opts.nms));
    // The candidates are in the frame's pixels already.
    let (width, height) = (frame.width, frame.height);
    detections(spec, &kept, &Transform::IDENTITY, width, height, opts)
}

/// Refuses an image whose RLE masks would cover more than `limit` columns in all, before any
/// is rasterised (the work and the RLE size both grow with the columns).
fn check_mask_columns(
    kept: &[Candidate],
    to_original: &Transform,
    width: u32,
    limit: u64,
) -> Result<()> {
    let w = width as f64;
    let columns: f64 = kept
        .iter()
        .map(|c| {
            let env = c.shape.transformed(to_original).envelope();
            (env[2].clamp(0.0, w) - env[0].clamp(0.0, w)).ceil() + 1.0
        })
        .sum();
    if columns > limit as f64 {
        return Err(Error::ResponseTooLarge(format!(
            "the masks of {} detections would cover {columns:.0} image columns, over the limit of {limit} per image; ask for fewer (max_detections, score_threshold) or masks=polygon",
            kept.len()
        )));
    }
    Ok(())
}
