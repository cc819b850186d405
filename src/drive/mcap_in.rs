//! Camera frames out of an MCAP recording, one topic per camera: `foxglove.CompressedImage`
//! and `foxglove.RawImage` (protobuf), ROS 2 `sensor_msgs/msg/CompressedImage` and
//! `sensor_msgs/msg/Image` (CDR). Raw images in NV12, YUYV, UYVY, RGB8 or BGR8 skip JPEG
//! decoding altogether (the engine's raw-frame path).
//!
//! The file is streamed (`mcap::io::MessageReader`, record length capped), so a recording of
//! any length is read in bounded memory. A message that does not parse is still a frame of its
//! camera, marked bad (counted and skipped later, like an image that does not decode); a file
//! that ends early (a recorder that was killed) yields what it holds, and the error is
//! reported with the recording.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::drive::DriveError;
use crate::drive::matcher::{Frame, Payload};
use crate::engine::preprocess::{PixelFormat, RawLayout};

/// No single record of a recording may be longer (a compressed camera image is a few MB).
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// Which topic is which camera.
#[derive(Debug, Clone, Default)]
pub struct TopicMap {
    /// The recording's cameras, in the order a set lists them.
    pub cameras: Vec<String>,
    /// Topics named for a camera (`--topic FV=/cam/front/compressed`); the other image topics
    /// are matched by the words in their names (see [`camera_of_topic`]).
    pub explicit: Vec<(String, String)>,
}

impl TopicMap {
    /// The camera index of `topic`, if it is one of the recording's cameras.
    pub fn camera(&self, topic: &str) -> Option<usize> {
        let name = match self.explicit.iter().find(|(_, t)| t == topic) {
            Some((cam, _)) => cam.clone(),
            None if !self.explicit.is_empty() => return None,
            None => camera_of_topic(topic)?.to_string(),
        };
        self.cameras.iter().position(|c| *c == name)
    }
}

/// A camera name from the words of a topic: `fv`/`front`, `mvl`/`left`, `mvr`/`right`,
/// `rv`/`rear`/`back`; none when no word or more than one camera's word appears.
pub fn camera_of_topic(topic: &str) -> Option<&'static str> {
    let mut found = None;
    for word in topic
        .split(|c: char| !c.is_ascii_alphanumeric())
        .map(str::to_ascii_lowercase)
    {
        let cam = match word.as_str() {
            "fv" | "front" => "FV",
            "mvl" | "left" => "MVL",
            "mvr" | "right" => "MVR",
            "rv" | "rear" | "back" => "RV",
            _ => continue,
        };
        match found {
            Some(f) if f != cam => return None,
            _ => found = Some(cam),
        }
    }
    found
}

/// What a read of one recording found besides its frames.
#[derive(Debug, Clone, Default)]
pub struct ReadReport {
    /// Image messages read.
    pub messages: u64,
    /// Image topics that are none of the cameras (ignored).
    pub ignored_topics: Vec<String>,
    /// Why the file ended before its end (a truncated or corrupt recording), if it did.
    pub error: Option<String>,
}

/// Streams the image messages of `path`, in file order, into `on_frame` until it returns
/// false; `bytes_read` follows the position in the file (for a progress bar).
pub fn read(
    path: &Path,
    map: &TopicMap,
    bytes_read: &AtomicU64,
    mut on_frame: impl FnMut(Frame) -> bool,
) -> Result<ReadReport, DriveError> {
    let file = File::open(path).map_err(|e| DriveError::io(path, e))?;
    let opts = mcap::sans_io::LinearReaderOptions::default()
        .with_record_length_limit(MAX_RECORD_BYTES)
        .with_validate_chunk_crcs(true);
    let counting = Counting {
        inner: BufReader::new(file),
        bytes: bytes_read,
    };
    let reader = mcap::io::MessageReader::new_with_options(counting, opts);
    let mut report = ReadReport::default();
    let mut channels: HashMap<u16, Option<(usize, Encoding)>> = HashMap::new();
    for msg in reader {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                report.error = Some(format!("{}: {e}", path.display()));
                break;
            }
        };
        let ch = &msg.channel;
        let target = *channels.entry(ch.id).or_insert_with(|| {
            let enc = Encoding::of(
                ch.schema.as_deref().map(|s| s.name.as_str()),
                &ch.message_encoding,
            )?;
            match map.camera(&ch.topic) {
                Some(cam) => Some((cam, enc)),
                None => {
                    report.ignored_topics.push(ch.topic.clone());
                    None
                }
            }
        });
        let Some((camera, enc)) = target else {
            continue;
        };
        report.messages += 1;
        let log_time = i64::try_from(msg.log_time).unwrap_or(i64::MAX);
        let frame = match enc.decode(&msg.data) {
            Ok((stamp, payload)) => Frame {
                camera,
                // The camera's own stamp; the log time where the message has none.
                timestamp_ns: stamp.filter(|&t| t > 0).unwrap_or(log_time),
                payload,
            },
            Err(why) => Frame {
                camera,
                timestamp_ns: log_time,
                payload: Payload::Bad(format!("message on {}: {why}", ch.topic)),
            },
        };
        if !on_frame(frame) {
            break;
        }
    }
    Ok(report)
}

