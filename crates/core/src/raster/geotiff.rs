//! Single-band uint8 GeoTIFF reading and writing (SPEC §1, §2).
//!
//! Georeference comes from ModelPixelScale (33550) + ModelTiepoint (33922), or from a
//! non-rotated ModelTransformation (34264); the CRS from the GeoKeyDirectory (34735)
//! ProjectedCSTypeGeoKey (3072), which must be a UTM zone. GTRasterTypeGeoKey (1025)
//! PixelIsPoint shifts the origin by half a pixel to the outer corner we store.

use super::{GeoTransform, RasterError, SemanticRaster};
use crate::geo::UtmCrs;
use std::fs::File;
use std::io::{BufReader, BufWriter, Seek, Write};
use std::path::Path;
use tiff::decoder::{Decoder, Limits};
use tiff::encoder::colortype::Gray8;
use tiff::encoder::{Compression, DeflateLevel, TiffEncoder, TiffKind};
use tiff::tags::{PhotometricInterpretation, SampleFormat, Tag};
use tiff::ColorType;

/// TIFF tag ModelPixelScale: pixel size in model units.
pub const TAG_MODEL_PIXEL_SCALE: u16 = 33550;
/// TIFF tag ModelTiepoint: a raster point tied to a model point.
pub const TAG_MODEL_TIEPOINT: u16 = 33922;
/// TIFF tag ModelTransformation: a 4 × 4 raster-to-model matrix.
pub const TAG_MODEL_TRANSFORMATION: u16 = 34264;
/// TIFF tag GeoKeyDirectory: the GeoKeys.
pub const TAG_GEO_KEY_DIRECTORY: u16 = 34735;

/// GeoKey GTModelTypeGeoKey: projected, geographic or geocentric.
pub const KEY_GT_MODEL_TYPE: u16 = 1024;
/// GeoKey GTRasterTypeGeoKey: PixelIsArea or PixelIsPoint.
pub const KEY_GT_RASTER_TYPE: u16 = 1025;
/// GeoKey GTCitationGeoKey: free-text description.
pub const KEY_GT_CITATION: u16 = 1026;
/// GeoKey GeographicTypeGeoKey: EPSG code of a geographic CRS.
pub const KEY_GEOGRAPHIC_TYPE: u16 = 2048;
/// GeoKey ProjectedCSTypeGeoKey: EPSG code of the projected CRS (a UTM zone here).
pub const KEY_PROJECTED_CS_TYPE: u16 = 3072;
/// GeoKey ProjLinearUnitsGeoKey: linear unit (9001 = metre).
pub const KEY_PROJ_LINEAR_UNITS: u16 = 3076;

/// GTRasterTypeGeoKey values.
pub const RASTER_PIXEL_IS_AREA: u16 = 1;
/// GTRasterTypeGeoKey PixelIsPoint: the tiepoint is a pixel centre (the origin shifts half a pixel).
pub const RASTER_PIXEL_IS_POINT: u16 = 2;

const MODEL_TYPE_PROJECTED: u16 = 1;
const MODEL_TYPE_GEOGRAPHIC: u16 = 2;
const LINEAR_UNIT_METRE: u16 = 9001;
const USER_DEFINED: u16 = 32767;

/// Rasters above this many pixels are refused before allocating (a corrupt header must not
/// abort the process); 64 Gpx is far beyond any map this service holds.
const MAX_PIXELS: u64 = 1 << 36;

fn tiff_err(path: &Path, e: tiff::TiffError) -> RasterError {
    use std::io::ErrorKind::{InvalidData, UnexpectedEof};
    match e {
        // A short or garbled file surfaces as an I/O error from the decoder; it is a format problem.
        tiff::TiffError::IoError(source) if !matches!(source.kind(), UnexpectedEof | InvalidData) => {
            RasterError::Io { path: path.display().to_string(), source }
        }
        other => RasterError::Format(format!("{}: not a readable TIFF: {other}", path.display())),
    }
}

