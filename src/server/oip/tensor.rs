//! The protocol's tensors on the wire, shared by both transports: a tensor's elements
//! ([`Data`]: BYTES, FP32, UINT8, or a shared-memory region still to read), its shape's
//! element count, the raw (binary extension / `raw_input_contents`) form, and request
//! parameters.

use bytes::Bytes;

use crate::server::error::{ApiError, ErrorKind};

fn bad(message: impl Into<String>) -> ApiError {
    ApiError::new(ErrorKind::InvalidRequest, message)
}

/// A tensor's elements.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    Bytes(Vec<Bytes>),
    Fp32(Vec<f32>),
    Uint8(Bytes),
    /// An input whose bytes are in a registered shared-memory region (the tensor's
    /// `shared_memory_region`, `shared_memory_offset`, `shared_memory_byte_size` parameters),
    /// read by [`super::infer`] in the raw form of `datatype`.
    Region {
        datatype: String,
        region: String,
        offset: u64,
        byte_size: u64,
    },
}

impl Data {
    pub fn datatype(&self) -> &'static str {
        match self {
            Data::Bytes(_) => "BYTES",
            Data::Fp32(_) => "FP32",
            Data::Uint8(_) => "UINT8",
            Data::Region { .. } => "REGION",
        }
    }
    pub fn len(&self) -> usize {
        match self {
            Data::Bytes(v) => v.len(),
            Data::Fp32(v) => v.len(),
            Data::Uint8(v) => v.len(),
            Data::Region { .. } => 0,
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[derive(Debug, Clone)]
pub struct Tensor {
    pub name: String,
    pub shape: Vec<i64>,
    pub data: Data,
}

/// A parameter value of the protocol (bool, int64 or string; JSON numbers may be floats).
#[derive(Debug, Clone, PartialEq)]
pub enum Param {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
}

/// The element count a shape declares, checked (no negative or overflowing dimensions).
pub fn elements(shape: &[i64]) -> Result<usize, ApiError> {
    if shape.is_empty() || shape.len() > 4 {
        return Err(bad(format!(
            "a tensor shape has 1 to 4 dimensions, not {}",
            shape.len()
        )));
    }
    shape.iter().try_fold(1usize, |acc, &d| {
        usize::try_from(d)
            .ok()
            .and_then(|d| acc.checked_mul(d))
            .ok_or_else(|| bad(format!("shape {shape:?} is not a valid size")))
    })
}

/// An input's shared-memory reference from its parameters, if it names a region:
/// `shared_memory_region` (string), `shared_memory_byte_size`, optional `shared_memory_offset`.
pub fn region_of(
    name: &str,
    datatype: &str,
    region: Option<&Param>,
    byte_size: Option<&Param>,
    offset: Option<&Param>,
) -> Result<Option<Data>, ApiError> {
    let Some(region) = region else {
        return Ok(None);
    };
    let Param::Str(region) = region else {
        return Err(bad(format!(
            "input {name}: shared_memory_region is a region name"
        )));
    };
    let count = |p: Option<&Param>, what: &str, default: Option<u64>| match p {
        Some(Param::Int(v)) => {
            u64::try_from(*v).map_err(|_| bad(format!("input {name}: {what} is a byte count")))
        }
        Some(Param::Float(v)) if v.fract() == 0.0 && *v >= 0.0 => Ok(*v as u64),
        None => default.ok_or_else(|| bad(format!("input {name}: {what} is missing"))),
        Some(_) => Err(bad(format!("input {name}: {what} is a byte count"))),
    };
    Ok(Some(Data::Region {
        datatype: datatype.to_string(),
        region: region.clone(),
        byte_size: count(byte_size, "shared_memory_byte_size", None)?,
        offset: count(offset, "shared_memory_offset", Some(0))?,
    }))
}

/// A tensor's elements from the protocol's raw form (the binary extension over REST,
/// `raw_input_contents` over gRPC): FP32 little-endian; BYTES each a u32 LE length, then the
/// bytes (slices of `raw`, not copies). `n` is the element count the shape declares.
pub fn raw_data(datatype: &str, raw: &Bytes, n: usize) -> Result<Data, ApiError> {
    match datatype {
        "FP32" => {
            if raw.len() != n.saturating_mul(4) {
                return Err(bad(format!("{} bytes for {n} FP32 values", raw.len())));
            }
            Ok(Data::Fp32(
                raw.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            ))
        }
        "BYTES" => {
            let mut out = Vec::with_capacity(n.min(raw.len() / 4));
            let mut at = 0;
            while at < raw.len() {
                let len = raw
                    .get(at..at + 4)
                    .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
                    .ok_or_else(|| bad("a BYTES element's length is cut off"))?;
                let end = at + 4 + len;
                if end > raw.len() || out.len() == n {
                    return Err(bad(
                        "the BYTES elements do not fit the tensor's data or shape",
                    ));
                }
                out.push(raw.slice(at + 4..end));
                at = end;
            }
            Ok(Data::Bytes(out))
        }
        "UINT8" => {
            if raw.len() != n {
                return Err(bad(format!("{} bytes for {n} UINT8 values", raw.len())));
            }
            Ok(Data::Uint8(raw.clone()))
        }
        other => Err(bad(format!(
            "datatype {:?} is not offered (BYTES, FP32, UINT8)",
            other.chars().take(16).collect::<String>()
        ))),
    }
}

/// Appends a tensor's elements in the raw form (see [`raw_data`]).
pub fn write_raw(data: &Data, out: &mut Vec<u8>) {
    match data {
        Data::Bytes(v) => {
            for b in v {
                out.extend_from_slice(&(b.len() as u32).to_le_bytes());
                out.extend_from_slice(b);
            }
        }
        Data::Fp32(v) => v
            .iter()
            .for_each(|f| out.extend_from_slice(&f.to_le_bytes())),
        Data::Uint8(v) => out.extend_from_slice(v),
        Data::Region { .. } => {}
    }
}
