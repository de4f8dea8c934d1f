//! PNG output of semantic images: a colour preview for people and an 8-bit index PNG whose
//! pixel values are the class indices themselves (SPEC §1).

use super::LidarError;
use crate::bev::SemanticImage;
use crate::semantics::NUM_CLASSES;

/// Preview colours by class index: unknown black, road grey, sidewalk sandy brown,
/// vegetation forest green, building firebrick red.
pub const PALETTE: [[u8; 3]; NUM_CLASSES] =
    [[0x00, 0x00, 0x00], [0x80, 0x80, 0x80], [0xf4, 0xa4, 0x60], [0x22, 0x8b, 0x22], [0xb2, 0x22, 0x22]];

/// Colour shown for values outside the classes (never produced by this crate): magenta.
const INVALID: [u8; 3] = [0xff, 0x00, 0xff];

fn check(img: &SemanticImage) -> Result<(u32, u32), LidarError> {
    let n = img.width.checked_mul(img.height);
    if img.width == 0 || img.height == 0 || n != Some(img.data.len()) {
        return Err(LidarError::Render(format!(
            "image is {}×{} with {} bytes of data",
            img.width,
            img.height,
            img.data.len()
        )));
    }
    let w = u32::try_from(img.width).map_err(|_| LidarError::Render("image too wide".into()))?;
    let h = u32::try_from(img.height).map_err(|_| LidarError::Render("image too tall".into()))?;
    Ok((w, h))
}

fn encode(w: u32, h: u32, color: png::ColorType, data: &[u8]) -> Result<Vec<u8>, LidarError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().map_err(|e| LidarError::Render(e.to_string()))?;
        wr.write_image_data(data).map_err(|e| LidarError::Render(e.to_string()))?;
        wr.finish().map_err(|e| LidarError::Render(e.to_string()))?;
    }
    Ok(out)
}

/// An RGB PNG of the image in [`PALETTE`] colours.
pub fn render_color_png(img: &SemanticImage) -> Result<Vec<u8>, LidarError> {
    let (w, h) = check(img)?;
    let rgb: Vec<u8> =
        img.data.iter().flat_map(|&v| PALETTE.get(v as usize).copied().unwrap_or(INVALID)).collect();
    encode(w, h, png::ColorType::Rgb, &rgb)
}

/// An 8-bit grayscale PNG whose pixel values are the class indices.
pub fn encode_index_png(img: &SemanticImage) -> Result<Vec<u8>, LidarError> {
    let (w, h) = check(img)?;
    encode(w, h, png::ColorType::Grayscale, &img.data)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(bytes: &[u8]) -> (png::ColorType, Vec<u8>) {
        let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
        dec.set_transformations(png::Transformations::IDENTITY);
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info.color_type, buf)
    }

    #[test]
    fn index_png_keeps_classes_and_colour_png_uses_palette() {
        let img = SemanticImage::new(3, 2, vec![0, 1, 2, 3, 4, 1]).unwrap();
        let (ct, data) = decode(&encode_index_png(&img).unwrap());
        assert_eq!((ct, data), (png::ColorType::Grayscale, img.data.clone()));
        let (ct, rgb) = decode(&render_color_png(&img).unwrap());
        assert_eq!(ct, png::ColorType::Rgb);
        assert_eq!(&rgb[..3], &[0, 0, 0]);
        assert_eq!(&rgb[3..6], &[0x80, 0x80, 0x80]);
        assert_eq!(&rgb[12..15], &[0xb2, 0x22, 0x22]);
    }

    #[test]
    fn bad_images_are_refused() {
        let bad = SemanticImage { width: 2, height: 2, data: vec![0; 3] };
        assert_eq!(render_color_png(&bad).unwrap_err().code(), "render_failed");
        assert!(encode_index_png(&SemanticImage::empty(0, 0)).is_err());
    }
}
