//! The Open Inference Protocol (KServe v2, what Triton, KServe and MLServer speak), the part
//! both transports share: the tensors each model offers, a request's tensors → the service,
//! and the answer's tensors. `http/v2.rs` and `grpc/v2.rs` only move these in and out of JSON
//! (with the binary tensor extension) and protobuf.
//!
//! Each model offers:
//! - input `IMAGE` BYTES [N] (encoded JPEG/PNG; N ≤ 8 frames form one frame set, one batch),
//!   optional input `CAMERA` BYTES [N] (names); outputs `DETECTIONS` BYTES [N] (each the JSON
//!   of that camera's result, as `/v1` answers it) and `MASKS` BYTES [N] (each the JSON list
//!   of its detections' COCO RLEs; asking for it turns `masks` to `rle`);
//! - input `RAW_IMAGE` UINT8: raw camera frames, the same outputs as `IMAGE`. Shape
//!   [N, H, W, 3] is N packed RGB8 frames (BGR8 with the request parameter
//!   `pixel_format: "BGR8"`); shape [N, L] is N buffers of L bytes each, laid out as the request
//!   parameters `pixel_format` (NV12, YUYV, UYVY, RGB8, BGR8), `width`, `height` and optionally
//!   `stride` say (docs/api.md, "Raw frames");
//! - input `images` FP32 [N, 3, H, W] (already preprocessed), outputs the raw heads by their
//!   graph names, FP32 [N, C, h, w]: the plain-tensor path perf_analyzer drives.
//!
//! Request parameters `score_threshold`, `iou_threshold`, `max_detections`, `masks` are the
//! detect options. Both paths go through the same admission, batcher and metrics as `/v1`.

use bytes::Bytes;

use crate::engine::contract::ModelSpec;
use crate::engine::detection::MaskFormat;
use crate::engine::preprocess::{PixelFormat, RawLayout};
use crate::server::error::{ApiError, ErrorKind};
use std::sync::Arc;

use crate::server::registry::ModelEntry;
use crate::server::service::{FrameBytes, FrameInput, MAX_CAMERAS, Service};

mod params;
mod tensor;

use params::{CLIENT_PARAMS, options};

pub use tensor::{Data, Param, Tensor, elements, raw_data, region_of, write_raw};

pub const IMAGE: &str = "IMAGE";
pub const CAMERA: &str = "CAMERA";
pub const DETECTIONS: &str = "DETECTIONS";
pub const MASKS: &str = "MASKS";
pub const IMAGES: &str = "images";
pub const RAW_IMAGE: &str = "RAW_IMAGE";

#[derive(Debug, Clone, Default)]
pub struct InferRequest {
    pub id: String,
    pub parameters: Vec<(String, Param)>,
    pub inputs: Vec<Tensor>,
    /// The outputs asked for; empty = all that the inputs produce.
    pub outputs: Vec<String>,
}

#[derive(Debug, Clone)]
pub struct InferResponse {
    pub model_name: String,
    pub model_version: String,
    pub id: String,
    pub outputs: Vec<Tensor>,
}

/// A tensor's description in model metadata (−1: any size).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TensorMeta {
    pub name: String,
    pub datatype: &'static str,
    pub shape: Vec<i64>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct ModelMetadata {
    pub name: String,
    pub versions: Vec<String>,
    pub platform: &'static str,
    pub inputs: Vec<TensorMeta>,
    pub outputs: Vec<TensorMeta>,
}

fn bad(message: impl Into<String>) -> ApiError {
    ApiError::new(ErrorKind::InvalidRequest, message)
}

/// The entry of `name` at `version`: empty asks for the serving one; else it must be the
/// serving version's id (the sha256 prefix of its graph), since one version serves at a time.
pub fn model(svc: &Service, name: &str, version: &str) -> Result<Arc<ModelEntry>, ApiError> {
    let entry = svc.model(name)?;
    let serving = entry.current().id.clone();
    if !version.is_empty() && version != serving {
        return Err(ApiError::new(
            ErrorKind::ModelNotFound,
            format!(
                "model {:?} has no version {:?} (it serves version {serving:?})",
                entry.name,
                version.chars().take(32).collect::<String>()
            ),
        ));
    }
    Ok(entry)
}

/// What model `name` at `version` offers; `model_not_ready` until its graph is loaded.
pub fn model_metadata(svc: &Service, name: &str, version: &str) -> Result<ModelMetadata, ApiError> {
    let entry = model(svc, name, version)?;
    let spec = entry.spec().ok_or_else(|| {
        ApiError::new(
            ErrorKind::ModelNotReady,
            format!("model {:?} is not ready", entry.name),
        )
    })?;
    Ok(metadata(&entry, &spec))
}