/// `(width, height)` of a TIFF from its first image directory, without decoding any pixel
/// (to refuse an oversized upload before allocating for it).
pub fn dimensions(path: impl AsRef<Path>) -> Result<(usize, usize), RasterError> {
    let path = path.as_ref();
    let file =
        File::open(path).map_err(|source| RasterError::Io { path: path.display().to_string(), source })?;
    let mut dec = Decoder::new(BufReader::new(file)).map_err(|e| tiff_err(path, e))?;
    let (w, h) = dec.dimensions().map_err(|e| tiff_err(path, e))?;
    Ok((w as usize, h as usize))
}

/// Reads a single-band uint8 GeoTIFF in a UTM CRS. The pixels are decoded straight into the
/// raster's buffer (one copy of the image in memory).
pub fn read(path: impl AsRef<Path>) -> Result<SemanticRaster, RasterError> {
    let path = path.as_ref();
    let p = path.display();
    let file = File::open(path).map_err(|source| RasterError::Io { path: p.to_string(), source })?;
    let mut limits = Limits::default();
    // We decode into our own buffer; the crate's whole-image cap (256 MiB) would refuse big maps.
    limits.decoding_buffer_size = usize::MAX;
    let mut dec = Decoder::new(BufReader::new(file)).map_err(|e| tiff_err(path, e))?.with_limits(limits);

    let (width, height) = dec.dimensions().map_err(|e| tiff_err(path, e))?;
    let colour = dec.colortype().map_err(|e| tiff_err(path, e))?;
    match colour {
        ColorType::Gray(8) | ColorType::Palette(8) => {}
        ColorType::Gray(b) | ColorType::Palette(b) => {
            return Err(RasterError::Format(format!(
                "{p}: {b}-bit samples; a semantic raster must be 8-bit (uint8 class indices)"
            )))
        }
        ColorType::Multiband { num_samples, .. } => {
            return Err(RasterError::Format(format!(
                "{p}: {num_samples} bands; a semantic raster must have exactly one band of class indices"
            )))
        }
        other => {
            return Err(RasterError::Format(format!(
            "{p}: colour type {other:?} has more than one band; a semantic raster must be single-band uint8"
        )))
        }
    }
    let photometric =
        dec.find_tag_unsigned::<u16>(Tag::PhotometricInterpretation).map_err(|e| tiff_err(path, e))?;
    if photometric == Some(PhotometricInterpretation::WhiteIsZero.to_u16()) {
        // The decoder would invert the values, which destroys class indices.
        return Err(RasterError::Format(format!(
            "{p}: PhotometricInterpretation WhiteIsZero is not supported; write BlackIsZero or palette"
        )));
    }
    if let Some(formats) =
        dec.find_tag_unsigned_vec::<u16>(Tag::SampleFormat).map_err(|e| tiff_err(path, e))?
    {
        if formats.iter().any(|&f| f != SampleFormat::Uint.to_u16()) {
            return Err(RasterError::Format(format!(
                "{p}: sample format {formats:?} is not unsigned integer; expected uint8 class indices"
            )));
        }
    }

    let transform = read_transform(&mut dec, path)?;
    let crs = read_crs(&mut dec, path)?;

    let n = width as u64 * height as u64;
    if n == 0 || n > MAX_PIXELS {
        return Err(RasterError::Format(format!("{p}: implausible size {width} × {height}")));
    }
    let n = n as usize;
    let mut data = Vec::new();
    data.try_reserve_exact(n)
        .map_err(|_| RasterError::Format(format!("{p}: cannot allocate {width} × {height} pixels")))?;
    data.resize(n, 0u8);
    dec.read_image_bytes(&mut data).map_err(|e| tiff_err(path, e))?;
    Ok(SemanticRaster { width: width as usize, height: height as usize, data, transform, crs })
}

fn tag_f64s<R: std::io::Read + Seek>(
    dec: &mut Decoder<R>,
    tag: u16,
    path: &Path,
) -> Result<Option<Vec<f64>>, RasterError> {
    match dec.find_tag(Tag::from_u16_exhaustive(tag)).map_err(|e| tiff_err(path, e))? {
        None => Ok(None),
        Some(v) => v.into_f64_vec().map(Some).map_err(|e| {
            RasterError::Georef(format!("{}: tag {tag} is not a list of doubles: {e}", path.display()))
        }),
    }
}

