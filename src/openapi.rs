//! The OpenAPI 3 document served at `GET /openapi.json`, generated from the handlers and the
//! response types (utoipa), so it cannot drift from the code.

use utoipa::OpenApi;

use crate::detection::{Detection, EllipseParams, MaskFormat, OrientedBox, Segmentation};
use crate::http::{DetectResponse, ErrorBody, ErrorDetail, Health, ModelList};
use crate::mask::CocoRle;
use crate::service::{CameraResult, FrameSetResult, ModelInfo, StageTimings};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "fisheyedet",
        description = "Object detection for surround-view fisheye cameras: FisheyeDetNet graphs (box, oriented box, ellipse, polar polygon) over ONNX Runtime. Coordinates are original-image pixels, x right, y down; angles turn from +x toward +y.",
    ),
    paths(
        crate::http::list_models,
        crate::http::get_model,
        crate::http::detect,
        crate::http::frames,
        crate::http::live,
        crate::http::ready,
        crate::http::metrics,
    ),
    components(schemas(
        Detection,
        OrientedBox,
        EllipseParams,
        Segmentation,
        CocoRle,
        MaskFormat,
        DetectResponse,
        FrameSetResult,
        CameraResult,
        StageTimings,
        ModelInfo,
        ModelList,
        Health,
        ErrorBody,
        ErrorDetail,
    ))
)]
struct ApiDoc;

pub fn document() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}
