//! Raw camera frames over HTTP: an `application/octet-stream` body (or multipart part) is a
//! frame whose layout comes from the query (`/detect?format=NV12&width=1280&height=966
//! [&stride=…]`) or from the part's media-type parameters (`Content-Type:
//! application/octet-stream; format=NV12; width=1280; height=966`).

use crate::engine::preprocess::{PixelFormat, RawLayout};
use crate::server::error::{ApiError, ErrorKind};

/// Whether a media type names raw bytes (`application/octet-stream`, any parameters).
pub fn is_raw(media_type: &str) -> bool {
    media_type
        .split(';')
        .next()
        .is_some_and(|t| t.trim().eq_ignore_ascii_case("application/octet-stream"))
}

/// The layout given as `format`, `width`, `height` and optional `stride`.
pub fn layout(
    format: Option<PixelFormat>,
    width: Option<u32>,
    height: Option<u32>,
    stride: Option<u32>,
    from: &str,
) -> Result<RawLayout, ApiError> {
    let missing = |what: &str| {
        ApiError::new(
            ErrorKind::InvalidParameter,
            format!(
                "a raw frame (application/octet-stream) needs {what} in {from}: format (NV12, YUYV, UYVY, RGB8, BGR8), width, height and optionally stride"
            ),
        )
    };
    Ok(RawLayout {
        format: format.ok_or_else(|| missing("format"))?,
        width: width.ok_or_else(|| missing("width"))?,
        height: height.ok_or_else(|| missing("height"))?,
        stride: stride.unwrap_or(0),
    })
}

/// The layout in a media type's parameters; `None` when it is not `application/octet-stream`.
/// (Public for the fuzz harness.)
pub fn layout_of_media_type(media_type: &str, part: &str) -> Result<Option<RawLayout>, ApiError> {
    if !is_raw(media_type) {
        return Ok(None);
    }
    let (mut format, mut width, mut height, mut stride) = (None, None, None, None);
    let from = format!("the Content-Type parameters of part {part:?}");
    for param in media_type.split(';').skip(1) {
        let (k, v) = param.split_once('=').unwrap_or((param, ""));
        let (k, v) = (k.trim().to_ascii_lowercase(), v.trim().trim_matches('"'));
        let number = |v: &str| {
            v.parse::<u32>().map_err(|_| {
                ApiError::new(
                    ErrorKind::InvalidParameter,
                    format!(
                        "{from}: {k}={:?} is not a whole number",
                        v.chars().take(24).collect::<String>()
                    ),
                )
            })
        };
        match k.as_str() {
            "format" => {
                format = Some(
                    PixelFormat::parse(v)
                        .map_err(|e| ApiError::new(ErrorKind::InvalidParameter, e.to_string()))?,
                )
            }
            "width" => width = Some(number(v)?),
            "height" => height = Some(number(v)?),
            "stride" => stride = Some(number(v)?),
            _ => {
                return Err(ApiError::new(
                    ErrorKind::InvalidParameter,
                    format!(
                        "{from}: unknown parameter {:?}; expected format, width, height, stride",
                        k.chars().take(24).collect::<String>()
                    ),
                ));
            }
        }
    }
    layout(format, width, height, stride, &from).map(Some)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use crate::engine::preprocess::PixelFormat;
    use crate::server::http::raw::layout_of_media_type;

    #[test]
    fn part_media_types_give_layouts() {
        let l = layout_of_media_type(
            "application/octet-stream; format=nv12; width=1280; height=\"966\"; stride=1344",
            "FV",
        )
        .unwrap()
        .unwrap();
        assert_eq!(l.format, PixelFormat::Nv12);
        assert_eq!((l.width, l.height, l.stride), (1280, 966, 1344));
        assert!(layout_of_media_type("image/jpeg", "FV").unwrap().is_none());
        for (ct, want) in [
            ("application/octet-stream", "needs format"),
            (
                "application/octet-stream; format=RGB8; width=4",
                "needs height",
            ),
            (
                "application/octet-stream; format=RGB8; width=-4; height=2",
                "not a whole number",
            ),
            (
                "application/octet-stream; format=I420; width=4; height=2",
                "unknown pixel format",
            ),
            (
                "application/octet-stream; format=RGB8; width=4; height=2; depth=8",
                "unknown parameter",
            ),
        ] {
            let e = layout_of_media_type(ct, "FV").unwrap_err();
            assert!(e.message.contains(want), "{ct}: {}", e.message);
        }
    }
}