/// The GeoKeyDirectory as `(key, value)` pairs of the SHORT-valued keys (the ones we need).
fn geo_keys<R: std::io::Read + Seek>(
    dec: &mut Decoder<R>,
    path: &Path,
) -> Result<Vec<(u16, u16)>, RasterError> {
    let p = path.display();
    let Some(v) =
        dec.find_tag(Tag::from_u16_exhaustive(TAG_GEO_KEY_DIRECTORY)).map_err(|e| tiff_err(path, e))?
    else {
        return Err(RasterError::Georef(format!(
            "{p}: no GeoKeyDirectory (tag 34735): the CRS is unknown; write a GeoTIFF with a UTM EPSG code"
        )));
    };
    let v =
        v.into_u16_vec().map_err(|e| RasterError::Georef(format!("{p}: malformed GeoKeyDirectory: {e}")))?;
    if v.len() < 4 || v[0] != 1 {
        return Err(RasterError::Georef(format!("{p}: malformed GeoKeyDirectory header {v:?}")));
    }
    let count = v[3] as usize;
    if v.len() < 4 + 4 * count {
        return Err(RasterError::Georef(format!(
            "{p}: GeoKeyDirectory announces {count} keys but holds {}",
            (v.len() - 4) / 4
        )));
    }
    Ok(v[4..4 + 4 * count]
        .chunks_exact(4)
        // Location 0 means the value sits in the entry itself; others point into other tags.
        .filter(|k| k[1] == 0)
        .map(|k| (k[0], k[3]))
        .collect())
}

fn read_crs<R: std::io::Read + Seek>(dec: &mut Decoder<R>, path: &Path) -> Result<UtmCrs, RasterError> {
    let p = path.display();
    let keys = geo_keys(dec, path)?;
    let key = |id: u16| keys.iter().find(|k| k.0 == id).map(|k| k.1);
    match key(KEY_GT_MODEL_TYPE) {
        None | Some(MODEL_TYPE_PROJECTED) => {}
        Some(MODEL_TYPE_GEOGRAPHIC) => {
            let g = key(KEY_GEOGRAPHIC_TYPE).map(|g| format!(" (EPSG:{g})")).unwrap_or_default();
            return Err(RasterError::Georef(format!(
                "{p}: geographic CRS{g} in degrees is not supported; reproject to UTM (EPSG 326zz/327zz)"
            )));
        }
        Some(m) => {
            return Err(RasterError::Georef(format!(
                "{p}: GTModelType {m} is not supported; expected a projected UTM CRS"
            )))
        }
    }
    if let Some(u) = key(KEY_PROJ_LINEAR_UNITS) {
        if u != LINEAR_UNIT_METRE {
            return Err(RasterError::Georef(format!("{p}: linear unit {u} is not metres (9001)")));
        }
    }
    match key(KEY_PROJECTED_CS_TYPE) {
        None => Err(RasterError::Georef(format!(
            "{p}: no ProjectedCSTypeGeoKey (3072): the CRS is unknown; expected a UTM EPSG code"
        ))),
        Some(USER_DEFINED) => Err(RasterError::Georef(format!(
            "{p}: user-defined projection is not supported; expected a UTM EPSG code (326zz/327zz)"
        ))),
        Some(epsg) => Ok(UtmCrs::from_epsg(epsg as u32)?),
    }
}