/// A reader that adds what it reads to a counter.
struct Counting<'a, R> {
    inner: R,
    bytes: &'a AtomicU64,
}

impl<R: Read> Read for Counting<'_, R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.bytes.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// Decodes one message of a channel with `schema` and `message_encoding`: `None` when it is
/// not an image type this reads, else the camera's stamp (ns) and the image, or why not.
pub fn decode_message(
    schema: &str,
    message_encoding: &str,
    data: &[u8],
) -> Option<Result<(Option<i64>, Payload), String>> {
    Encoding::of(Some(schema), message_encoding).map(|e| e.decode(data))
}

/// The image message types read.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    FoxgloveCompressed,
    FoxgloveRaw,
    Ros2Compressed,
    Ros2Raw,
}

impl Encoding {
    fn of(schema: Option<&str>, message_encoding: &str) -> Option<Encoding> {
        match (schema?, message_encoding) {
            ("foxglove.CompressedImage", "protobuf") => Some(Encoding::FoxgloveCompressed),
            ("foxglove.RawImage", "protobuf") => Some(Encoding::FoxgloveRaw),
            ("sensor_msgs/msg/CompressedImage", "cdr") => Some(Encoding::Ros2Compressed),
            ("sensor_msgs/msg/Image", "cdr") => Some(Encoding::Ros2Raw),
            _ => None,
        }
    }

    /// The stamp (ns) and the image of one message.
    fn decode(self, data: &[u8]) -> Result<(Option<i64>, Payload), String> {
        let stamp = |t: Option<PbTimestamp>| {
            t.map(|t| {
                t.seconds
                    .saturating_mul(1_000_000_000)
                    .saturating_add(i64::from(t.nanos))
            })
        };
        match self {
            Encoding::FoxgloveCompressed => {
                let m = <PbCompressedImage as prost::Message>::decode(data)
                    .map_err(|e| format!("not a foxglove.CompressedImage: {e}"))?;
                Ok((stamp(m.timestamp), Payload::Bytes(m.data)))
            }
            Encoding::FoxgloveRaw => {
                let m = <PbRawImage as prost::Message>::decode(data)
                    .map_err(|e| format!("not a foxglove.RawImage: {e}"))?;
                let layout = raw_layout(&m.encoding, m.width, m.height, m.step)?;
                Ok((
                    stamp(m.timestamp),
                    Payload::Raw {
                        layout,
                        data: m.data,
                    },
                ))
            }
            Encoding::Ros2Compressed => ros2_compressed_image(data),
            Encoding::Ros2Raw => ros2_image(data),
        }
    }
}

/// A raw image's layout from its encoding name (Foxglove's and ROS's names).
fn raw_layout(encoding: &str, width: u32, height: u32, step: u32) -> Result<RawLayout, String> {
    let format = match encoding.to_ascii_lowercase().as_str() {
        "nv12" => PixelFormat::Nv12,
        "yuyv" | "yuv422_yuy2" => PixelFormat::Yuyv,
        "uyvy" | "yuv422" => PixelFormat::Uyvy,
        "rgb8" => PixelFormat::Rgb8,
        "bgr8" => PixelFormat::Bgr8,
        other => {
            return Err(format!(
                "raw image encoding {other:?} is not read (nv12, yuyv, uyvy, rgb8, bgr8 are)"
            ));
        }
    };
    Ok(RawLayout {
        format,
        width,
        height,
        stride: step,
    })
}

/// `foxglove.RawImage` (the fields read; `frame_id` = 7 is skipped).
#[derive(Clone, PartialEq, prost::Message)]
struct PbRawImage {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<PbTimestamp>,
    #[prost(fixed32, tag = "2")]
    width: u32,
    #[prost(fixed32, tag = "3")]
    height: u32,
    #[prost(string, tag = "4")]
    encoding: String,
    #[prost(fixed32, tag = "5")]
    step: u32,
    #[prost(bytes = "vec", tag = "6")]
    data: Vec<u8>,
}

/// `foxglove.CompressedImage` (the fields read; `frame_id` = 4 is skipped).
#[derive(Clone, PartialEq, prost::Message)]
struct PbCompressedImage {
    #[prost(message, optional, tag = "1")]
    timestamp: Option<PbTimestamp>,
    #[prost(bytes = "vec", tag = "2")]
    data: Vec<u8>,
    #[prost(string, tag = "3")]
    format: String,
}

/// `google.protobuf.Timestamp`.
#[derive(Clone, PartialEq, prost::Message)]
struct PbTimestamp {
    #[prost(int64, tag = "1")]
    seconds: i64,
    #[prost(int32, tag = "2")]
    nanos: i32,
}

