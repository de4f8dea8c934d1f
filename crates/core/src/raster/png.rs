//! 8-bit grayscale or palette PNG + ESRI world file (`.pgw`) semantic rasters (SPEC §1).
//!
//! Decoded with `Transformations::IDENTITY` so palette indices stay the class indices.
//! A world file holds six lines `A D B E C F`: pixel width, two rotation terms, the (negative)
//! pixel height and the easting/northing of the CENTRE of the top-left pixel. A PNG carries
//! no CRS, so the caller names the EPSG code.

use super::{GeoTransform, RasterError, SemanticRaster};
use crate::geo::UtmCrs;
use ::png::{BitDepth, ColorType, Transformations};
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Class colours (RGB) used for written palettes and previews: unknown black, road grey,
/// sidewalk sandy brown, vegetation forest green, building firebrick.
pub const CLASS_COLOURS: [[u8; 3]; 5] =
    [[0, 0, 0], [0x80, 0x80, 0x80], [0xf4, 0xa4, 0x60], [0x22, 0x8b, 0x22], [0xb2, 0x22, 0x22]];

/// The default world file next to a PNG: same stem, extension `pgw`.
pub fn default_world_file(png_path: &Path) -> PathBuf {
    png_path.with_extension("pgw")
}

/// Reads an 8-bit grayscale or palette PNG georeferenced by an ESRI world file
/// (`world_file`, default [`default_world_file`]) in the UTM CRS `epsg`.
pub fn read(
    png_path: impl AsRef<Path>,
    world_file: Option<&Path>,
    epsg: u32,
) -> Result<SemanticRaster, RasterError> {
    let png_path = png_path.as_ref();
    let crs = UtmCrs::from_epsg(epsg)?;
    let wf = world_file.map(Path::to_path_buf).unwrap_or_else(|| default_world_file(png_path));
    let transform = read_world_file(&wf)?;
    let (width, height, data) = read_pixels(png_path)?;
    Ok(SemanticRaster { width, height, data, transform, crs })
}

/// Decodes the class indices of an 8-bit grayscale or palette PNG: `(width, height, pixels)`.
pub fn read_pixels(png_path: &Path) -> Result<(usize, usize, Vec<u8>), RasterError> {
    let p = png_path.display();
    let file = File::open(png_path).map_err(|source| RasterError::Io { path: p.to_string(), source })?;
    let mut dec = ::png::Decoder::new(BufReader::new(file));
    dec.set_transformations(Transformations::IDENTITY);
    let mut reader = dec.read_info().map_err(|e| decode_err(png_path, e))?;
    let info = reader.info();
    let (w, h) = (info.width as usize, info.height as usize);
    match (info.color_type, info.bit_depth) {
        (ColorType::Grayscale | ColorType::Indexed, BitDepth::Eight) => {}
        (ColorType::Grayscale | ColorType::Indexed, d) => {
            return Err(RasterError::Format(format!(
                "{p}: {}-bit PNG; a semantic image must be 8-bit (one byte per class index)",
                d as u8
            )))
        }
        (c, d) => {
            return Err(RasterError::Format(format!(
                "{p}: {c:?} {}-bit PNG; a semantic image must be 8-bit grayscale or palette (single band)",
                d as u8
            )))
        }
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| RasterError::Format(format!("{p}: image size {w} × {h} overflows")))?;
    if size != w * h {
        return Err(RasterError::Format(format!("{p}: unexpected decoded size {size} for {w} × {h}")));
    }
    let mut data = Vec::new();
    data.try_reserve_exact(size)
        .map_err(|_| RasterError::Format(format!("{p}: cannot allocate {w} × {h}")))?;
    data.resize(size, 0u8);
    reader.next_frame(&mut data).map_err(|e| decode_err(png_path, e))?;
    Ok((w, h, data))
}

fn decode_err(path: &Path, e: ::png::DecodingError) -> RasterError {
    use std::io::ErrorKind::{InvalidData, UnexpectedEof};
    match e {
        ::png::DecodingError::IoError(source) if !matches!(source.kind(), UnexpectedEof | InvalidData) => {
            RasterError::Io { path: path.display().to_string(), source }
        }
        other => RasterError::Format(format!("{}: not a readable PNG: {other}", path.display())),
    }
}

/// Parses an ESRI world file into a north-up [`GeoTransform`]; refuses rotation and south-up.
pub fn read_world_file(path: &Path) -> Result<GeoTransform, RasterError> {
    let p = path.display();
    let text =
        std::fs::read_to_string(path).map_err(|source| RasterError::Io { path: p.to_string(), source })?;
    parse_world_file(&text).map_err(|m| RasterError::Georef(format!("{p}: {m}")))
}

