//! Labelled point-cloud submaps → north-up semantic BEV (SPEC §1–§3). Pure library: parsing,
//! BEV projection and rendering; no HTTP, no SQL.
//!
//! Formats: PCD (`ascii`, `binary`, `binary_compressed`), SemanticKITTI (`.bin` + `.label`) and
//! PLY (`ascii`, `binary_little_endian`). Every parser returns a [`ParsedCloud`] or a typed
//! [`LidarError`] whose message names the problem; none panics on any input and none allocates
//! from a header count before checking it against [`ParseOptions::max_points`] and the size of
//! the payload actually present.
//!
//! Non-finite coordinates (NaN, ±inf, and F8 values beyond the f32 range) are **skipped and
//! counted** ([`ParsedCloud::skipped_non_finite`]) rather than refused: organised PCL clouds mark
//! missing returns with NaN, so refusing them would refuse most real organised scans.

pub mod bev;
pub mod kitti;
pub mod lzf;
pub mod pcd;
pub mod ply;
pub mod render;
mod scalar;

pub use bev::{bev_from_points, BevParams, BevStats, LabelLut};
pub use kitti::{bev_from_kitti, bev_from_kitti_chunks, parse_kitti, write_kitti};
pub use pcd::{parse_pcd, write_pcd, PcdEncoding};
pub use ply::{parse_ply, write_ply, PlyEncoding};
pub use render::{encode_index_png, render_color_png, PALETTE};

use std::fmt;
use std::str::FromStr;

/// Default cap on the number of points in one upload.
pub const DEFAULT_MAX_POINTS: usize = 2_000_000;
/// Default cap on the decompressed size of a `binary_compressed` PCD payload (2 M points of
/// up to 128 bytes each).
pub const DEFAULT_MAX_DECOMPRESSED_BYTES: usize = 256 << 20;

/// A labelled point cloud in `base_link` of its reference scan (x forward, y left, z up),
/// metres. `labels[i]` is the raw label of `xyz[i]` (SemanticKITTI: class id in the low 16 bits).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Point coordinates, metres.
    pub xyz: Vec<[f32; 3]>,
    /// Raw label of each point, same order as `xyz`.
    pub labels: Vec<u32>,
}

impl PointCloud {
    /// An empty cloud with room for `n` points.
    pub fn with_capacity(n: usize) -> Self {
        Self { xyz: Vec::with_capacity(n), labels: Vec::with_capacity(n) }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.xyz.len().min(self.labels.len())
    }

    /// Whether the cloud holds no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends one point and its raw label.
    pub fn push(&mut self, p: [f32; 3], label: u32) {
        self.xyz.push(p);
        self.labels.push(label);
    }
}

/// What a parser returns: the finite points and how many non-finite ones it dropped.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ParsedCloud {
    /// The finite points and their labels.
    pub cloud: PointCloud,
    /// Points dropped because x, y or z was NaN or infinite.
    pub skipped_non_finite: usize,
}

/// Parser settings shared by all formats.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseOptions {
    /// Name of the label field (PCD) or vertex property (PLY). Default `label`.
    pub label_field: String,
    /// Refuse inputs that declare (or hold) more points than this. Default 2,000,000.
    pub max_points: usize,
    /// Refuse `binary_compressed` PCD payloads that would decompress to more bytes than this.
    pub max_decompressed_bytes: usize,
}

impl Default for ParseOptions {
    fn default() -> Self {
        Self {
            label_field: "label".to_owned(),
            max_points: DEFAULT_MAX_POINTS,
            max_decompressed_bytes: DEFAULT_MAX_DECOMPRESSED_BYTES,
        }
    }
}

/// Upload formats, by the names an API accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CloudFormat {
    /// PCL `.pcd`, any of its three encodings (named in its own header).
    Pcd,
    /// SemanticKITTI `.bin` (float32 x y z remission) plus a separate `.label` (uint32).
    Kitti,
    /// `.ply`, ascii or binary_little_endian (named in its own header).
    Ply,
}

impl CloudFormat {
    /// Every format name, as [`Self::name`] spells it.
    pub const NAMES: [&'static str; 3] = ["pcd", "kitti", "ply"];

    /// The format's API name: `pcd`, `kitti` or `ply`.
    pub fn name(self) -> &'static str {
        match self {
            CloudFormat::Pcd => "pcd",
            CloudFormat::Kitti => "kitti",
            CloudFormat::Ply => "ply",
        }
    }
}