/// `sensor_msgs/msg/CompressedImage` in CDR: header (stamp sec/nanosec, frame_id), format,
/// data. Written here because it is four fields: a CDR crate would need the message's type
/// generated from its `.msg` file. Every length is checked against what is left.
fn ros2_compressed_image(b: &[u8]) -> Result<(Option<i64>, Payload), String> {
    let mut c = Cdr::new(b)?;
    let stamp = c.header()?;
    let _format = c.bytes()?;
    let data = c.bytes()?.to_vec();
    Ok((Some(stamp), Payload::Bytes(data)))
}

/// `sensor_msgs/msg/Image` in CDR: header, height, width, encoding, is_bigendian, step, data.
fn ros2_image(b: &[u8]) -> Result<(Option<i64>, Payload), String> {
    let mut c = Cdr::new(b)?;
    let stamp = c.header()?;
    let height = c.u32()?;
    let width = c.u32()?;
    let encoding = String::from_utf8_lossy(c.bytes()?)
        .trim_end_matches('\0')
        .to_string();
    let _is_bigendian = c.u8()?;
    let step = c.u32()?;
    let layout = raw_layout(&encoding, width, height, step)?;
    let data = c.bytes()?.to_vec();
    Ok((Some(stamp), Payload::Raw { layout, data }))
}

/// A CDR reader: 4-byte encapsulation header, then fields aligned to their size from there.
struct Cdr<'a> {
    body: &'a [u8],
    at: usize,
    little: bool,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Result<Cdr<'a>, String> {
        let little = match b.get(..2) {
            Some([0, 1]) | Some([0, 3]) => true,
            Some([0, 0]) | Some([0, 2]) => false,
            _ => return Err("not CDR (unknown encapsulation header)".into()),
        };
        Ok(Cdr {
            body: b.get(4..).unwrap_or_default(),
            at: 0,
            little,
        })
    }

    /// `std_msgs/Header`: the stamp (ns); the frame id is skipped.
    fn header(&mut self) -> Result<i64, String> {
        let sec = self.u32()? as i32;
        let nanosec = self.u32()?;
        let _frame_id = self.bytes()?;
        Ok(i64::from(sec)
            .saturating_mul(1_000_000_000)
            .saturating_add(i64::from(nanosec)))
    }

    fn u8(&mut self) -> Result<u8, String> {
        let v = *self
            .body
            .get(self.at)
            .ok_or("CDR message ends inside a field")?;
        self.at += 1;
        Ok(v)
    }

    fn u32(&mut self) -> Result<u32, String> {
        self.at = self.at.next_multiple_of(4);
        let s = self
            .body
            .get(self.at..self.at + 4)
            .ok_or("CDR message ends inside a field")?;
        self.at += 4;
        let a = [s[0], s[1], s[2], s[3]];
        Ok(if self.little {
            u32::from_le_bytes(a)
        } else {
            u32::from_be_bytes(a)
        })
    }

    /// A string or a `uint8[]`: a u32 count, then the bytes.
    fn bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.body.len())
            .ok_or_else(|| {
                format!(
                    "CDR field of {n} bytes, but {} are left",
                    self.body.len() - self.at
                )
            })?;
        let s = &self.body[self.at..end];
        self.at = end;
        Ok(s)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn cameras_from_topic_words() {
        assert_eq!(camera_of_topic("/cam/front/compressed"), Some("FV"));
        assert_eq!(
            camera_of_topic("/camera_left/image/compressed"),
            Some("MVL")
        );
        assert_eq!(camera_of_topic("/RV"), Some("RV"));
        assert_eq!(camera_of_topic("/front_left"), None);
        assert_eq!(camera_of_topic("/imu"), None);
        let map = TopicMap {
            cameras: vec!["FV".into(), "RV".into()],
            explicit: vec![("RV".into(), "/a".into())],
        };
        assert_eq!(map.camera("/a"), Some(1));
        assert_eq!(map.camera("/front"), None, "explicit topics only");
    }

    #[test]
    fn ros2_cdr_reads_and_refuses_lengths_past_the_end() {
        let mut m = vec![0, 1, 0, 0];
        m.extend(7u32.to_le_bytes());
        m.extend(500u32.to_le_bytes());
        m.extend(3u32.to_le_bytes());
        m.extend(b"fv\0\0"); // frame_id + padding to 4
        m.extend(5u32.to_le_bytes());
        m.extend(b"jpeg\0\0\0\0");
        m.extend(3u32.to_le_bytes());
        m.extend([1, 2, 3]);
        let (stamp, data) = ros2_compressed_image(&m).unwrap();
        assert_eq!(stamp, Some(7_000_000_500));
        assert_eq!(data, Payload::Bytes(vec![1, 2, 3]));
        let n = m.len();
        m[n - 7..n - 3].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(ros2_compressed_image(&m).unwrap_err().contains("bytes"));
        assert!(ros2_compressed_image(&[9, 9]).is_err());
    }
}
