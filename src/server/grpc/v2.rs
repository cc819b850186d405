//! The Open Inference Protocol over gRPC: `inference.GRPCInferenceService` (KServe v2, as
//! Triton serves it) on the same port as `fisheyedet.v1`, so tritonclient.grpc and KServe's
//! generated clients work unchanged. Tensors travel as `raw_input_contents` /
//! `raw_output_contents` (what tritonclient sends) or typed `contents`; their meaning is
//! `server/oip.rs`'s, errors are the gRPC status of `/v1`'s table.

use std::sync::Arc;
use std::time::Instant;

use bytes::Bytes;
use tonic::{Request, Response, Status};

use crate::server::error::{ApiError, ErrorKind};
use crate::server::grpc::convert::{deadline, status};
use crate::server::grpc::pb::inference as v2;
use crate::server::grpc::pb::inference::grpc_inference_service_server::GrpcInferenceService;
use crate::server::grpc::record;
use crate::server::oip::{self, Data, InferRequest, Param, Tensor};
use crate::server::service::Service;

pub struct V2 {
    pub svc: Arc<Service>,
}

impl V2 {
    fn entry(
        &self,
        name: &str,
        version: &str,
    ) -> Result<Arc<crate::server::registry::ModelEntry>, Status> {
        oip::model(&self.svc, name, version).map_err(status)
    }

    async fn infer(
        &self,
        r: v2::ModelInferRequest,
        deadline: Option<tokio::time::Instant>,
    ) -> Result<v2::ModelInferResponse, ApiError> {
        let entry = oip::model(&self.svc, &r.model_name, &r.model_version)?;
        let request = request(r)?;
        Ok(response(
            oip::infer(&self.svc, &entry, request, deadline).await?,
        ))
    }
}

fn param(p: &v2::InferParameter) -> Result<Param, ApiError> {
    use v2::infer_parameter::ParameterChoice as C;
    Ok(match &p.parameter_choice {
        Some(C::BoolParam(b)) => Param::Bool(*b),
        Some(C::Int64Param(i)) => Param::Int(*i),
        Some(C::Uint64Param(u)) => Param::Int(i64::try_from(*u).unwrap_or(i64::MAX)),
        Some(C::DoubleParam(d)) => Param::Float(*d),
        Some(C::StringParam(s)) => Param::Str(s.clone()),
        None => {
            return Err(ApiError::new(
                ErrorKind::InvalidParameter,
                "a parameter without a value",
            ));
        }
    })
}

/// A decoded ModelInferRequest as the protocol's request (public for the fuzz harness).
pub fn request(r: v2::ModelInferRequest) -> Result<InferRequest, ApiError> {
    let bad = |m: String| ApiError::new(ErrorKind::InvalidRequest, m);
    if !r.raw_input_contents.is_empty() && r.raw_input_contents.len() != r.inputs.len() {
        return Err(bad(format!(
            "{} raw_input_contents for {} inputs",
            r.raw_input_contents.len(),
            r.inputs.len()
        )));
    }
    let mut inputs = Vec::with_capacity(r.inputs.len());
    for (i, t) in r.inputs.into_iter().enumerate() {
        let n = oip::elements(&t.shape)?;
        let p = |k: &str| t.parameters.get(k).map(param).transpose();
        let region = oip::region_of(
            &t.name,
            &t.datatype,
            p("shared_memory_region")?.as_ref(),
            p("shared_memory_byte_size")?.as_ref(),
            p("shared_memory_offset")?.as_ref(),
        )?;
        let data = match (r.raw_input_contents.get(i), t.contents) {
            (None, None) if region.is_some() => region.unwrap_or(Data::Uint8(Bytes::new())),
            _ if region.is_some() => {
                return Err(bad(format!(
                    "input {}: give shared_memory_region or the data, not both",
                    t.name
                )));
            }
            (Some(raw), None) => oip::raw_data(&t.datatype, raw, n)?,
            (None, Some(c)) if t.datatype == "BYTES" => {
                Data::Bytes(c.bytes_contents.into_iter().map(Bytes::from).collect())
            }
            (None, Some(c)) if t.datatype == "FP32" => Data::Fp32(c.fp32_contents),
            (None, Some(c)) if t.datatype == "UINT8" => Data::Uint8(Bytes::from(
                c.uint_contents
                    .iter()
                    .map(|v| u8::try_from(*v))
                    .collect::<Result<Vec<u8>, _>>()
                    .map_err(|_| bad(format!("input {}: UINT8 contents are 0 to 255", t.name)))?,
            )),
            _ => {
                return Err(bad(format!(
                    "input {}: give raw_input_contents or BYTES/FP32/UINT8 contents",
                    t.name
                )));
            }
        };
        inputs.push(Tensor {
            name: t.name,
            shape: t.shape,
            data,
        });
    }
    let mut parameters: Vec<(String, Param)> = r
        .parameters
        .iter()
        .map(|(k, v)| Ok((k.clone(), param(v)?)))
        .collect::<Result<_, ApiError>>()?;
    parameters.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(InferRequest {
        id: r.id,
        parameters,
        inputs,
        outputs: r.outputs.into_iter().map(|o| o.name).collect(),
    })
}

