//! Turning what a client sends into a validated, north-up BEV at the encoder's size: BEV PNGs
//! (base64 or a multipart part) and point-cloud submaps (PCD, PLY, KITTI), with the heading,
//! odometry and truth checked against sane finite ranges. Everything here is synchronous CPU
//! work: callers run it on the compute pool ([`super::compute`]), after the cheap limits (counts,
//! declared sizes) have been checked, so no request can make the service decode more than its
//! limits allow.

use super::error::ErrorKind;
use super::localize::Heading;
use super::AppError;
use crate::config::{Config, SearchKind};
use base64::Engine;
use l2rsi_core::bev::png::{decode_class_png, PngError};
use l2rsi_core::bev::SemanticImage;
use l2rsi_core::lidar::{bev_from_upload, BevParams, BevStats, CloudFormat, LabelLut, ParseOptions};
use serde::Deserialize;
use utoipa::ToSchema;

/// Largest sequence number a session accepts: 2^53, the largest integer every JSON client
/// represents exactly (and far below the databases' signed 64-bit columns).
pub const MAX_SEQ: u64 = 1 << 53;
/// Largest |yaw| of a magnetometer heading, radians (two turns either way).
pub const MAX_ABS_YAW: f64 = 4.0 * std::f64::consts::PI;
/// Largest |compass heading|, degrees.
pub const MAX_ABS_COMPASS_DEG: f64 = 720.0;
/// Largest |odometry x|, |y| and |map coordinate| in metres: 10,000 km.
pub const MAX_ABS_METRES: f64 = 1e7;
/// Largest |odometry yaw|, radians: odometry yaw may be unwrapped over a long drive.
pub const MAX_ABS_ODOM_YAW: f64 = 1e6;

/// One part of a multipart upload.
#[derive(Debug, Clone)]
pub struct Part {
    pub name: String,
    pub file_name: Option<String>,
    /// The part's bytes in the chunks they arrived in, not copied into one buffer: a point
    /// cloud is read across them (a KITTI scan's 1 MB `.bin` arrived in 1 to 10 here).
    pub chunks: Vec<bytes::Bytes>,
}

impl Part {
    /// The part's bytes in one buffer: its chunk when it came in one, else one copy.
    pub fn bytes(&self) -> bytes::Bytes {
        match self.chunks.as_slice() {
            [] => bytes::Bytes::new(),
            [one] => one.clone(),
            many => many.concat().into(),
        }
    }

    /// Joins the part's chunks into one in place (once) and returns it: for a part read twice.
    pub fn contiguous(&mut self) -> &bytes::Bytes {
        if self.chunks.len() != 1 {
            self.chunks = vec![self.bytes()];
        }
        &self.chunks[0]
    }
}

/// The parts of a multipart upload, in the order sent.
#[derive(Debug, Default)]
pub struct Parts {
    pub parts: Vec<Part>,
}

impl Parts {
    /// Removes and returns the first part named `name`.
    pub fn take(&mut self, name: &str) -> Option<Part> {
        let i = self.parts.iter().position(|p| p.name == name)?;
        Some(self.parts.remove(i))
    }

    pub fn has(&self, name: &str) -> bool {
        self.parts.iter().any(|p| p.name == name)
    }
}

/// Point-cloud options of a multipart localisation or BEV request (`query` part).
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CloudParams {
    pub yaw: Option<f64>,
    pub compass_deg: Option<f64>,
    pub top_n: Option<usize>,
    pub search: Option<SearchKind>,
    /// `pcd`, `kitti` or `ply` (default: from the `cloud` part's file name).
    pub format: Option<String>,
    /// Per-point label field of PCD/PLY (default from the configuration).
    pub label_field: Option<String>,
    /// Raw label id → class (1 road, 2 sidewalk, 3 vegetation, 4 building); default SemanticKITTI.
    #[schema(value_type = Option<Object>)]
    pub label_map: Option<std::collections::BTreeMap<String, u8>>,
}