/// Parses the six values `A D B E C F` of a world file.
pub fn parse_world_file(text: &str) -> Result<GeoTransform, String> {
    let vals: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse::<f64>().map_err(|_| format!("world file value {t:?} is not a number")))
        .collect::<Result<_, _>>()?;
    let [a, d, b, e, c, f] = vals[..] else {
        return Err(format!("world file has {} values; expected 6 (A D B E C F)", vals.len()));
    };
    if !vals.iter().all(|v| v.is_finite()) {
        return Err("world file holds a non-finite value".into());
    }
    if d != 0.0 || b != 0.0 {
        return Err(format!("world file is rotated (D = {d}, B = {b}); only north-up rasters are supported"));
    }
    if e >= 0.0 {
        return Err(format!("world file pixel height E = {e} ≥ 0: the raster is not north-up"));
    }
    if a <= 0.0 {
        return Err(format!("world file pixel width A = {a} ≤ 0"));
    }
    // C/F name the centre of the top-left pixel; we store its outer corner.
    Ok(GeoTransform { origin_e: c - 0.5 * a, origin_n: f - 0.5 * e, pixel_w: a, pixel_h: -e })
}

/// World file text for a transform (centre of the top-left pixel, 12 decimals).
pub fn world_file_text(t: &GeoTransform) -> String {
    let (c, f) = t.pixel_centre(0.0, 0.0);
    format!("{:.12}\n0.0\n0.0\n{:.12}\n{:.12}\n{:.12}\n", t.pixel_w, -t.pixel_h, c, f)
}

/// Writes the raster as a palette PNG (class colours, indices exact) and its `.pgw`.
pub fn write(raster: &SemanticRaster, path: impl AsRef<Path>) -> Result<(), RasterError> {
    let path = path.as_ref();
    write_indexed(path, raster.width, raster.height, &raster.data)?;
    let wf = default_world_file(path);
    std::fs::write(&wf, world_file_text(&raster.transform))
        .map_err(|source| RasterError::Io { path: wf.display().to_string(), source })
}

/// The 256-entry palette: class colours first, then a grey ramp so any index is displayable.
pub fn class_palette() -> Vec<u8> {
    let mut pal = Vec::with_capacity(768);
    for i in 0..256usize {
        match CLASS_COLOURS.get(i) {
            Some(c) => pal.extend_from_slice(c),
            None => pal.extend_from_slice(&[i as u8; 3]),
        }
    }
    pal
}

/// Writes `data` (row-major class indices) as an 8-bit palette PNG without a world file.
pub fn write_indexed(path: &Path, width: usize, height: usize, data: &[u8]) -> Result<(), RasterError> {
    let p = path.display().to_string();
    if width == 0 || height == 0 || data.len() != width * height {
        return Err(RasterError::Format(format!("{p}: {width} × {height} image with {} pixels", data.len())));
    }
    let (w, h) = (
        u32::try_from(width).map_err(|_| RasterError::Format(format!("{p}: width too large")))?,
        u32::try_from(height).map_err(|_| RasterError::Format(format!("{p}: height too large")))?,
    );
    let file = File::create(path).map_err(|source| RasterError::Io { path: p.clone(), source })?;
    let mut out = BufWriter::with_capacity(1 << 20, file);
    let mut enc = ::png::Encoder::new(&mut out, w, h);
    enc.set_color(ColorType::Indexed);
    enc.set_depth(BitDepth::Eight);
    enc.set_palette(class_palette());
    enc.set_compression(::png::Compression::Fast);
    let enc_err = |e: ::png::EncodingError| match e {
        ::png::EncodingError::IoError(source) => RasterError::Io { path: p.clone(), source },
        other => RasterError::Format(format!("{p}: cannot encode PNG: {other}")),
    };
    let mut writer = enc.write_header().map_err(enc_err)?;
    writer.write_image_data(data).map_err(enc_err)?;
    writer.finish().map_err(enc_err)?;
    out.flush().map_err(|source| RasterError::Io { path: p.clone(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_file_centre_convention() {
        let t = parse_world_file("0.5\n0\n0\n-0.5\n500000.25\n5200000.75\n").unwrap();
        assert_eq!(
            t,
            GeoTransform { origin_e: 500_000.0, origin_n: 5_200_001.0, pixel_w: 0.5, pixel_h: 0.5 }
        );
        assert_eq!(parse_world_file(&world_file_text(&t)).unwrap(), t);
        assert!(parse_world_file("0.5 0.1 0 -0.5 1 2").unwrap_err().contains("rotated"));
        assert!(parse_world_file("0.5 0 0 0.5 1 2").unwrap_err().contains("north-up"));
        assert!(parse_world_file("0.5 0 0 -0.5 1").unwrap_err().contains("6"));
    }
}