fn read_transform<R: std::io::Read + Seek>(
    dec: &mut Decoder<R>,
    path: &Path,
) -> Result<GeoTransform, RasterError> {
    let p = path.display();
    let pixel_is_point = {
        // The raster type lives in the key directory; a missing directory is reported by read_crs.
        let keys = geo_keys(dec, path).unwrap_or_default();
        match keys.iter().find(|k| k.0 == KEY_GT_RASTER_TYPE).map(|k| k.1) {
            None | Some(RASTER_PIXEL_IS_AREA) => false,
            Some(RASTER_PIXEL_IS_POINT) => true,
            Some(t) => return Err(RasterError::Georef(format!("{p}: unknown GTRasterType {t}"))),
        }
    };
    let scale = tag_f64s(dec, TAG_MODEL_PIXEL_SCALE, path)?;
    let tie = tag_f64s(dec, TAG_MODEL_TIEPOINT, path)?;
    let matrix = tag_f64s(dec, TAG_MODEL_TRANSFORMATION, path)?;

    // (origin of raster point (0,0), pixel_w, pixel_h) in model space.
    let (e0, n0, pw, ph) = match (scale, tie, matrix) {
        (Some(s), Some(t), _) => {
            if s.len() < 2 || t.len() < 6 {
                return Err(RasterError::Georef(format!(
                    "{p}: malformed ModelPixelScale {s:?} or ModelTiepoint {t:?}"
                )));
            }
            // The first tiepoint anchors the grid (as GDAL does when a pixel scale is present).
            let (i, j, x, y) = (t[0], t[1], t[3], t[4]);
            if s[1] <= 0.0 {
                return Err(RasterError::Georef(format!(
                    "{p}: ModelPixelScale Y {} ≤ 0: the raster is not north-up",
                    s[1]
                )));
            }
            (x - i * s[0], y + j * s[1], s[0], s[1])
        }
        (_, _, Some(m)) => {
            if m.len() < 16 {
                return Err(RasterError::Georef(format!("{p}: ModelTransformation has {} values, not 16", m.len())));
            }
            // Row-major 4×4: X = a·I + b·J + d, Y = e·I + f·J + h.
            let (a, b, d, e, f, h) = (m[0], m[1], m[3], m[4], m[5], m[7]);
            if b != 0.0 || e != 0.0 {
                return Err(RasterError::Georef(format!(
                    "{p}: ModelTransformation is rotated or sheared (b = {b}, e = {e}); only north-up rasters are supported"
                )));
            }
            if f >= 0.0 {
                return Err(RasterError::Georef(format!(
                    "{p}: ModelTransformation row step {f} ≥ 0: the raster is not north-up"
                )));
            }
            (d, h, a, -f)
        }
        _ => {
            return Err(RasterError::Georef(format!(
                "{p}: missing georeference: needs ModelPixelScale (33550) + ModelTiepoint (33922) or ModelTransformation (34264)"
            )))
        }
    };
    if !(pw.is_finite() && ph.is_finite() && e0.is_finite() && n0.is_finite() && pw > 0.0 && ph > 0.0) {
        return Err(RasterError::Georef(format!(
            "{p}: invalid pixel size {pw} × {ph} or origin ({e0}, {n0})"
        )));
    }
    // PixelIsPoint: raster point (0,0) is the centre of the top-left pixel.
    let (origin_e, origin_n) = if pixel_is_point { (e0 - 0.5 * pw, n0 + 0.5 * ph) } else { (e0, n0) };
    Ok(GeoTransform { origin_e, origin_n, pixel_w: pw, pixel_h: ph })
}

/// Options for [`write_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WriteOptions {
    /// Deflate-compress the strips (class rasters are mostly flat: typically 20–50× smaller).
    pub deflate: bool,
    /// Write GTRasterType PixelIsPoint (tiepoint at the centre of the top-left pixel) instead of
    /// the default PixelIsArea (tiepoint at its outer corner). The georeference is the same.
    pub pixel_is_point: bool,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self { deflate: true, pixel_is_point: false }
    }
}

/// Writes a deflate-compressed uint8 GeoTIFF (PixelIsArea).
pub fn write(raster: &SemanticRaster, path: impl AsRef<Path>) -> Result<(), RasterError> {
    write_with(raster, path, WriteOptions::default())
}