/// Parses a JSON body: syntax errors are 400, well-formed JSON of the wrong shape is 422.
/// serde_json's recursion limit (128) refuses deeply nested documents without exhausting the stack.
pub fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, AppError> {
    serde_json::from_slice(bytes).map_err(|e| {
        let kind = if e.is_data() { ErrorKind::Unprocessable } else { ErrorKind::BadRequest };
        AppError::new(kind, "invalid_json", format!("invalid JSON body: {e}"))
    })
}

fn unprocessable(code: &'static str, m: impl Into<String>) -> AppError {
    AppError::unprocessable(code, m)
}

/// A heading from optional request fields: exactly one, finite and within sane bounds.
pub fn checked_heading(yaw: Option<f64>, compass_deg: Option<f64>) -> Result<Heading, AppError> {
    let h = Heading::from_fields(yaw, compass_deg)?;
    let ok = match h {
        Heading::Yaw(y) => y.abs() <= MAX_ABS_YAW,
        Heading::CompassDeg(c) => c.abs() <= MAX_ABS_COMPASS_DEG,
    };
    if !ok {
        return Err(unprocessable(
            "bad_heading",
            format!(
                "the heading is out of range: |yaw| ≤ {MAX_ABS_YAW:.4} rad, |compass_deg| ≤ {MAX_ABS_COMPASS_DEG}"
            ),
        ));
    }
    Ok(h)
}

/// Odometry `(x, y, yaw)` finite and within sane bounds.
pub fn check_odometry(x: f64, y: f64, yaw: f64) -> Result<(), AppError> {
    for (name, v, max) in
        [("odom.x", x, MAX_ABS_METRES), ("odom.y", y, MAX_ABS_METRES), ("odom.yaw", yaw, MAX_ABS_ODOM_YAW)]
    {
        if !(v.is_finite() && v.abs() <= max) {
            return Err(unprocessable(
                "bad_odometry",
                format!("{name} must be finite with |{name}| ≤ {max:e}"),
            ));
        }
    }
    Ok(())
}

/// A map-CRS position finite and within sane bounds.
pub fn check_position(what: &str, e: f64, n: f64) -> Result<(), AppError> {
    if !(e.is_finite() && n.is_finite() && e.abs() <= MAX_ABS_METRES && n.abs() <= MAX_ABS_METRES) {
        return Err(unprocessable(
            "bad_truth",
            format!("{what} must be finite map coordinates within ±{MAX_ABS_METRES:e} m"),
        ));
    }
    Ok(())
}

/// Sequence numbers of a batch: at most [`MAX_SEQ`], consecutive, in driving order.
pub fn check_sequence(seqs: &[u64]) -> Result<(), AppError> {
    if let Some(&s) = seqs.iter().find(|&&s| s > MAX_SEQ) {
        return Err(unprocessable("bad_sequence", format!("sequence number {s} exceeds 2^53 ({MAX_SEQ})")));
    }
    if let Some(w) = seqs.windows(2).find(|w| w[0].checked_add(1) != Some(w[1])) {
        return Err(unprocessable(
            "bad_sequence",
            format!("a batch holds consecutive sequence numbers in driving order; {} follows {}", w[1], w[0]),
        ));
    }
    Ok(())
}

/// Counts the declared pixels of a request's images before any is decoded.
#[derive(Debug)]
pub struct PixelBudget {
    left: u64,
    max_side: u32,
    total: u64,
}

impl PixelBudget {
    pub fn new(config: &Config) -> Self {
        let total = config.server.max_request_pixels;
        Self { left: total, max_side: config.server.max_image_px as u32, total }
    }