/// What a loaded model offers (its contract tells the input size and the heads).
fn metadata(entry: &ModelEntry, spec: &ModelSpec) -> ModelMetadata {
    let any = || vec![-1];
    let bytes = |name: &str| TensorMeta {
        name: name.into(),
        datatype: "BYTES",
        shape: any(),
    };
    let mut outputs = vec![bytes(DETECTIONS), bytes(MASKS)];
    for (i, name) in spec.outputs.iter().enumerate() {
        let (h, w) = spec.head_size(i);
        outputs.push(TensorMeta {
            name: name.clone(),
            datatype: "FP32",
            shape: vec![-1, spec.head_channels() as i64, h as i64, w as i64],
        });
    }
    ModelMetadata {
        name: entry.name.clone(),
        versions: vec![entry.current().id.clone()],
        platform: "onnxruntime_onnx",
        inputs: vec![
            bytes(IMAGE),
            bytes(CAMERA),
            TensorMeta {
                name: RAW_IMAGE.into(),
                datatype: "UINT8",
                shape: vec![-1, -1, -1, 3],
            },
            TensorMeta {
                name: IMAGES.into(),
                datatype: "FP32",
                shape: vec![-1, 3, spec.input.height as i64, spec.input.width as i64],
            },
        ],
        outputs,
    }
}

fn find<'a>(req: &'a InferRequest, name: &str) -> Option<&'a Tensor> {
    req.inputs.iter().find(|t| t.name == name)
}

/// Runs a request: the frame-set path for `IMAGE`, the plain-tensor path for `images`.
pub async fn infer(
    svc: &Service,
    entry: &ModelEntry,
    mut req: InferRequest,
    deadline: Option<tokio::time::Instant>,
) -> Result<InferResponse, ApiError> {
    for t in &mut req.inputs {
        if let Data::Region {
            datatype,
            region,
            offset,
            byte_size,
        } = &t.data
        {
            if t.name == RAW_IMAGE && datatype == "UINT8" {
                // Raw frames stay where they are until each is preprocessed (shm.rs).
                continue;
            }
            let bytes = svc.shm.read(region, *offset, *byte_size)?;
            t.data = raw_data(datatype, &bytes, elements(&t.shape)?)?;
        }
    }
    for t in &req.inputs {
        if ![IMAGE, CAMERA, IMAGES, RAW_IMAGE].contains(&t.name.as_str()) {
            return Err(bad(format!(
                "unknown input {:?} (IMAGE, RAW_IMAGE, CAMERA or images)",
                t.name.chars().take(64).collect::<String>()
            )));
        }
        let len = match &t.data {
            Data::Region { byte_size, .. } => usize::try_from(*byte_size).unwrap_or(usize::MAX),
            d => d.len(),
        };
        if elements(&t.shape)? != len {
            return Err(bad(format!(
                "input {}: shape {:?} but {} elements",
                t.name,
                t.shape,
                t.data.len()
            )));
        }
    }
    let call = Call {
        svc,
        entry,
        req: &req,
        deadline,
    };
    let (model_version, outputs) = if let Some(images) = find(&req, IMAGE) {
        call.frames(images).await?
    } else if let Some(raw) = find(&req, RAW_IMAGE) {
        call.raw_frames(raw).await?
    } else if let Some(tensor) = find(&req, IMAGES) {
        call.tensors(tensor).await?
    } else {
        return Err(bad("the request has no IMAGE, RAW_IMAGE or images input"));
    };
    Ok(InferResponse {
        model_name: entry.name.clone(),
        model_version,
        id: req.id,
        outputs,
    })
}

fn wanted(req: &InferRequest, name: &str) -> bool {
    req.outputs.is_empty() || req.outputs.iter().any(|o| o == name)
}

/// One request on its way through the service.
struct Call<'a> {
    svc: &'a Service,
    entry: &'a ModelEntry,
    req: &'a InferRequest,
    deadline: Option<tokio::time::Instant>,
}

