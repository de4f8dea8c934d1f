//! Class-index PNG decoding for uploaded BEVs: 8-bit grayscale or palette, read with identity
//! transformations so palette indices stay exact (SPEC §1).

use super::SemanticImage;

/// Why an uploaded class-index PNG was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum PngError {
    /// Not a PNG, or the decoder failed.
    #[error("not a readable PNG: {0}")]
    Decode(String),
    /// A colour type or bit depth other than 8-bit grayscale or palette.
    #[error("the PNG is {0}; a class-index image must be 8-bit grayscale or 8-bit palette")]
    Kind(String),
    /// Larger than the caller's limit per side.
    #[error("the PNG is {width}×{height} px; at most {max} px per side")]
    TooLarge {
        /// Declared width, pixels.
        width: u32,
        /// Declared height, pixels.
        height: u32,
        /// Largest side allowed, pixels.
        max: u32,
    },
}

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Width and height as a PNG's header declares them, from its first 24 bytes (signature, then
/// the IHDR chunk, which the format requires first), without decompressing anything: limits on
/// the declared size are checked before any work is spent on an upload.
pub fn declared_size(head: &[u8]) -> Result<(u32, u32), PngError> {
    if head.len() < 24 || head[..8] != PNG_SIGNATURE || &head[12..16] != b"IHDR" {
        return Err(PngError::Decode("no PNG signature and IHDR header".into()));
    }
    let be = |i: usize| u32::from_be_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
    Ok((be(16), be(20)))
}

/// Decodes a class-index PNG, refusing images larger than `max_px` per side before allocating.
pub fn decode_class_png(bytes: &[u8], max_px: u32) -> Result<SemanticImage, PngError> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(|e| PngError::Decode(e.to_string()))?;
    let info = reader.info();
    let (w, h) = (info.width, info.height);
    if w > max_px || h > max_px {
        return Err(PngError::TooLarge { width: w, height: h, max: max_px });
    }
    match (info.color_type, info.bit_depth) {
        (png::ColorType::Grayscale | png::ColorType::Indexed, png::BitDepth::Eight) => {}
        (c, d) => return Err(PngError::Kind(format!("{c:?} at {} bits", d as u8))),
    }
    let size = reader.output_buffer_size().ok_or_else(|| PngError::Decode("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let frame = reader.next_frame(&mut buf).map_err(|e| PngError::Decode(e.to_string()))?;
    let (w, h) = (w as usize, h as usize);
    let stride = frame.line_size;
    let mut data = Vec::with_capacity(w * h);
    for r in 0..h {
        data.extend_from_slice(&buf[r * stride..r * stride + w]);
    }
    SemanticImage::new(w, h, data).map_err(|e| PngError::Decode(e.to_string()))
}

/// Encodes a class image as an 8-bit grayscale PNG of class indices.
pub fn encode_class_png(img: &SemanticImage) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width as u32, img.height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        // Writing to a Vec cannot fail for a well-formed image.
        if let Ok(mut w) = enc.write_header() {
            let _ = w.write_image_data(&img.data);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let mut img = SemanticImage::empty(16, 8);
        img.set(3, 2, 4);
        img.set(15, 7, 1);
        let bytes = encode_class_png(&img);
        assert_eq!(decode_class_png(&bytes, 64).unwrap(), img);
        assert!(matches!(decode_class_png(&bytes, 10), Err(PngError::TooLarge { .. })));
        assert!(matches!(decode_class_png(b"not a png", 64), Err(PngError::Decode(_))));
        assert!(matches!(decode_class_png(&bytes[..bytes.len() / 2], 64), Err(PngError::Decode(_))));
        assert_eq!(declared_size(&bytes), Ok((16, 8)));
        assert!(declared_size(&bytes[..20]).is_err());
        assert!(declared_size(b"not a png at all, really not").is_err());
    }

    #[test]
    fn palette_indices_are_kept() {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, 4, 1);
            enc.set_color(png::ColorType::Indexed);
            enc.set_depth(png::BitDepth::Eight);
            enc.set_palette(vec![0, 0, 0, 128, 128, 128, 244, 164, 96, 34, 139, 34, 178, 34, 34]);
            let mut w = enc.write_header().unwrap();
            w.write_image_data(&[0, 1, 2, 4]).unwrap();
        }
        assert_eq!(decode_class_png(&out, 64).unwrap().data, vec![0, 1, 2, 4]);
    }
}