fn response(r: oip::InferResponse) -> v2::ModelInferResponse {
    let mut raw = Vec::with_capacity(r.outputs.len());
    let outputs = r
        .outputs
        .into_iter()
        .map(|t| {
            let mut buf = Vec::new();
            oip::write_raw(&t.data, &mut buf);
            raw.push(buf);
            v2::model_infer_response::InferOutputTensor {
                name: t.name,
                datatype: t.data.datatype().into(),
                shape: t.shape,
                ..Default::default()
            }
        })
        .collect();
    v2::ModelInferResponse {
        model_name: r.model_name,
        model_version: r.model_version,
        id: r.id,
        outputs,
        raw_output_contents: raw,
        ..Default::default()
    }
}

#[tonic::async_trait]
impl GrpcInferenceService for V2 {
    async fn model_infer(
        &self,
        req: Request<v2::ModelInferRequest>,
    ) -> Result<Response<v2::ModelInferResponse>, Status> {
        let (t0, deadline) = (Instant::now(), deadline(&req));
        let model = req.get_ref().model_name.clone();
        let result = self.infer(req.into_inner(), deadline).await;
        record(&self.svc, &model, "grpc_v2_infer", t0, &result);
        result.map(Response::new).map_err(status)
    }

    async fn system_shared_memory_status(
        &self,
        req: Request<v2::SystemSharedMemoryStatusRequest>,
    ) -> Result<Response<v2::SystemSharedMemoryStatusResponse>, Status> {
        let regions = self.svc.shm.status(&req.get_ref().name).map_err(status)?;
        Ok(Response::new(v2::SystemSharedMemoryStatusResponse {
            regions: regions
                .into_iter()
                .map(|r| {
                    let s = v2::system_shared_memory_status_response::RegionStatus {
                        name: r.name.clone(),
                        key: r.key,
                        offset: r.offset,
                        byte_size: r.byte_size,
                    };
                    (r.name, s)
                })
                .collect(),
        }))
    }

    async fn system_shared_memory_register(
        &self,
        req: Request<v2::SystemSharedMemoryRegisterRequest>,
    ) -> Result<Response<v2::SystemSharedMemoryRegisterResponse>, Status> {
        let r = req.into_inner();
        self.svc
            .shm
            .register(&r.name, &r.key, r.offset, r.byte_size)
            .map_err(status)?;
        Ok(Response::new(v2::SystemSharedMemoryRegisterResponse {}))
    }

    async fn system_shared_memory_unregister(
        &self,
        req: Request<v2::SystemSharedMemoryUnregisterRequest>,
    ) -> Result<Response<v2::SystemSharedMemoryUnregisterResponse>, Status> {
        self.svc.shm.unregister(&req.get_ref().name);
        Ok(Response::new(v2::SystemSharedMemoryUnregisterResponse {}))
    }

    /// Live while no inference worker is stuck (as `/health/live`).
    async fn server_live(
        &self,
        _: Request<v2::ServerLiveRequest>,
    ) -> Result<Response<v2::ServerLiveResponse>, Status> {
        Ok(Response::new(v2::ServerLiveResponse {
            live: self.svc.stuck().is_none(),
        }))
    }

    async fn server_ready(
        &self,
        _: Request<v2::ServerReadyRequest>,
    ) -> Result<Response<v2::ServerReadyResponse>, Status> {
        Ok(Response::new(v2::ServerReadyResponse {
            ready: self.svc.ready(),
        }))
    }

    async fn model_ready(
        &self,
        req: Request<v2::ModelReadyRequest>,
    ) -> Result<Response<v2::ModelReadyResponse>, Status> {
        let entry = self.entry(&req.get_ref().name, &req.get_ref().version)?;
        let ready = entry.is_ready();
        Ok(Response::new(v2::ModelReadyResponse { ready }))
    }

    async fn server_metadata(
        &self,
        _: Request<v2::ServerMetadataRequest>,
    ) -> Result<Response<v2::ServerMetadataResponse>, Status> {
        Ok(Response::new(v2::ServerMetadataResponse {
            name: "fisheyedet".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            extensions: vec!["binary_tensor_data".into(), "system_shared_memory".into()],
        }))
    }

    async fn model_metadata(
        &self,
        req: Request<v2::ModelMetadataRequest>,
    ) -> Result<Response<v2::ModelMetadataResponse>, Status> {
        let r = req.get_ref();
        let m = oip::model_metadata(&self.svc, &r.name, &r.version).map_err(status)?;
        let tensor = |t: oip::TensorMeta| v2::model_metadata_response::TensorMetadata {
            name: t.name,
            datatype: t.datatype.into(),
            shape: t.shape,
        };
        Ok(Response::new(v2::ModelMetadataResponse {
            name: m.name,
            versions: m.versions,
            platform: m.platform.into(),
            inputs: m.inputs.into_iter().map(tensor).collect(),
            outputs: m.outputs.into_iter().map(tensor).collect(),
        }))
    }
}