impl CloudFormat {
    /// Guesses the format from a file name's extension (`.pcd`, `.ply`, `.bin`), as uploads
    /// usually carry one.
    pub fn from_file_name(name: &str) -> Option<Self> {
        let ext = name.rsplit_once('.')?.1.to_ascii_lowercase();
        match ext.as_str() {
            "pcd" => Some(CloudFormat::Pcd),
            "ply" => Some(CloudFormat::Ply),
            "bin" => Some(CloudFormat::Kitti),
            _ => None,
        }
    }
}

impl fmt::Display for CloudFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CloudFormat {
    type Err = LidarError;

    /// Accepts `pcd`, `kitti` / `semantickitti` / `bin`, `ply` (case-insensitive).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "pcd" => Ok(CloudFormat::Pcd),
            "kitti" | "semantickitti" | "semantic_kitti" | "bin" => Ok(CloudFormat::Kitti),
            "ply" => Ok(CloudFormat::Ply),
            _ => Err(LidarError::UnknownFormat(s.chars().take(64).collect())),
        }
    }
}

/// Everything that can be wrong with an uploaded cloud or a BEV request. Every variant is the
/// client's fault (HTTP 400/422) except [`LidarError::Render`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LidarError {
    /// The format name is none of [`CloudFormat::NAMES`].
    #[error("unknown point-cloud format `{0}` (expected pcd, kitti or ply)")]
    UnknownFormat(String),
    /// The header names an encoding the parser does not read.
    #[error("unknown or unsupported encoding: {0}")]
    UnknownEncoding(String),
    /// The header cannot be parsed.
    #[error("malformed header: {0}")]
    BadHeader(String),
    /// The header's own values disagree (sizes, counts, duplicate fields).
    #[error("header/payload mismatch: {0}")]
    HeaderMismatch(String),
    /// A required field or property is absent.
    #[error("missing {what} `{name}` (present: {present})")]
    MissingField {
        /// What kind of field (`coordinate field`, `label field`, …).
        what: &'static str,
        /// Its name.
        name: String,
        /// The fields the header does declare.
        present: String,
    },
    /// The payload is shorter than the header says.
    #[error("truncated payload: {what}: need {needed} {unit}, got {got}")]
    Truncated {
        /// Which part of the payload.
        what: String,
        /// Amount required, in `unit`.
        needed: u64,
        /// Amount present, in `unit`.
        got: u64,
        /// `bytes`, `lines` or `values`.
        unit: &'static str,
    },
    /// More points than [`ParseOptions::max_points`].
    #[error("the cloud declares or holds {points} points, more than the limit of {limit}")]
    TooManyPoints {
        /// Points declared or present.
        points: u64,
        /// The limit.
        limit: usize,
    },
    /// A `binary_compressed` payload over [`ParseOptions::max_decompressed_bytes`].
    #[error("the compressed payload would decompress to {bytes} bytes, more than the limit of {limit}")]
    TooLarge {
        /// Decompressed size it declares, bytes.
        bytes: u64,
        /// The limit, bytes.
        limit: usize,
    },
    /// A SemanticKITTI `.label` file that does not hold one uint32 per point.
    #[error("label file holds {bytes} bytes but the scan has {points} points (expected {expected} bytes of uint32 labels)")]
    LabelLength {
        /// Size of the label file, bytes.
        bytes: u64,
        /// Points in the scan.
        points: u64,
        /// Size required (`4 × points`), bytes.
        expected: u64,
    },
    /// A token that does not parse as the number it should be.
    #[error("malformed number `{token}` for {what}")]
    MalformedNumber {
        /// Where it was (header key, point and field).
        what: String,
        /// The token as read.
        token: String,
    },
    /// The LZF data of a `binary_compressed` PCD is corrupt.
    #[error("corrupt LZF data: {0}")]
    Decompression(String),
    /// A SemanticKITTI upload without its `.label` file.
    #[error("format {0} needs a separate label file")]
    MissingLabelFile(CloudFormat),
    /// A separate label file for a format that carries labels inline (PCD, PLY).
    #[error("format {0} carries its labels inline; a separate label file is not accepted")]
    UnexpectedLabelFile(CloudFormat),
    /// The BEV parameters are out of range.
    #[error("invalid BEV parameters: {0}")]
    InvalidParams(String),
    /// Rendering or encoding the image failed (the server's fault, not the client's).
    #[error("cannot render image: {0}")]
    Render(String),
}

