//! The detections table: one row per detection, written as Parquet (schema
//! [`SCHEMA_VERSION`], documented in docs/drives.md). Flat columns, so that SQL needs no
//! unnesting: the box as x1..y2, the ground contact and the merged object's position as
//! their x/y, and the shape as two number lists.

use std::sync::Arc;

use arrow_array::builder::{
    Float32Builder, Float64Builder, Int64Builder, ListBuilder, StringBuilder, UInt32Builder,
    UInt64Builder,
};
use arrow_array::{ArrayRef, RecordBatch};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use crate::drive::DriveError;

/// The table's schema version: in every file's key-value metadata under [`SCHEMA_KEY`].
pub const SCHEMA_VERSION: &str = "fisheyedet.detections/2";
pub const SCHEMA_KEY: &str = "fisheyedet.schema";

/// One detection of one camera frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Row {
    pub recording: String,
    pub frame_set: u64,
    pub timestamp_ns: i64,
    pub camera: String,
    pub frame_timestamp_ns: i64,
    pub image_width: u32,
    pub image_height: u32,
    /// Its index in the frame's detections (as `/v1` lists them).
    pub detection: u32,
    pub class: String,
    pub class_id: u32,
    pub score: f32,
    pub bbox: [f64; 4],
    pub representation: String,
    /// The representation's parameters: oriented box and ellipse `[cx, cy, w|a, h|b,
    /// angle_deg]`; empty for the box and the polygon (whose vertices are `polygon`).
    pub params: Vec<f64>,
    /// The shape's outline `[x1, y1, x2, y2, …]` (the polygon's vertices, the oriented box's
    /// corners, the ellipse sampled, the box's corners).
    pub polygon: Vec<f64>,
    /// COCO compressed RLE counts of the mask (with `--masks rle`).
    pub rle: Option<String>,
    /// Ground contact (vehicle frame, m), distance from the car's outline, bearing (with a rig).
    pub contact: Option<[f64; 2]>,
    pub distance_m: Option<f64>,
    pub bearing_deg: Option<f64>,
    /// The ground footprint `[x1, y1, x2, y2, …]` (vehicle frame, m): the outline's lower edge
    /// lifted to the ground, in azimuth order (empty without a rig or off the ground).
    pub footprint: Vec<f64>,
    /// The merged object of the set this detection belongs to, and its position (with a rig).
    pub object: Option<u32>,
    pub object_position: Option<[f64; 2]>,
    /// With `--track`: the track its object was matched to (unique in the recording), the
    /// track's state, and its filtered position and velocity (vehicle frame, m and m/s).
    pub track: Option<u64>,
    pub track_state: Option<&'static str>,
    pub track_position: Option<[f64; 2]>,
    pub track_velocity: Option<[f64; 2]>,
    pub model: String,
}

pub fn schema() -> SchemaRef {
    let f = |n: &str, t: DataType, null: bool| Field::new(n, t, null);
    let list = || DataType::List(Arc::new(Field::new("item", DataType::Float64, true)));
    Arc::new(Schema::new(vec![
        f("recording", DataType::Utf8, false),
        f("frame_set", DataType::UInt64, false),
        f("timestamp_ns", DataType::Int64, false),
        f("camera", DataType::Utf8, false),
        f("frame_timestamp_ns", DataType::Int64, false),
        f("image_width", DataType::UInt32, false),
        f("image_height", DataType::UInt32, false),
        f("detection", DataType::UInt32, false),
        f("class", DataType::Utf8, false),
        f("class_id", DataType::UInt32, false),
        f("score", DataType::Float32, false),
        f("x1", DataType::Float64, false),
        f("y1", DataType::Float64, false),
        f("x2", DataType::Float64, false),
        f("y2", DataType::Float64, false),
        f("representation", DataType::Utf8, false),
        f("params", list(), false),
        f("polygon", list(), false),
        f("rle", DataType::Utf8, true),
        f("contact_x", DataType::Float64, true),
        f("contact_y", DataType::Float64, true),
        f("distance_m", DataType::Float64, true),
        f("bearing_deg", DataType::Float64, true),
        f("footprint", list(), false),
        f("object", DataType::UInt32, true),
        f("object_x", DataType::Float64, true),
        f("object_y", DataType::Float64, true),
        f("track", DataType::UInt64, true),
        f("track_state", DataType::Utf8, true),
        f("track_x", DataType::Float64, true),
        f("track_y", DataType::Float64, true),
        f("track_vx", DataType::Float64, true),
        f("track_vy", DataType::Float64, true),
        f("model", DataType::Utf8, false),
    ]))
}