/// Writes a uint8 GeoTIFF with the given options; BigTIFF when it could pass 4 GiB.
pub fn write_with(
    raster: &SemanticRaster,
    path: impl AsRef<Path>,
    opts: WriteOptions,
) -> Result<(), RasterError> {
    let path = path.as_ref();
    let p = path.display().to_string();
    if raster.width == 0 || raster.height == 0 || raster.data.len() != raster.width * raster.height {
        return Err(RasterError::Format(format!(
            "{p}: raster {} × {} with {} pixels cannot be written",
            raster.width,
            raster.height,
            raster.data.len()
        )));
    }
    let (w, h) = (
        u32::try_from(raster.width).map_err(|_| RasterError::Format(format!("{p}: width too large")))?,
        u32::try_from(raster.height).map_err(|_| RasterError::Format(format!("{p}: height too large")))?,
    );
    let file = File::create(path).map_err(|source| RasterError::Io { path: p.clone(), source })?;
    let mut out = BufWriter::with_capacity(1 << 20, file);
    let compression =
        if opts.deflate { Compression::Deflate(DeflateLevel::Fast) } else { Compression::Uncompressed };
    // Uncompressed data near 4 GiB needs BigTIFF offsets; compressed class maps stay far below.
    let big = raster.data.len() as u64 > 3_900_000_000;
    let res = if big {
        TiffEncoder::new_big(&mut out)
            .and_then(|e| encode(e.with_compression(compression), raster, w, h, opts))
    } else {
        TiffEncoder::new(&mut out).and_then(|e| encode(e.with_compression(compression), raster, w, h, opts))
    };
    res.map_err(|e| match e {
        tiff::TiffError::IoError(source) => RasterError::Io { path: p.clone(), source },
        other => RasterError::Format(format!("{p}: cannot encode TIFF: {other}")),
    })?;
    out.flush().map_err(|source| RasterError::Io { path: p, source })
}

fn encode<W: Write + Seek, K: TiffKind>(
    mut enc: TiffEncoder<W, K>,
    raster: &SemanticRaster,
    w: u32,
    h: u32,
    opts: WriteOptions,
) -> tiff::TiffResult<()> {
    let t = raster.transform;
    let mut img = enc.new_image::<Gray8>(w, h)?;
    let (raster_type, tie_e, tie_n) = if opts.pixel_is_point {
        (RASTER_PIXEL_IS_POINT, t.origin_e + 0.5 * t.pixel_w, t.origin_n - 0.5 * t.pixel_h)
    } else {
        (RASTER_PIXEL_IS_AREA, t.origin_e, t.origin_n)
    };
    let citation =
        format!("WGS 84 / UTM zone {}{}|", raster.crs.zone, if raster.crs.north { 'N' } else { 'S' });
    let epsg = raster.crs.epsg() as u16;
    // Keys sorted by id, as the GeoTIFF spec requires.
    let keys: [u16; 24] = [
        1,
        1,
        0,
        5,
        KEY_GT_MODEL_TYPE,
        0,
        1,
        MODEL_TYPE_PROJECTED,
        KEY_GT_RASTER_TYPE,
        0,
        1,
        raster_type,
        KEY_GT_CITATION,
        34737,
        citation.len() as u16,
        0,
        KEY_PROJECTED_CS_TYPE,
        0,
        1,
        epsg,
        KEY_PROJ_LINEAR_UNITS,
        0,
        1,
        LINEAR_UNIT_METRE,
    ];
    let d = img.encoder();
    d.write_tag(Tag::ModelPixelScaleTag, &[t.pixel_w, t.pixel_h, 0.0][..])?;
    d.write_tag(Tag::ModelTiepointTag, &[0.0, 0.0, 0.0, tie_e, tie_n, 0.0][..])?;
    d.write_tag(Tag::GeoKeyDirectoryTag, &keys[..])?;
    d.write_tag(Tag::GeoAsciiParamsTag, citation.as_str())?;
    img.write_data(&raster.data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_small() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.tif");
        let crs = UtmCrs::from_epsg(32632).unwrap();
        let r = SemanticRaster {
            width: 3,
            height: 2,
            data: vec![0, 1, 2, 3, 4, 1],
            transform: GeoTransform {
                origin_e: 500_000.0,
                origin_n: 5_200_000.0,
                pixel_w: 0.5,
                pixel_h: 0.5,
            },
            crs,
        };
        write(&r, &path).unwrap();
        let back = read(&path).unwrap();
        assert_eq!(back.data, r.data);
        assert_eq!(back.transform, r.transform);
        assert_eq!(back.crs, crs);
    }
}