impl LidarError {
    /// A short stable code for API responses.
    pub fn code(&self) -> &'static str {
        match self {
            LidarError::UnknownFormat(_) => "unknown_format",
            LidarError::UnknownEncoding(_) => "unknown_encoding",
            LidarError::BadHeader(_) => "bad_header",
            LidarError::HeaderMismatch(_) => "header_mismatch",
            LidarError::MissingField { .. } => "missing_field",
            LidarError::Truncated { .. } => "truncated",
            LidarError::TooManyPoints { .. } => "too_many_points",
            LidarError::TooLarge { .. } => "too_large",
            LidarError::LabelLength { .. } => "label_length",
            LidarError::MalformedNumber { .. } => "malformed_number",
            LidarError::Decompression(_) => "corrupt_compression",
            LidarError::MissingLabelFile(_) => "missing_label_file",
            LidarError::UnexpectedLabelFile(_) => "unexpected_label_file",
            LidarError::InvalidParams(_) => "invalid_params",
            LidarError::Render(_) => "render_failed",
        }
    }

    /// Whether the error is the caller's fault (bad input) rather than ours.
    pub fn is_client_error(&self) -> bool {
        !matches!(self, LidarError::Render(_))
    }
}

/// Parses an upload of the given format. `labels` is the `.label` file for KITTI and must be
/// `None` for PCD and PLY, which carry labels inline.
pub fn parse_cloud(
    format: CloudFormat,
    data: &[u8],
    labels: Option<&[u8]>,
    opts: &ParseOptions,
) -> Result<ParsedCloud, LidarError> {
    match (format, labels) {
        (CloudFormat::Kitti, Some(l)) => parse_kitti(data, l, opts),
        (CloudFormat::Kitti, None) => Err(LidarError::MissingLabelFile(format)),
        (_, Some(_)) => Err(LidarError::UnexpectedLabelFile(format)),
        (CloudFormat::Pcd, None) => parse_pcd(data, opts),
        (CloudFormat::Ply, None) => parse_ply(data, opts),
    }
}

/// What an upload handler returns: the north-up BEV and where the points went.
#[derive(Debug, Clone, PartialEq)]
pub struct UploadBev {
    /// The north-up BEV, `input_px × input_px`.
    pub image: crate::bev::SemanticImage,
    /// BEV statistics over every point of the upload: `points_in` and `non_finite` include the
    /// points the parser skipped for non-finite coordinates.
    pub stats: BevStats,
}

/// Parses an upload and makes its BEV in one call (see [`parse_cloud`] and [`bev_from_points`]).
/// `data` and `labels` are the upload's bytes in the chunks they arrived in: a KITTI scan is read
/// across them ([`bev_from_kitti_chunks`]); the other formats are joined into one buffer first
/// (no copy when there is one chunk).
pub fn bev_from_upload<B: AsRef<[u8]>>(
    format: CloudFormat,
    data: &[B],
    labels: Option<&[B]>,
    opts: &ParseOptions,
    yaw_enu: f64,
    lut: &LabelLut,
    params: &BevParams,
) -> Result<UploadBev, LidarError> {
    // Check the cheap things before parsing a large upload.
    params.validate()?;
    if let (CloudFormat::Kitti, Some(l)) = (format, labels) {
        let (image, stats) = bev_from_kitti_chunks(data, l, opts, yaw_enu, lut, params)?;
        return Ok(UploadBev { image, stats });
    }
    let data = joined(data);
    let labels = labels.map(joined);
    let parsed = parse_cloud(format, &data, labels.as_deref(), opts)?;
    let (image, mut stats) = bev_from_points(&parsed.cloud, yaw_enu, lut, params)?;
    stats.points_in += parsed.skipped_non_finite;
    stats.non_finite += parsed.skipped_non_finite;
    Ok(UploadBev { image, stats })
}

/// Chunks as one buffer: borrowed when there is one.
fn joined<B: AsRef<[u8]>>(chunks: &[B]) -> std::borrow::Cow<'_, [u8]> {
    match chunks {
        [] => std::borrow::Cow::Borrowed(&[]),
        [one] => std::borrow::Cow::Borrowed(one.as_ref()),
        many => std::borrow::Cow::Owned(many.iter().flat_map(|c| c.as_ref().iter().copied()).collect()),
    }
}

/// Accumulates parsed points, dropping non-finite ones and counting them.
pub(crate) struct CloudBuilder {
    out: ParsedCloud,
}