    /// Charges a PNG by the size in its header (the first 24 bytes; nothing is decompressed).
    pub fn charge_png(&mut self, head: &[u8]) -> Result<(), AppError> {
        let (w, h) = l2rsi_core::bev::png::declared_size(head)
            .map_err(|e| unprocessable("bad_image", e.to_string()))?;
        if w > self.max_side || h > self.max_side {
            return Err(AppError::too_large(format!(
                "the PNG is {w}×{h} px; at most {} px per side",
                self.max_side
            )));
        }
        let px = u64::from(w) * u64::from(h);
        self.left = self.left.checked_sub(px).ok_or_else(|| {
            AppError::too_large(format!(
                "the request's images hold more than {} pixels in all (server.max_request_pixels)",
                self.total
            ))
        })?;
        Ok(())
    }

    /// Charges a base64 PNG by decoding only its first 33 bytes.
    pub fn charge_base64_png(&mut self, b64: &str) -> Result<(), AppError> {
        let b64 = b64.trim_start();
        let prefix = &b64.as_bytes()[..b64.len().min(44)];
        let head = base64::engine::general_purpose::STANDARD
            .decode(prefix)
            .map_err(|e| unprocessable("bad_image", format!("not base64: {e}")))?;
        self.charge_png(&head)
    }
}

fn png_error(e: PngError) -> AppError {
    match e {
        PngError::TooLarge { .. } => AppError::new(ErrorKind::PayloadTooLarge, "bad_image", e.to_string()),
        _ => unprocessable("bad_image", e.to_string()),
    }
}

/// A heading-up BEV image as uploaded, checked: square, 8..=max_image_px, classes in range.
pub fn validate_bev(image: &SemanticImage, max_px: usize) -> Result<(), AppError> {
    if image.width != image.height {
        return Err(unprocessable(
            "image_size",
            format!("a BEV covers d × d metres and must be square; got {}×{} px", image.width, image.height),
        ));
    }
    if image.width < 8 || image.width > max_px {
        return Err(unprocessable("image_size", format!("a BEV must be 8..={max_px} px square")));
    }
    image.validate_classes().map_err(|e| unprocessable("class_out_of_range", e.to_string()))
}

/// Decodes and validates a heading-up class-index PNG.
pub fn decode_bev_png(png: &[u8], max_px: usize) -> Result<SemanticImage, AppError> {
    let image = decode_class_png(png, max_px as u32).map_err(png_error)?;
    validate_bev(&image, max_px)?;
    Ok(image)
}

/// Decodes a base64 PNG.
pub fn decode_base64(b64: &str) -> Result<Vec<u8>, AppError> {
    base64::engine::general_purpose::STANDARD
        .decode(b64.trim())
        .map_err(|e| unprocessable("bad_image", format!("not base64: {e}")))
}

/// A heading-up BEV PNG → north-up BEV at the encoder's input size (SPEC §3).
pub fn north_up_from_png(
    png: &[u8],
    heading: Heading,
    max_px: usize,
    input_px: usize,
) -> Result<SemanticImage, AppError> {
    let image = decode_bev_png(png, max_px)?;
    Ok(super::localize::north_up_bev(&image, heading, input_px))
}

