//! A closed-loop load of frame sets over gRPC against a running server (`fisheyedet bench`):
//! each client sends a set, waits for its answer, sends the next, for the whole phase.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::engine::preprocess::RawLayout;
use crate::server::grpc::convert::pb_pixel_format;
use crate::server::grpc::pb;

/// What a phase measured.
#[derive(Debug, Clone, Default)]
pub struct Load {
    /// Latency of each answered set, ms, sorted.
    pub set_ms: Vec<f64>,
    /// Sets answered with an error.
    pub failed: usize,
    pub elapsed: Duration,
}

/// The `p` quantile (0..=1, nearest rank) of sorted values; NaN when there are none.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

impl Load {
    /// Sets answered per second.
    pub fn sets_per_s(&self) -> f64 {
        self.set_ms.len() as f64 / self.elapsed.as_secs_f64()
    }
}

/// Three sets to warm up, then `clients` closed-loop clients for `phase`, each sending
/// `frames` ((camera, encoded image) pairs) as one DetectFrames call to `model` at `grpc`.
pub async fn frame_sets(
    grpc: SocketAddr,
    model: &str,
    frames: &[(&str, Vec<u8>)],
    clients: usize,
    phase: Duration,
) -> Result<Load, String> {
    frame_sets_with(grpc, model, frames, None, clients, phase).await
}

/// [`frame_sets`] with the sets' detect `options` (e.g. tiles).
pub async fn frame_sets_with(
    grpc: SocketAddr,
    model: &str,
    frames: &[(&str, Vec<u8>)],
    options: Option<pb::Options>,
    clients: usize,
    phase: Duration,
) -> Result<Load, String> {
    let frames = frames
        .iter()
        .map(|(camera, image)| pb::Frame {
            camera: (*camera).into(),
            image: image.clone().into(),
            raw: None,
        })
        .collect();
    sets_of(grpc, model, frames, options, clients, phase).await
}

/// [`frame_sets`] with raw frames ((camera, layout, bytes)) sent as `Frame.raw`.
pub async fn raw_frame_sets(
    grpc: SocketAddr,
    model: &str,
    frames: &[(&str, RawLayout, Vec<u8>)],
    clients: usize,
    phase: Duration,
) -> Result<Load, String> {
    let frames = frames
        .iter()
        .map(|(camera, l, data)| pb::Frame {
            camera: (*camera).into(),
            image: Default::default(),
            raw: Some(pb::RawImage {
                format: pb_pixel_format(l.format) as i32,
                width: l.width,
                height: l.height,
                stride: l.stride,
                data: data.clone().into(),
            }),
        })
        .collect();
    sets_of(grpc, model, frames, None, clients, phase).await
}

/// [`frame_sets`] for any frames (encoded or raw).
async fn sets_of(
    grpc: SocketAddr,
    model: &str,
    frames: Vec<pb::Frame>,
    options: Option<pb::Options>,
    clients: usize,
    phase: Duration,
) -> Result<Load, String> {
    let request = Arc::new(pb::DetectFramesRequest {
        model: model.into(),
        frames,
        options,
        ..Default::default()
    });
    let client = pb::detector_client::DetectorClient::new(channel(grpc).await?);
    closed_loop(clients, phase, move || {
        let (mut client, req) = (client.clone(), request.clone());
        async move { client.detect_frames((*req).clone()).await.is_ok() }
    })
    .await
}

/// A gRPC channel with flow-control windows for raw frames.
async fn channel(grpc: SocketAddr) -> Result<tonic::transport::Channel, String> {
    tonic::transport::Endpoint::from_shared(format!("http://{grpc}"))
        .map_err(|e| e.to_string())?
        .initial_stream_window_size(Some(8 << 20))
        .initial_connection_window_size(Some(32 << 20))
        .connect()
        .await
        .map_err(|e| format!("cannot connect to {grpc}: {e}"))
}

/// Frame sets whose frames lie in the registered shared-memory region `region` (as
/// `n` × `layout.byte_len()` bytes from its start), sent as KServe v2 ModelInfer requests
/// naming the region: what a camera client on the same host sends.
pub async fn shm_sets(
    grpc: SocketAddr,
    model: &str,
    region: &str,
    layout: RawLayout,
    n: usize,
    clients: usize,
    phase: Duration,
) -> Result<Load, String> {
    use pb::inference::infer_parameter::ParameterChoice as P;
    use pb::inference::{InferParameter, ModelInferRequest, model_infer_request};
    let param = |c: P| InferParameter {
        parameter_choice: Some(c),
    };
    let len = layout.byte_len();
    let input = model_infer_request::InferInputTensor {
        name: "RAW_IMAGE".into(),
        datatype: "UINT8".into(),
        shape: vec![n as i64, len as i64],
        parameters: [
            (
                "shared_memory_region".to_string(),
                param(P::StringParam(region.into())),
            ),
            (
                "shared_memory_byte_size".to_string(),
                param(P::Int64Param((n as u64 * len) as i64)),
            ),
        ]
        .into(),
        contents: None,
    };
    let request = Arc::new(ModelInferRequest {
        model_name: model.into(),
        parameters: [
            (
                "pixel_format".to_string(),
                param(P::StringParam(layout.format.as_str().into())),
            ),
            (
                "width".to_string(),
                param(P::Int64Param(layout.width.into())),
            ),
            (
                "height".to_string(),
                param(P::Int64Param(layout.height.into())),
            ),
        ]
        .into(),
        inputs: vec![input],
        ..Default::default()
    });
    let client = pb::inference::grpc_inference_service_client::GrpcInferenceServiceClient::new(
        channel(grpc).await?,
    );
    closed_loop(clients, phase, move || {
        let (mut client, req) = (client.clone(), request.clone());
        async move { client.model_infer((*req).clone()).await.is_ok() }
    })
    .await
}

/// Three calls to warm up, then `clients` closed-loop clients calling `send` for `phase`.
async fn closed_loop<F, Fut>(clients: usize, phase: Duration, send: F) -> Result<Load, String>
where
    F: Fn() -> Fut + Clone + Send + 'static,
    Fut: std::future::Future<Output = bool> + Send,
{
    for _ in 0..3 {
        send().await;
    }
    let t0 = Instant::now();
    let tasks: Vec<_> = (0..clients)
        .map(|_| {
            let send = send.clone();
            tokio::spawn(async move {
                let (mut ok, mut failed) = (Vec::new(), 0usize);
                while t0.elapsed() < phase {
                    let t = Instant::now();
                    if send().await {
                        ok.push(t.elapsed().as_secs_f64() * 1000.0);
                    } else {
                        failed += 1;
                    }
                }
                (ok, failed)
            })
        })
        .collect();
    let mut load = Load::default();
    for t in tasks {
        let (ok, failed) = t.await.map_err(|e| e.to_string())?;
        load.set_ms.extend(ok);
        load.failed += failed;
    }
    load.elapsed = t0.elapsed();
    load.set_ms.sort_by(f64::total_cmp);
    Ok(load)
}
