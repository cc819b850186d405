//! The Open Inference Protocol over REST (`/v2`, KServe v2 / Triton), with the binary tensor
//! data extension that `tritonclient.http` uses: a body of `Inference-Header-Content-Length`
//! bytes of JSON, then each binary tensor in input order (`parameters.binary_data_size`); a
//! BYTES tensor's elements are each a 4-byte little-endian length and the bytes. The tensors
//! and their meaning are `server/oip.rs`'s; errors are the protocol's `{"error": "…"}` with
//! the status codes of `/v1`.

use std::sync::Arc;
use std::time::Instant;

use axum::Json;
use axum::Router;
use axum::body::Body;
use axum::extract::{FromRequest, Path, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use bytes::Bytes;
use serde::Deserialize;
use serde_json::value::RawValue;
use serde_json::{Map, Value, json};

use crate::server::error::{ApiError, ErrorKind};
use crate::server::http::error::{body_error, status_of};
use crate::server::http::handlers::{deadline, receive};
use crate::server::oip::{self, Data, InferRequest, Param, Tensor};
use crate::server::service::Service;

const HEADER_LENGTH: &str = "inference-header-content-length";

/// A v2 error: `{"error": "…"}` with the status of its kind.
pub struct V2Error(ApiError);

impl From<ApiError> for V2Error {
    fn from(e: ApiError) -> Self {
        V2Error(e)
    }
}

impl IntoResponse for V2Error {
    fn into_response(self) -> Response {
        (
            status_of(self.0.kind),
            Json(json!({"error": self.0.message})),
        )
            .into_response()
    }
}

pub fn routes() -> Router<Arc<Service>> {
    Router::new()
        .route("/v2", get(server_metadata))
        .route("/v2/health/live", get(live))
        .route("/v2/health/ready", get(ready))
        .route("/v2/models/{name}", get(model_metadata))
        .route(
            "/v2/models/{name}/versions/{version}",
            get(model_metadata_v),
        )
        .route("/v2/models/{name}/ready", get(model_ready))
        .route(
            "/v2/models/{name}/versions/{version}/ready",
            get(model_ready_v),
        )
        .route("/v2/models/{name}/infer", post(infer))
        .route("/v2/models/{name}/versions/{version}/infer", post(infer_v))
}

async fn server_metadata() -> Json<Value> {
    Json(json!({
        "name": "fisheyedet",
        "version": env!("CARGO_PKG_VERSION"),
        "extensions": ["binary_tensor_data", "system_shared_memory"],
    }))
}

async fn live(State(svc): State<Arc<Service>>) -> (StatusCode, Json<Value>) {
    let live = svc.stuck().is_none();
    let code = if live {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (code, Json(json!({"live": live})))
}

async fn ready(State(svc): State<Arc<Service>>) -> (StatusCode, Json<Value>) {
    let ready = svc.ready();
    let code = if ready {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    (code, Json(json!({"ready": ready})))
}

async fn model_metadata(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
) -> Result<Json<oip::ModelMetadata>, V2Error> {
    metadata(&svc, &name, "")
}

async fn model_metadata_v(
    State(svc): State<Arc<Service>>,
    Path((name, version)): Path<(String, String)>,
) -> Result<Json<oip::ModelMetadata>, V2Error> {
    metadata(&svc, &name, &version)
}

fn metadata(svc: &Service, name: &str, version: &str) -> Result<Json<oip::ModelMetadata>, V2Error> {
    Ok(Json(oip::model_metadata(svc, name, version)?))
}

async fn model_ready(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
) -> Result<(StatusCode, Json<Value>), V2Error> {
    readiness(&svc, &name, "")
}

async fn model_ready_v(
    State(svc): State<Arc<Service>>,
    Path((name, version)): Path<(String, String)>,
) -> Result<(StatusCode, Json<Value>), V2Error> {
    readiness(&svc, &name, &version)
}

/// 200 when ready; the protocol answers "not ready" with a 4xx.
fn readiness(
    svc: &Service,
    name: &str,
    version: &str,
) -> Result<(StatusCode, Json<Value>), V2Error> {
    let entry = oip::model(svc, name, version)?;
    let ready = entry.is_ready();
    let code = if ready {
        StatusCode::OK
    } else {
        StatusCode::BAD_REQUEST
    };
    Ok((code, Json(json!({"name": entry.name, "ready": ready}))))
}

async fn infer(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
    headers: HeaderMap,
    req: Request,
) -> Result<Response, V2Error> {
    run(svc, name, String::new(), headers, req).await
}

async fn infer_v(
    State(svc): State<Arc<Service>>,
    Path((name, version)): Path<(String, String)>,
    headers: HeaderMap,
    req: Request,
) -> Result<Response, V2Error> {
    run(svc, name, version, headers, req).await
}

async fn run(
    svc: Arc<Service>,
    name: String,
    version: String,
    headers: HeaderMap,
    req: Request,
) -> Result<Response, V2Error> {
    let t0 = Instant::now();
    let r = async {
        let entry = oip::model(&svc, &name, &version)?;
        let deadline = deadline(&headers)?;
        let limit = svc.config.max_body_bytes;
        let read = async {
            Bytes::from_request(req, &())
                .await
                .map_err(|e| body_error(e.status(), e.body_text(), limit))
        };
        let (body, _room) = receive(&svc, &headers, read).await?;
        let (request, binary) = parse(&headers, body)?;
        let response = oip::infer(&svc, &entry, request, deadline).await?;
        encode(response, &binary)
    }
    .await;
    let status = match &r {
        Ok(_) => "200".to_string(),
        Err(e) => status_of(e.kind).as_str().to_string(),
    };
    svc.observe_request(&name, "v2_infer", &status, t0.elapsed().as_secs_f64());
    r.map_err(V2Error)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonRequest {
    #[serde(default)]
    id: String,
    #[serde(default)]
    parameters: Map<String, Value>,
    inputs: Vec<JsonInput>,
    #[serde(default)]
    outputs: Vec<JsonOutput>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonInput {
    name: String,
    datatype: String,
    shape: Vec<i64>,
    #[serde(default)]
    parameters: Map<String, Value>,
    #[serde(default)]
    data: Option<Box<RawValue>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonOutput {
    name: String,
    #[serde(default)]
    parameters: Map<String, Value>,
}

fn bad(message: impl Into<String>) -> ApiError {
    ApiError::new(ErrorKind::InvalidRequest, message)
}

fn param(v: &Value) -> Result<Param, ApiError> {
    Ok(match v {
        Value::Bool(b) => Param::Bool(*b),
        Value::Number(n) if n.is_i64() => Param::Int(n.as_i64().unwrap_or_default()),
        Value::Number(n) => Param::Float(n.as_f64().unwrap_or(f64::NAN)),
        Value::String(s) => Param::Str(s.clone()),
        _ => {
            return Err(ApiError::new(
                ErrorKind::InvalidParameter,
                "a parameter is a bool, number or string",
            ));
        }
    })
}

/// Which outputs go back as binary data: those asked for with `binary_data`, else all when
/// the request says `binary_data_output`.
pub struct BinaryOutputs {
    all: bool,
    each: Vec<(String, bool)>,
}

impl BinaryOutputs {
    pub fn get(&self, name: &str) -> bool {
        self.each
            .iter()
            .find(|(n, _)| n == name)
            .map_or(self.all, |(_, b)| *b)
    }
}

/// The request, and which outputs go back as binary data (public for the fuzz harness).
pub fn parse(headers: &HeaderMap, body: Bytes) -> Result<(InferRequest, BinaryOutputs), ApiError> {
    let json_len = match headers.get(HEADER_LENGTH) {
        Some(v) => v
            .to_str()
            .ok()
            .and_then(|v| v.trim().parse::<usize>().ok())
            .filter(|n| *n <= body.len())
            .ok_or_else(|| {
                bad(format!(
                    "{HEADER_LENGTH} must be a length within the body ({} bytes)",
                    body.len()
                ))
            })?,
        None => body.len(),
    };
    let head: JsonRequest = serde_json::from_slice(&body[..json_len])
        .map_err(|e| bad(format!("the inference request is not valid JSON: {e}")))?;
    if head.inputs.len() > 3 || head.outputs.len() > 16 {
        return Err(bad("a request has at most 3 inputs and 16 outputs"));
    }
    let mut binary = body.slice(json_len..);
    let mut inputs = Vec::with_capacity(head.inputs.len());
    for i in head.inputs {
        let n = oip::elements(&i.shape)?;
        let size = match i.parameters.get("binary_data_size") {
            Some(v) => Some(
                v.as_u64()
                    .and_then(|s| usize::try_from(s).ok())
                    .ok_or_else(|| bad("binary_data_size is a byte count"))?,
            ),
            None => None,
        };
        let p = |k: &str| i.parameters.get(k).map(param).transpose();
        let region = oip::region_of(
            &i.name,
            &i.datatype,
            p("shared_memory_region")?.as_ref(),
            p("shared_memory_byte_size")?.as_ref(),
            p("shared_memory_offset")?.as_ref(),
        )?;
        let data = match (i.datatype.as_str(), size, &i.data) {
            _ if region.is_some() && (size.is_some() || i.data.is_some()) => {
                return Err(bad(format!(
                    "input {}: give shared_memory_region or the data, not both",
                    i.name
                )));
            }
            ("BYTES" | "FP32" | "UINT8", None, None) if region.is_some() => {
                region.unwrap_or(Data::Uint8(Bytes::new()))
            }
            ("BYTES" | "FP32" | "UINT8", Some(size), None) => {
                oip::raw_data(&i.datatype, &take(&mut binary, size)?, n)?
            }
            ("BYTES", None, Some(d)) => Data::Bytes(
                serde_json::from_str::<Vec<String>>(d.get())
                    .map_err(|e| {
                        bad(format!(
                            "input {}: BYTES data is a flat list of strings: {e}",
                            i.name
                        ))
                    })?
                    .into_iter()
                    .map(Bytes::from)
                    .collect(),
            ),
            ("FP32", None, Some(d)) => {
                Data::Fp32(serde_json::from_str::<Vec<f32>>(d.get()).map_err(|e| {
                    bad(format!(
                        "input {}: FP32 data is a flat list of numbers: {e}",
                        i.name
                    ))
                })?)
            }
            ("UINT8", None, Some(d)) => Data::Uint8(Bytes::from(
                serde_json::from_str::<Vec<u8>>(d.get()).map_err(|e| {
                    bad(format!(
                        "input {}: UINT8 data is a flat list of numbers 0 to 255: {e}",
                        i.name
                    ))
                })?,
            )),
            ("BYTES" | "FP32" | "UINT8", _, _) => {
                return Err(bad(format!(
                    "input {}: give either data or binary_data_size",
                    i.name
                )));
            }
            (other, _, _) => {
                return Err(bad(format!(
                    "input {}: datatype {other:?} is not offered (BYTES, FP32, UINT8)",
                    i.name
                )));
            }
        };
        inputs.push(Tensor {
            name: i.name,
            shape: i.shape,
            data,
        });
    }
    if !binary.is_empty() {
        return Err(bad(format!(
            "{} bytes after the last binary tensor",
            binary.len()
        )));
    }
    let all = head
        .parameters
        .get("binary_data_output")
        .and_then(Value::as_bool)
        .unwrap_or(false);
    let each: Vec<(String, bool)> = head
        .outputs
        .iter()
        .filter_map(|o| {
            let b = o.parameters.get("binary_data").and_then(Value::as_bool)?;
            Some((o.name.clone(), b))
        })
        .collect();
    let parameters = head
        .parameters
        .iter()
        .map(|(k, v)| Ok((k.clone(), param(v)?)))
        .collect::<Result<_, ApiError>>()?;
    Ok((
        InferRequest {
            id: head.id,
            parameters,
            inputs,
            outputs: head.outputs.into_iter().map(|o| o.name).collect(),
        },
        BinaryOutputs { all, each },
    ))
}

/// The next `size` bytes of the binary section (no copy).
fn take(rest: &mut Bytes, size: usize) -> Result<Bytes, ApiError> {
    if size > rest.len() {
        return Err(bad(format!(
            "a binary tensor of {size} bytes, {} left in the body",
            rest.len()
        )));
    }
    Ok(rest.split_to(size))
}

fn encode(r: oip::InferResponse, binary: &BinaryOutputs) -> Result<Response, ApiError> {
    let mut tail: Vec<u8> = Vec::new();
    let outputs: Vec<Value> = r
        .outputs
        .iter()
        .map(|t| {
            let mut o = json!({"name": t.name, "datatype": t.data.datatype(), "shape": t.shape});
            if binary.get(&t.name) {
                let start = tail.len();
                oip::write_raw(&t.data, &mut tail);
                o["parameters"] = json!({"binary_data_size": tail.len() - start});
            } else {
                o["data"] = match &t.data {
                    Data::Bytes(v) => v
                        .iter()
                        .map(|b| Value::from(String::from_utf8_lossy(b)))
                        .collect(),
                    Data::Fp32(v) => v.iter().map(|f| Value::from(*f)).collect(),
                    Data::Uint8(v) => v.iter().map(|b| Value::from(*b)).collect(),
                    Data::Region { .. } => Value::Null,
                };
            }
            o
        })
        .collect();
    let head = serde_json::to_vec(&json!({
        "model_name": r.model_name,
        "model_version": r.model_version,
        "id": r.id,
        "outputs": outputs,
    }))
    .map_err(ApiError::internal)?;
    if tail.is_empty() {
        return Ok(([(header::CONTENT_TYPE, "application/json")], head).into_response());
    }
    let len = head.len();
    let mut body = head;
    body.extend_from_slice(&tail);
    let mut resp = Response::new(Body::from(body));
    let h = resp.headers_mut();
    h.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/octet-stream"),
    );
    h.insert(HEADER_LENGTH, HeaderValue::from(len));
    Ok(resp)
}