impl CloudBuilder {
    /// `declared` comes from a header: it is only trusted up to what the payload can hold.
    pub(crate) fn new(declared: usize, payload_len: usize, min_bytes_per_point: usize) -> Self {
        let cap = declared.min(payload_len / min_bytes_per_point.max(1));
        Self { out: ParsedCloud { cloud: PointCloud::with_capacity(cap), skipped_non_finite: 0 } }
    }

    #[inline]
    pub(crate) fn push(&mut self, x: f32, y: f32, z: f32, label: u32) {
        if x.is_finite() && y.is_finite() && z.is_finite() {
            self.out.cloud.xyz.push([x, y, z]);
            self.out.cloud.labels.push(label);
        } else {
            self.out.skipped_non_finite += 1;
        }
    }

    pub(crate) fn finish(self) -> ParsedCloud {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_names_parse() {
        assert_eq!("PCD".parse::<CloudFormat>().unwrap(), CloudFormat::Pcd);
        assert_eq!("semantickitti".parse::<CloudFormat>().unwrap(), CloudFormat::Kitti);
        assert_eq!(" ply ".parse::<CloudFormat>().unwrap(), CloudFormat::Ply);
        let e = "las".parse::<CloudFormat>().unwrap_err();
        assert_eq!(e.code(), "unknown_format");
        assert!(e.to_string().contains("las"));
    }

    #[test]
    fn dispatch_checks_label_files() {
        let opts = ParseOptions::default();
        assert_eq!(
            parse_cloud(CloudFormat::Kitti, &[], None, &opts),
            Err(LidarError::MissingLabelFile(CloudFormat::Kitti))
        );
        assert_eq!(
            parse_cloud(CloudFormat::Pcd, &[], Some(&[]), &opts),
            Err(LidarError::UnexpectedLabelFile(CloudFormat::Pcd))
        );
        let c = PointCloud { xyz: vec![[1.0, 2.0, 3.0]], labels: vec![40] };
        let (bin, lab) = write_kitti(&c);
        assert_eq!(parse_cloud(CloudFormat::Kitti, &bin, Some(&lab), &opts).unwrap().cloud, c);
        let pcd = write_pcd(&c, PcdEncoding::Binary);
        assert_eq!(parse_cloud(CloudFormat::Pcd, &pcd, None, &opts).unwrap().cloud, c);
        let ply = write_ply(&c, PlyEncoding::Ascii);
        assert_eq!(parse_cloud(CloudFormat::Ply, &ply, None, &opts).unwrap().cloud, c);
    }

    #[test]
    fn upload_helper_counts_skipped_points() {
        let c = PointCloud {
            xyz: vec![[1.0, 2.0, -1.7], [f32::NAN, 0.0, 0.0], [99.0, 0.0, 0.0]],
            labels: vec![40; 3],
        };
        let pcd = write_pcd(&c, PcdEncoding::Binary);
        let lut = LabelLut::default();
        let upload = |chunks: &[&[u8]], params: &BevParams| {
            bev_from_upload(CloudFormat::Pcd, chunks, None, &ParseOptions::default(), 0.0, &lut, params)
        };
        let out = upload(&[&pcd[..]], &BevParams::default()).unwrap();
        assert_eq!(
            (out.stats.points_in, out.stats.non_finite, out.stats.kept, out.stats.out_of_square),
            (3, 1, 1, 1)
        );
        assert_eq!(out.image.data.iter().filter(|&&v| v == crate::semantics::ROAD).count(), 1);
        // A PCD that arrived in chunks (the header split mid-line) is joined, same result.
        let (a, rest) = pcd.split_at(20);
        let (b, c) = rest.split_at(rest.len() / 2);
        let chunked = upload(&[a, b, c], &BevParams::default()).unwrap();
        assert_eq!((chunked.image, chunked.stats), (out.image.clone(), out.stats));
        let bad = BevParams { input_px: 0, ..BevParams::default() };
        let e = upload(&[&pcd[..]], &bad);
        assert_eq!(e.unwrap_err().code(), "invalid_params");
        assert_eq!(CloudFormat::from_file_name("scan.000.PCD"), Some(CloudFormat::Pcd));
        assert_eq!(CloudFormat::from_file_name("000000.bin"), Some(CloudFormat::Kitti));
        assert_eq!(CloudFormat::from_file_name("cloud"), None);
    }
}