/// A point-cloud submap (with its KITTI labels, if any) → north-up BEV at the encoder's input
/// size, with the statistics of what was kept.
pub fn north_up_from_cloud(
    config: &Config,
    bev: BevParams,
    cloud: &Part,
    labels: Option<&Part>,
    p: &CloudParams,
    yaw: f64,
) -> Result<(SemanticImage, BevStats), AppError> {
    let format = match (&p.format, cloud.file_name.as_deref().and_then(CloudFormat::from_file_name)) {
        (Some(f), _) => f.parse::<CloudFormat>().map_err(|_| {
            unprocessable(
                "unknown_format",
                format!("unknown point-cloud format {f:?}; use pcd, kitti or ply"),
            )
        })?,
        (None, Some(f)) => f,
        (None, None) => {
            return Err(unprocessable("unknown_format", "name the point-cloud `format` (pcd, kitti, ply)"))
        }
    };
    let label_map = match &p.label_map {
        Some(m) => {
            let pairs: Result<Vec<(u16, u8)>, _> =
                m.iter().map(|(k, v)| k.trim().parse::<u16>().map(|k| (k, *v))).collect();
            let pairs = pairs
                .map_err(|_| unprocessable("bad_label_map", "label_map keys are label ids 0..=65535"))?;
            l2rsi_core::semantics::LabelMap::from_pairs(pairs)
                .map_err(|e| unprocessable("bad_label_map", e))?
        }
        None => l2rsi_core::semantics::LabelMap::default(),
    };
    let cfg = &config.lidar;
    let opts = ParseOptions {
        label_field: p.label_field.clone().unwrap_or_else(|| cfg.label_field.clone()),
        max_points: cfg.max_points,
        ..Default::default()
    };
    let labels = labels.map(|l| &l.chunks[..]);
    let upload = bev_from_upload(format, &cloud.chunks, labels, &opts, yaw, &LabelLut::new(&label_map), &bev)
        .map_err(|e| {
            let kind = if matches!(
                e,
                l2rsi_core::lidar::LidarError::TooManyPoints { .. }
                    | l2rsi_core::lidar::LidarError::TooLarge { .. }
            ) {
                ErrorKind::PayloadTooLarge
            } else if e.is_client_error() {
                ErrorKind::Unprocessable
            } else {
                ErrorKind::Internal
            };
            AppError::new(kind, e.code(), e.to_string())
        })?;
    Ok((upload.image, upload.stats))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_are_bounded_and_consecutive() {
        assert!(check_sequence(&[0, 1, 2]).is_ok());
        assert!(check_sequence(&[MAX_SEQ - 1, MAX_SEQ]).is_ok());
        assert_eq!(check_sequence(&[MAX_SEQ + 1]).unwrap_err().code, "bad_sequence");
        assert_eq!(check_sequence(&[u64::MAX]).unwrap_err().code, "bad_sequence");
        assert_eq!(check_sequence(&[3, 5]).unwrap_err().code, "bad_sequence");
        assert_eq!(check_sequence(&[5, 4]).unwrap_err().code, "bad_sequence");
    }

    #[test]
    fn headings_and_odometry_are_bounded() {
        assert!(checked_heading(Some(1.0), None).is_ok());
        assert_eq!(checked_heading(Some(1e308), None).unwrap_err().code, "bad_heading");
        assert_eq!(checked_heading(None, Some(1e4)).unwrap_err().code, "bad_heading");
        assert_eq!(checked_heading(Some(f64::NAN), None).unwrap_err().code, "bad_heading");
        assert!(check_odometry(1e5, -1e5, 300.0).is_ok());
        assert_eq!(check_odometry(f64::INFINITY, 0.0, 0.0).unwrap_err().code, "bad_odometry");
        assert_eq!(check_odometry(0.0, 1e300, 0.0).unwrap_err().code, "bad_odometry");
        assert_eq!(check_position("truth", f64::NAN, 0.0).unwrap_err().code, "bad_truth");
    }

    #[test]
    fn the_pixel_budget_reads_only_the_header() {
        let mut config = Config::default();
        config.server.max_request_pixels = 128 * 128 * 2;
        let png = l2rsi_core::bev::png::encode_class_png(&SemanticImage::empty(128, 128));
        let mut budget = PixelBudget::new(&config);
        budget.charge_png(&png[..24]).unwrap();
        let b64 = base64::engine::general_purpose::STANDARD.encode(&png);
        budget.charge_base64_png(&b64).unwrap();
        assert_eq!(budget.charge_png(&png).unwrap_err().kind, ErrorKind::PayloadTooLarge);
        // A header that claims a side beyond max_image_px is refused before any decoding.
        let mut huge = png.clone();
        huge[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        assert_eq!(PixelBudget::new(&config).charge_png(&huge).unwrap_err().kind, ErrorKind::PayloadTooLarge);
        assert_eq!(PixelBudget::new(&config).charge_png(b"GIF89a").unwrap_err().code, "bad_image");
    }
}