impl Call<'_> {
    async fn frames(&self, images: &Tensor) -> Result<(String, Vec<Tensor>), ApiError> {
        let Data::Bytes(images_data) = &images.data else {
            return Err(bad("input IMAGE is BYTES (encoded JPEG or PNG images)"));
        };
        let n = images_data.len();
        if n == 0 || n > MAX_CAMERAS || images.shape.len() != 1 {
            return Err(bad(format!(
                "input IMAGE has shape [N], N of 1 to {MAX_CAMERAS} frames"
            )));
        }
        let cameras = self.cameras(n)?;
        let frames = cameras
            .into_iter()
            .zip(images_data.iter().cloned())
            .map(|(camera, bytes)| FrameInput::encoded(camera, bytes))
            .collect();
        self.answer(frames, n, false).await
    }

    /// `RAW_IMAGE`: N raw frames, [N, H, W, 3] RGB8/BGR8 or [N, L] buffers laid out as the
    /// parameters say; each frame's layout is checked against its bytes before it is read.
    async fn raw_frames(&self, input: &Tensor) -> Result<(String, Vec<Tensor>), ApiError> {
        let data: FrameBytes = match &input.data {
            Data::Uint8(data) => data.clone().into(),
            Data::Region {
                region,
                offset,
                byte_size,
                ..
            } => FrameBytes::Shared(self.svc.shm.part(region, *offset, *byte_size)?),
            _ => return Err(bad("input RAW_IMAGE is UINT8")),
        };
        let dims: Vec<usize> = input
            .shape
            .iter()
            .map(|d| usize::try_from(*d).unwrap_or(0))
            .collect();
        let n = dims.first().copied().unwrap_or(0);
        if n == 0 || n > MAX_CAMERAS {
            return Err(bad(format!(
                "input RAW_IMAGE has N of 1 to {MAX_CAMERAS} frames first, not shape {:?}",
                input.shape
            )));
        }
        let param = |k: &str| {
            self.req
                .parameters
                .iter()
                .find(|(name, _)| name == k)
                .map(|(_, p)| p)
        };
        let count = |k: &str| -> Result<Option<u32>, ApiError> {
            match param(k) {
                None => Ok(None),
                Some(Param::Int(v)) => u32::try_from(*v).map(Some).map_err(|_| {
                    ApiError::new(
                        ErrorKind::InvalidParameter,
                        format!("parameter {k} must be a whole number from 0 to 4294967295"),
                    )
                }),
                Some(_) => Err(ApiError::new(
                    ErrorKind::InvalidParameter,
                    format!("parameter {k} must be an integer"),
                )),
            }
        };
        let format = match param("pixel_format") {
            None => None,
            Some(Param::Str(s)) => Some(
                PixelFormat::parse(s)
                    .map_err(|e| ApiError::new(ErrorKind::InvalidParameter, e.to_string()))?,
            ),
            Some(_) => {
                return Err(ApiError::new(
                    ErrorKind::InvalidParameter,
                    "parameter pixel_format must be a string",
                ));
            }
        };
        let layout = match dims.as_slice() {
            [_, h, w, 3] => {
                let format = match format {
                    None | Some(PixelFormat::Rgb8) => PixelFormat::Rgb8,
                    Some(PixelFormat::Bgr8) => PixelFormat::Bgr8,
                    Some(f) => {
                        return Err(bad(format!(
                            "RAW_IMAGE [N, H, W, 3] holds RGB8 or BGR8 frames, not {}: send {} as [N, bytes]",
                            f.as_str(),
                            f.as_str()
                        )));
                    }
                };
                if count("width")?.is_some()
                    || count("height")?.is_some()
                    || count("stride")?.is_some()
                {
                    return Err(ApiError::new(
                        ErrorKind::InvalidParameter,
                        "RAW_IMAGE [N, H, W, 3] takes its size from its shape: no width, height or stride",
                    ));
                }
                RawLayout {
                    format,
                    width: u32::try_from(*w).unwrap_or(u32::MAX),
                    height: u32::try_from(*h).unwrap_or(u32::MAX),
                    stride: 0,
                }
            }
            [_, _] => {
                let need = |k: &str| {
                    ApiError::new(
                        ErrorKind::InvalidParameter,
                        format!(
                            "RAW_IMAGE [N, bytes] needs the parameter {k} (pixel_format, width, height; optionally stride)"
                        ),
                    )
                };
                RawLayout {
                    format: format.ok_or_else(|| need("pixel_format"))?,
                    width: count("width")?.ok_or_else(|| need("width"))?,
                    height: count("height")?.ok_or_else(|| need("height"))?,
                    stride: count("stride")?.unwrap_or(0),
                }
            }
            _ => {
                return Err(bad(format!(
                    "input RAW_IMAGE has shape [N, H, W, 3] or [N, bytes], not {:?}",
                    input.shape
                )));
            }
        };
        let cameras = self.cameras(n)?;
        let frames = cameras
            .into_iter()
            .enumerate()
            .map(|(i, camera)| FrameInput {
                camera,
                bytes: match &data {
                    FrameBytes::Inline(b) => {
                        let per_frame = b.len() / n;
                        b.slice(i * per_frame..(i + 1) * per_frame).into()
                    }
                    FrameBytes::Shared(part) => FrameBytes::Shared(part.split(i, n)),
                },
                raw: Some(layout),
            })
            .collect();
        self.answer(frames, n, true).await
    }

    /// The camera names of N frames: the `CAMERA` input, else FV, MVL, MVR, RV for four.
    fn cameras(&self, n: usize) -> Result<Vec<String>, ApiError> {
        match find(self.req, CAMERA) {
            None if n == 4 => Ok(["FV", "MVL", "MVR", "RV"].map(String::from).to_vec()),
            None => Ok((0..n).map(|i| format!("camera{i}")).collect()),
            Some(Tensor {
                data: Data::Bytes(names),
                ..
            }) if names.len() == n => names
                .iter()
                .map(|b| String::from_utf8(b.to_vec()).map_err(|_| bad("CAMERA names are UTF-8")))
                .collect(),
            Some(_) => Err(bad("input CAMERA is BYTES with one name per frame")),
        }
    }

    /// Runs a frame set and answers DETECTIONS (and MASKS).
    async fn answer(
        &self,
        frames: Vec<FrameInput>,
        n: usize,
        raw: bool,
    ) -> Result<(String, Vec<Tensor>), ApiError> {
        let (svc, entry, req, deadline) = (self.svc, self.entry, self.req, self.deadline);
        for o in &req.outputs {
            if o != DETECTIONS && o != MASKS {
                return Err(bad(format!(
                    "with IMAGE or RAW_IMAGE the outputs are DETECTIONS and MASKS, not {:?}",
                    o.chars().take(64).collect::<String>()
                )));
            }
        }
        let masks_asked = req.outputs.iter().any(|o| o == MASKS);
        let opts = options(
            &req.parameters,
            masks_asked,
            raw,
            svc.config.tiles.for_model(&entry.name),
        )?;
        let result = svc
            .detect_frames(&entry.name, frames, opts, deadline)
            .await?;
        let mut outputs = Vec::new();
        let shape = vec![n as i64];
        if wanted(req, DETECTIONS) {
            let json = result
                .cameras
                .iter()
                .map(|c| {
                    serde_json::to_vec(c)
                        .map(Bytes::from)
                        .map_err(ApiError::internal)
                })
                .collect::<Result<_, _>>()?;
            outputs.push(Tensor {
                name: DETECTIONS.into(),
                shape: shape.clone(),
                data: Data::Bytes(json),
            });
        }
        if masks_asked || (req.outputs.is_empty() && opts.masks == MaskFormat::Rle) {
            let json = result
                .cameras
                .iter()
                .map(|c| {
                    let rles: Vec<_> = c.detections.iter().map(|d| &d.segmentation).collect();
                    serde_json::to_vec(&rles)
                        .map(Bytes::from)
                        .map_err(ApiError::internal)
                })
                .collect::<Result<_, _>>()?;
            outputs.push(Tensor {
                name: MASKS.into(),
                shape,
                data: Data::Bytes(json),
            });
        }
        Ok((result.model_version, outputs))
    }

    async fn tensors(&self, input: &Tensor) -> Result<(String, Vec<Tensor>), ApiError> {
        let (svc, entry, req, deadline) = (self.svc, self.entry, self.req, self.deadline);
        let Data::Fp32(values) = &input.data else {
            return Err(bad("input images is FP32 [N, 3, H, W]"));
        };
        if input.shape.len() != 4 {
            return Err(bad(format!(
                "input images has shape [N, 3, H, W], not {:?}",
                input.shape
            )));
        }
        if !req
            .parameters
            .iter()
            .all(|(k, _)| CLIENT_PARAMS.contains(&k.as_str()))
        {
            return Err(ApiError::new(
                ErrorKind::InvalidParameter,
                "the images path takes no detect parameters",
            ));
        }
        // The shape is checked against the contract before anything runs.
        if let Some(spec) = entry.spec() {
            let want = [3, i64::from(spec.input.height), i64::from(spec.input.width)];
            if input.shape[1..] != want {
                return Err(bad(format!(
                    "input images has shape {:?}, the model takes [N, 3, {}, {}]",
                    input.shape, spec.input.height, spec.input.width
                )));
            }
        }
        let n = usize::try_from(input.shape[0]).unwrap_or(0);
        let (spec, version, heads) = svc.infer_tensors(&entry.name, values, n, deadline).await?;
        let outputs = spec
            .outputs
            .iter()
            .enumerate()
            .zip(heads)
            .filter(|((_, name), _)| wanted(req, name))
            .map(|((i, name), data)| {
                let (h, w) = spec.head_size(i);
                Tensor {
                    name: name.clone(),
                    shape: vec![n as i64, spec.head_channels() as i64, h as i64, w as i64],
                    data: Data::Fp32(data),
                }
            })
            .collect();
        Ok((version, outputs))
    }
}