/// The rows as one record batch of [`schema`].
pub fn batch(rows: &[Row]) -> Result<RecordBatch, DriveError> {
    let n = rows.len();
    let utf8 = |g: &dyn Fn(&Row) -> Option<&str>| -> ArrayRef {
        let mut b = StringBuilder::with_capacity(n, n * 8);
        rows.iter().for_each(|r| b.append_option(g(r)));
        Arc::new(b.finish())
    };
    let f64s = |g: &dyn Fn(&Row) -> Option<f64>| -> ArrayRef {
        let mut b = Float64Builder::with_capacity(n);
        rows.iter().for_each(|r| b.append_option(g(r)));
        Arc::new(b.finish())
    };
    let u32s = |g: &dyn Fn(&Row) -> Option<u32>| -> ArrayRef {
        let mut b = UInt32Builder::with_capacity(n);
        rows.iter().for_each(|r| b.append_option(g(r)));
        Arc::new(b.finish())
    };
    let i64s = |g: &dyn Fn(&Row) -> i64| -> ArrayRef {
        let mut b = Int64Builder::with_capacity(n);
        rows.iter().for_each(|r| b.append_value(g(r)));
        Arc::new(b.finish())
    };
    let lists = |g: &dyn Fn(&Row) -> &[f64]| -> ArrayRef {
        let mut b = ListBuilder::new(Float64Builder::new());
        for r in rows {
            b.values().append_slice(g(r));
            b.append(true);
        }
        Arc::new(b.finish())
    };
    let mut frame_set = UInt64Builder::with_capacity(n);
    let mut track = UInt64Builder::with_capacity(n);
    let mut score = Float32Builder::with_capacity(n);
    for r in rows {
        frame_set.append_value(r.frame_set);
        track.append_option(r.track);
        score.append_value(r.score);
    }
    let columns: Vec<ArrayRef> = vec![
        utf8(&|r| Some(&r.recording)),
        Arc::new(frame_set.finish()),
        i64s(&|r| r.timestamp_ns),
        utf8(&|r| Some(&r.camera)),
        i64s(&|r| r.frame_timestamp_ns),
        u32s(&|r| Some(r.image_width)),
        u32s(&|r| Some(r.image_height)),
        u32s(&|r| Some(r.detection)),
        utf8(&|r| Some(&r.class)),
        u32s(&|r| Some(r.class_id)),
        Arc::new(score.finish()),
        f64s(&|r| Some(r.bbox[0])),
        f64s(&|r| Some(r.bbox[1])),
        f64s(&|r| Some(r.bbox[2])),
        f64s(&|r| Some(r.bbox[3])),
        utf8(&|r| Some(&r.representation)),
        lists(&|r| &r.params),
        lists(&|r| &r.polygon),
        utf8(&|r| r.rle.as_deref()),
        f64s(&|r| r.contact.map(|c| c[0])),
        f64s(&|r| r.contact.map(|c| c[1])),
        f64s(&|r| r.distance_m),
        f64s(&|r| r.bearing_deg),
        lists(&|r| &r.footprint),
        u32s(&|r| r.object),
        f64s(&|r| r.object_position.map(|c| c[0])),
        f64s(&|r| r.object_position.map(|c| c[1])),
        Arc::new(track.finish()),
        utf8(&|r| r.track_state),
        f64s(&|r| r.track_position.map(|c| c[0])),
        f64s(&|r| r.track_position.map(|c| c[1])),
        f64s(&|r| r.track_velocity.map(|c| c[0])),
        f64s(&|r| r.track_velocity.map(|c| c[1])),
        utf8(&|r| Some(&r.model)),
    ];
    RecordBatch::try_new(schema(), columns).map_err(|e| DriveError::Output(e.to_string()))
}

fn properties(metadata: Vec<(String, String)>) -> WriterProperties {
    let mut kv = vec![KeyValue::new(SCHEMA_KEY.into(), SCHEMA_VERSION.to_string())];
    kv.extend(metadata.into_iter().map(|(k, v)| KeyValue::new(k, v)));
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_key_value_metadata(Some(kv))
        .build()
}

/// A Parquet file of `batches` with `metadata` (besides the schema version) in its footer.
pub fn write(
    batches: impl IntoIterator<Item = RecordBatch>,
    metadata: Vec<(String, String)>,
) -> Result<Vec<u8>, DriveError> {
    let err = |e: parquet::errors::ParquetError| DriveError::Output(e.to_string());
    let mut buf = Vec::new();
    let mut w =
        ArrowWriter::try_new(&mut buf, schema(), Some(properties(metadata))).map_err(err)?;
    for b in batches {
        w.write(&b).map_err(err)?;
    }
    w.close().map_err(err)?;
    Ok(buf)
}

/// A footer's key-value metadata.
pub type Metadata = Vec<(String, String)>;

/// A Parquet file of this schema read back: its batches and its footer's key-value metadata.
pub fn read(bytes: Vec<u8>) -> Result<(Vec<RecordBatch>, Metadata), DriveError> {
    let err = |e: parquet::errors::ParquetError| DriveError::Output(e.to_string());
    let b = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)).map_err(err)?;
    let kv = b
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kv| {
            kv.iter()
                .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
                .collect::<Vec<_>>()
        })
        .unwrap_or_default();
    let version = kv
        .iter()
        .find(|(k, _)| k == SCHEMA_KEY)
        .map(|(_, v)| v.as_str());
    if version != Some(SCHEMA_VERSION) {
        return Err(DriveError::Output(format!(
            "a detections file of schema {version:?}, not {SCHEMA_VERSION:?}"
        )));
    }
    let batches = b
        .build()
        .map_err(err)?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| DriveError::Output(e.to_string()))?;
    Ok((batches, kv))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_with_metadata_and_nulls() {
        let rows = vec![
            Row {
                recording: "drive".into(),
                frame_set: 3,
                camera: "FV".into(),
                class: "pedestrian".into(),
                score: 0.5,
                bbox: [1.0, 2.0, 3.0, 4.0],
                polygon: vec![1.0, 2.0, 3.0, 4.0],
                contact: Some([1.5, -2.0]),
                ..Row::default()
            },
            Row::default(),
        ];
        let bytes = write([batch(&rows).unwrap()], vec![("k".into(), "v".into())]).unwrap();
        let (batches, kv) = read(bytes).unwrap();
        assert_eq!(batches.iter().map(RecordBatch::num_rows).sum::<usize>(), 2);
        assert!(kv.contains(&("k".into(), "v".into())));
        let b = &batches[0];
        let contact = b
            .column_by_name("contact_x")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow_array::Float64Array>()
            .unwrap();
        assert_eq!(contact.value(0), 1.5);
        assert!(arrow_array::Array::is_null(contact, 1));
        assert!(write([], vec![]).and_then(read).unwrap().0.is_empty());
    }
}
