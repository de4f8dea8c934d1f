//! PCL `.pcd` files (v0.5–v0.7): `ascii`, `binary` and `binary_compressed` (LZF, one column
//! per field) payloads.
//!
//! Header: `VERSION`, `FIELDS` (or the old `COLUMNS`), `SIZE`, `TYPE`, `COUNT` (default 1),
//! `WIDTH`, `HEIGHT` (default 1), `VIEWPOINT` (validated, not applied: PCL does not apply it on
//! load either), `POINTS` (default WIDTH×HEIGHT), `DATA`. `#` lines are comments; any other
//! line is refused. Fields `x`, `y`, `z` and the label field (name configurable) may come in
//! any order and with any numeric type; other fields (intensity, rgb, ring, padding `_`,
//! `COUNT` > 1 descriptors …) are skipped. Bytes after the last point are ignored.

use super::lzf;
use super::scalar::{bad_label, Scalar};
use super::{CloudBuilder, LidarError, ParseOptions, ParsedCloud, PointCloud};
use std::fmt::Write as _;

/// The longest header accepted (the header is read before anything is trusted).
const MAX_HEADER_BYTES: usize = 256 * 1024;

/// The payload encoding named by a PCD header's `DATA` line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PcdEncoding {
    /// Whitespace-separated text, one point per line.
    Ascii,
    /// Packed little-endian points, fields interleaved.
    Binary,
    /// LZF-compressed, one column per field (PCL's `binary_compressed`).
    BinaryCompressed,
}

impl PcdEncoding {
    /// The name as written after `DATA`.
    pub fn name(self) -> &'static str {
        match self {
            PcdEncoding::Ascii => "ascii",
            PcdEncoding::Binary => "binary",
            PcdEncoding::BinaryCompressed => "binary_compressed",
        }
    }
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    scalar: Scalar,
    count: usize,
}

/// Where one of the four wanted values lives in a point.
#[derive(Debug, Clone, Copy)]
struct Slot {
    scalar: Scalar,
    /// Byte offset within a binary point record.
    byte_offset: usize,
    /// Token index within an ascii line.
    token: usize,
    /// Sum of `size × count` of the fields before it (column start / points, compressed).
    column: usize,
}

#[derive(Debug)]
struct Header {
    encoding: PcdEncoding,
    points: usize,
    point_size: usize,
    tokens_per_point: usize,
    /// x, y, z, label.
    slots: [Slot; 4],
    data_start: usize,
}

/// Parses a PCD file held in memory.
pub fn parse_pcd(data: &[u8], opts: &ParseOptions) -> Result<ParsedCloud, LidarError> {
    let h = parse_header(data, opts)?;
    let payload = data.get(h.data_start..).unwrap_or(&[]);
    match h.encoding {
        PcdEncoding::Ascii => read_ascii(&h, payload, &opts.label_field),
        PcdEncoding::Binary => read_binary(&h, payload, &opts.label_field),
        PcdEncoding::BinaryCompressed => read_compressed(&h, payload, opts),
    }
}

fn header_err(line: usize, msg: impl std::fmt::Display) -> LidarError {
    LidarError::BadHeader(format!("line {line}: {msg}"))
}

fn parse_u64(line: usize, key: &str, tok: &str) -> Result<u64, LidarError> {
    tok.parse::<u64>().map_err(|_| LidarError::MalformedNumber {
        what: format!("{key} in PCD header line {line}"),
        token: tok.chars().take(40).collect(),
    })
}

fn parse_header(data: &[u8], opts: &ParseOptions) -> Result<Header, LidarError> {
    let mut fields: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<u64>> = None;
    let mut types: Option<Vec<String>> = None;
    let mut counts: Option<Vec<u64>> = None;
    let (mut width, mut height, mut points): (Option<u64>, Option<u64>, Option<u64>) = (None, None, None);
    let (mut version, mut viewpoint) = (false, false);
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let (encoding, data_start) = loop {
        if pos >= data.len() {
            return Err(LidarError::BadHeader("no DATA line: the header never ends".into()));
        }
        if pos > MAX_HEADER_BYTES {
            return Err(LidarError::BadHeader(format!("no DATA line in the first {MAX_HEADER_BYTES} bytes")));
        }
        line_no += 1;
        let rest = data.get(pos..).unwrap_or(&[]);
        let (raw, next) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (rest.get(..i).unwrap_or(&[]), pos + i + 1),
            None => (rest, data.len()),
        };
        pos = next;
        let line =
            std::str::from_utf8(raw).map_err(|_| header_err(line_no, "not text (is this a PCD file?)"))?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut toks = line.split_ascii_whitespace();
        let key = toks.next().unwrap_or("");
        let vals: Vec<&str> = toks.collect();
        let dup =
            |seen: bool| if seen { Err(header_err(line_no, format!("{key} given twice"))) } else { Ok(()) };
        match key {
            "VERSION" => {
                dup(version)?;
                version = true;
            }
            "FIELDS" | "COLUMNS" => {
                dup(fields.is_some())?;
                if vals.is_empty() {
                    return Err(header_err(line_no, "FIELDS lists no fields"));
                }
                fields = Some(vals.iter().map(|s| s.to_string()).collect());
            }
            "SIZE" => {
                dup(sizes.is_some())?;
                sizes = Some(vals.iter().map(|t| parse_u64(line_no, "SIZE", t)).collect::<Result<_, _>>()?);
            }
            "TYPE" => {
                dup(types.is_some())?;
                types = Some(vals.iter().map(|s| s.to_string()).collect());
            }
            "COUNT" => {
                dup(counts.is_some())?;
                counts = Some(vals.iter().map(|t| parse_u64(line_no, "COUNT", t)).collect::<Result<_, _>>()?);
            }
            "WIDTH" | "HEIGHT" | "POINTS" => {
                let slot = match key {
                    "WIDTH" => &mut width,
                    "HEIGHT" => &mut height,
                    _ => &mut points,
                };
                if slot.is_some() {
                    return Err(header_err(line_no, format!("{key} given twice")));
                }
                let [v] = vals.as_slice() else {
                    return Err(header_err(line_no, format!("{key} takes one number, got {}", vals.len())));
                };
                *slot = Some(parse_u64(line_no, key, v)?);
            }
            "VIEWPOINT" => {
                dup(viewpoint)?;
                viewpoint = true;
                if vals.len() != 7 {
                    return Err(header_err(line_no, "VIEWPOINT takes 7 numbers (tx ty tz qw qx qy qz)"));
                }
                for v in &vals {
                    if !v.parse::<f64>().is_ok_and(f64::is_finite) {
                        return Err(LidarError::MalformedNumber {
                            what: format!("VIEWPOINT in PCD header line {line_no}"),
                            token: v.chars().take(40).collect(),
                        });
                    }
                }
            }
            "DATA" => {
                let [enc] = vals.as_slice() else {
                    return Err(header_err(line_no, "DATA takes one encoding name"));
                };
                let enc = match enc.to_ascii_lowercase().as_str() {
                    "ascii" => PcdEncoding::Ascii,
                    "binary" => PcdEncoding::Binary,
                    "binary_compressed" => PcdEncoding::BinaryCompressed,
                    _ => {
                        return Err(LidarError::UnknownEncoding(format!(
                            "PCD DATA `{}` (expected ascii, binary or binary_compressed)",
                            enc.chars().take(40).collect::<String>()
                        )))
                    }
                };
                break (enc, pos);
            }
            _ => {
                return Err(header_err(
                    line_no,
                    format!("unrecognised header line `{}`", line.chars().take(60).collect::<String>()),
                ))
            }
        }
    };

    let missing = |k: &str| LidarError::BadHeader(format!("no {k} line before DATA"));
    let names = fields.ok_or_else(|| missing("FIELDS"))?;
    let sizes = sizes.ok_or_else(|| missing("SIZE"))?;
    let types = types.ok_or_else(|| missing("TYPE"))?;
    let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
    for (k, n) in [("SIZE", sizes.len()), ("TYPE", types.len()), ("COUNT", counts.len())] {
        if n != names.len() {
            return Err(LidarError::HeaderMismatch(format!(
                "{k} has {n} entries but FIELDS has {}",
                names.len()
            )));
        }
    }
    let mut list = Vec::with_capacity(names.len());
    for (((name, &size), ty), &count) in names.into_iter().zip(&sizes).zip(&types).zip(&counts) {
        let scalar = Scalar::from_pcd(ty, size).ok_or_else(|| {
            LidarError::HeaderMismatch(format!(
                "field `{name}` has TYPE {} with SIZE {size}, not a valid type/size pair (F4, F8, U1/2/4/8, I1/2/4/8)",
                ty.chars().take(8).collect::<String>()
            ))
        })?;
        if count == 0 {
            return Err(LidarError::HeaderMismatch(format!("field `{name}` has COUNT 0")));
        }
        let count = usize::try_from(count)
            .map_err(|_| LidarError::HeaderMismatch(format!("field `{name}` has COUNT {count}")))?;
        list.push(Field { name, scalar, count });
    }

    let width = width.ok_or_else(|| missing("WIDTH"))?;
    let height = height.unwrap_or(1);
    let wh = width
        .checked_mul(height)
        .ok_or_else(|| LidarError::HeaderMismatch(format!("WIDTH {width} × HEIGHT {height} overflows")))?;
    let points = points.unwrap_or(wh);
    if wh != points {
        return Err(LidarError::HeaderMismatch(format!(
            "WIDTH × HEIGHT = {width} × {height} = {wh} but POINTS = {points}"
        )));
    }
    if points > opts.max_points as u64 {
        return Err(LidarError::TooManyPoints { points, limit: opts.max_points });
    }
    let points = points as usize; // ≤ max_points, a usize

    // Offsets, with overflow checks: COUNT values come straight from the header.
    let overflow = || LidarError::HeaderMismatch("field sizes × counts overflow".into());
    let (mut byte_offset, mut token) = (0usize, 0usize);
    let mut found: [Option<Slot>; 4] = [None; 4];
    let wanted = ["x", "y", "z", opts.label_field.as_str()];
    for f in &list {
        if let Some(k) = wanted.iter().position(|w| *w == f.name) {
            if found[k].is_some() {
                return Err(LidarError::HeaderMismatch(format!("field `{}` appears twice", f.name)));
            }
            if f.count != 1 {
                return Err(LidarError::HeaderMismatch(format!(
                    "field `{}` has COUNT {}; x, y, z and the label need COUNT 1",
                    f.name, f.count
                )));
            }
            found[k] = Some(Slot { scalar: f.scalar, byte_offset, token, column: byte_offset });
        }
        let bytes = f.scalar.size().checked_mul(f.count).ok_or_else(overflow)?;
        byte_offset = byte_offset.checked_add(bytes).ok_or_else(overflow)?;
        token = token.checked_add(f.count).ok_or_else(overflow)?;
    }
    let mut slots = [Slot { scalar: Scalar::U8, byte_offset: 0, token: 0, column: 0 }; 4];
    for (k, s) in found.iter().enumerate() {
        match s {
            Some(s) => slots[k] = *s,
            None => {
                return Err(LidarError::MissingField {
                    what: if k == 3 { "label field" } else { "coordinate field" },
                    name: wanted[k].to_string(),
                    present: list.iter().map(|f| f.name.as_str()).collect::<Vec<_>>().join(" "),
                })
            }
        }
    }
    Ok(Header { encoding, points, point_size: byte_offset, tokens_per_point: token, slots, data_start })
}

fn read_binary(h: &Header, payload: &[u8], label_field: &str) -> Result<ParsedCloud, LidarError> {
    let need = (h.points as u64) * (h.point_size as u64);
    if (payload.len() as u64) < need {
        return Err(LidarError::Truncated {
            what: format!("{} binary points of {} bytes", h.points, h.point_size),
            needed: need,
            got: payload.len() as u64,
            unit: "bytes",
        });
    }
    let [sx, sy, sz, sl] = h.slots;
    let mut b = CloudBuilder::new(h.points, payload.len(), h.point_size);
    // Fast path for the overwhelmingly common layout (float32 x y z, 32-bit label).
    let fast = [sx, sy, sz].iter().all(|s| s.scalar == Scalar::F32)
        && matches!(sl.scalar, Scalar::U32 | Scalar::I32)
        && [sx, sy, sz, sl].iter().all(|s| s.byte_offset + 4 <= h.point_size);
    if fast {
        let (ox, oy, oz, ol) = (sx.byte_offset, sy.byte_offset, sz.byte_offset, sl.byte_offset);
        for rec in payload.chunks_exact(h.point_size).take(h.points) {
            let f = |o: usize| rec.get(o..o + 4).and_then(|s| <[u8; 4]>::try_from(s).ok()).unwrap_or([0; 4]);
            b.push(
                f32::from_le_bytes(f(ox)),
                f32::from_le_bytes(f(oy)),
                f32::from_le_bytes(f(oz)),
                u32::from_le_bytes(f(ol)),
            );
        }
        return Ok(b.finish());
    }
    for (i, rec) in payload.chunks_exact(h.point_size).take(h.points).enumerate() {
        let rd = |s: &Slot| s.scalar.read_f32(rec, s.byte_offset).ok_or_else(internal);
        let label = sl.scalar.read_label(rec, sl.byte_offset).ok_or_else(internal)?;
        let label = label.map_err(|v| bad_label(label_field, i, v))?;
        b.push(rd(&sx)?, rd(&sy)?, rd(&sz)?, label);
    }
    Ok(b.finish())
}

/// Offsets are computed from the same header that sized the records, so a failed read means a
/// bug here, not bad input; report it rather than panic.
fn internal() -> LidarError {
    LidarError::HeaderMismatch("field offset outside its record (internal error)".into())
}

fn read_compressed(h: &Header, payload: &[u8], opts: &ParseOptions) -> Result<ParsedCloud, LidarError> {
    let word =
        |o: usize| payload.get(o..o + 4).and_then(|s| <[u8; 4]>::try_from(s).ok()).map(u32::from_le_bytes);
    let (Some(csize), Some(usize_)) = (word(0), word(4)) else {
        return Err(LidarError::Truncated {
            what: "the binary_compressed size words".into(),
            needed: 8,
            got: payload.len() as u64,
            unit: "bytes",
        });
    };
    let (csize, usize_) = (csize as u64, usize_ as u64);
    let expected = (h.points as u64) * (h.point_size as u64);
    if usize_ != expected {
        return Err(LidarError::HeaderMismatch(format!(
            "compressed block declares {usize_} bytes uncompressed but {} points of {} bytes need {expected}",
            h.points, h.point_size
        )));
    }
    if expected > opts.max_decompressed_bytes as u64 {
        return Err(LidarError::TooLarge { bytes: expected, limit: opts.max_decompressed_bytes });
    }
    let body = payload.get(8..).unwrap_or(&[]);
    if (body.len() as u64) < csize {
        return Err(LidarError::Truncated {
            what: "the LZF block".into(),
            needed: csize + 8,
            got: payload.len() as u64,
            unit: "bytes",
        });
    }
    if expected > csize.saturating_mul(lzf::MAX_EXPANSION) {
        return Err(LidarError::Decompression(format!(
            "{csize} compressed bytes cannot expand to {expected} bytes"
        )));
    }
    let block = body.get(..csize as usize).unwrap_or(&[]);
    let raw =
        lzf::decompress(block, expected as usize).map_err(|e| LidarError::Decompression(e.to_string()))?;
    // Column-major: field f occupies [points × offset_f, points × (offset_f + size_f × count_f)).
    let n = h.points;
    let col = |s: &Slot| -> Result<&[u8], LidarError> {
        let start = n.checked_mul(s.column).ok_or_else(internal)?;
        let len = n.checked_mul(s.scalar.size()).ok_or_else(internal)?;
        raw.get(start..start + len).ok_or_else(internal)
    };
    let [sx, sy, sz, sl] = h.slots;
    let (cx, cy, cz, cl) = (col(&sx)?, col(&sy)?, col(&sz)?, col(&sl)?);
    let mut b = CloudBuilder::new(n, raw.len(), h.point_size);
    for i in 0..n {
        let rd = |s: &Slot, c: &[u8]| s.scalar.read_f32(c, i * s.scalar.size()).ok_or_else(internal);
        let label = sl.scalar.read_label(cl, i * sl.scalar.size()).ok_or_else(internal)?;
        let label = label.map_err(|v| bad_label(&opts.label_field, i, v))?;
        b.push(rd(&sx, cx)?, rd(&sy, cy)?, rd(&sz, cz)?, label);
    }
    Ok(b.finish())
}

fn read_ascii(h: &Header, payload: &[u8], label_field: &str) -> Result<ParsedCloud, LidarError> {
    let text = std::str::from_utf8(payload).map_err(|e| LidarError::MalformedNumber {
        what: format!("ascii payload (not text at byte {})", e.valid_up_to()),
        token: "non-UTF-8 bytes".into(),
    })?;
    let [sx, sy, sz, sl] = h.slots;
    // Each point needs at least one character and a separator per token.
    let mut b = CloudBuilder::new(h.points, payload.len(), h.tokens_per_point.saturating_mul(2));
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    for i in 0..h.points {
        let line = lines.next().ok_or_else(|| LidarError::Truncated {
            what: format!("{} ascii points", h.points),
            needed: h.points as u64,
            got: i as u64,
            unit: "lines",
        })?;
        let (mut v, mut lab, mut n) = ([0f32; 3], 0u32, 0usize);
        for (t, tok) in line.split_ascii_whitespace().enumerate() {
            n += 1;
            let bad = |what: &str| LidarError::MalformedNumber {
                what: format!("{what} of ascii point {i}"),
                token: tok.chars().take(40).collect(),
            };
            if t == sx.token {
                v[0] = sx.scalar.parse_f32(tok).ok_or_else(|| bad("x"))?;
            } else if t == sy.token {
                v[1] = sy.scalar.parse_f32(tok).ok_or_else(|| bad("y"))?;
            } else if t == sz.token {
                v[2] = sz.scalar.parse_f32(tok).ok_or_else(|| bad("z"))?;
            } else if t == sl.token {
                lab = sl
                    .scalar
                    .parse_label(tok)
                    .ok_or_else(|| bad(&format!("label `{label_field}`")))?
                    .map_err(|val| bad_label(label_field, i, val))?;
            }
        }
        if n != h.tokens_per_point {
            return Err(LidarError::HeaderMismatch(format!(
                "ascii point {i} has {n} values but the fields need {}",
                h.tokens_per_point
            )));
        }
        b.push(v[0], v[1], v[2], lab);
    }
    if lines.next().is_some() {
        return Err(LidarError::HeaderMismatch(format!(
            "the ascii payload holds more than the {} points the header declares",
            h.points
        )));
    }
    Ok(b.finish())
}

/// Writes a cloud as PCD v0.7 with fields `x y z label` (F4 F4 F4 U4).
pub fn write_pcd(cloud: &PointCloud, encoding: PcdEncoding) -> Vec<u8> {
    let n = cloud.len();
    let mut out = String::new();
    let _ = write!(
        out,
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z label\nSIZE 4 4 4 4\n\
         TYPE F F F U\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {}\n",
        encoding.name()
    );
    let points = cloud.xyz.iter().zip(&cloud.labels);
    match encoding {
        PcdEncoding::Ascii => {
            for (p, l) in points {
                // `{}` prints the shortest text that parses back to the same f32.
                let _ = writeln!(out, "{} {} {} {l}", p[0], p[1], p[2]);
            }
            out.into_bytes()
        }
        PcdEncoding::Binary => {
            let mut bytes = out.into_bytes();
            bytes.reserve(16 * n);
            for (p, l) in points {
                for c in p {
                    bytes.extend_from_slice(&c.to_le_bytes());
                }
                bytes.extend_from_slice(&l.to_le_bytes());
            }
            bytes
        }
        PcdEncoding::BinaryCompressed => {
            let mut raw = Vec::with_capacity(16 * n);
            for k in 0..3 {
                raw.extend(cloud.xyz.iter().take(n).flat_map(|p| p[k].to_le_bytes()));
            }
            raw.extend(cloud.labels.iter().take(n).flat_map(|l| l.to_le_bytes()));
            let c = lzf::compress(&raw);
            let mut bytes = out.into_bytes();
            bytes.extend_from_slice(&(c.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            bytes.extend_from_slice(&c);
            bytes
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> ParseOptions {
        ParseOptions::default()
    }

    fn sample() -> PointCloud {
        PointCloud {
            xyz: vec![[1.5, -2.25, 0.125], [10.0, 20.0, -1.8], [-0.0, 3.0e-3, 123.456]],
            labels: vec![40, 50, (7 << 16) | 70],
        }
    }

    const ASCII: &str = "# .PCD v0.7 - Point Cloud Data file format
VERSION 0.7
FIELDS intensity label z y x rgb
SIZE 4 2 8 4 4 4
TYPE F U F F F U
COUNT 1 1 1 1 1 3
WIDTH 2
HEIGHT 2
VIEWPOINT 0 0 0 1 0 0 0
POINTS 4
DATA ascii
0.5 40 -1.75 2 1 1 2 3
0.1 48 0.25 -3.5 4 0 0 0
0.3 70 nan 1 1 9 9 9
0 50 7 8 9 1 1 1
";

    #[test]
    fn ascii_any_order_types_and_extra_fields() {
        let p = parse_pcd(ASCII.as_bytes(), &opts()).unwrap();
        assert_eq!(p.skipped_non_finite, 1);
        assert_eq!(p.cloud.xyz, vec![[1.0, 2.0, -1.75], [4.0, -3.5, 0.25], [9.0, 8.0, 7.0]]);
        assert_eq!(p.cloud.labels, vec![40, 48, 50]);
    }

    #[test]
    fn configurable_label_field() {
        let text = ASCII.replace("intensity label", "intensity semantic");
        let mut o = opts();
        assert!(matches!(
            parse_pcd(text.as_bytes(), &o),
            Err(LidarError::MissingField { name, .. }) if name == "label"
        ));
        o.label_field = "semantic".into();
        assert_eq!(parse_pcd(text.as_bytes(), &o).unwrap().cloud.labels, vec![40, 48, 50]);
    }

    #[test]
    fn hand_written_binary_with_padding_and_f8() {
        // FIELDS x _ y z label: x F8, 3 padding bytes, y F4, z I2 (integer coordinates), label I1.
        let mut f = b"VERSION .7\nFIELDS x _ y z label\nSIZE 8 1 4 2 1\nTYPE F U F I I\nCOUNT 1 3 1 1 1\n\
                      WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n"
            .to_vec();
        for (x, y, z, l) in [(1.25f64, -4.5f32, -2i16, 40i8), (f64::INFINITY, 0.0, 0, 1), (3.0, 6.0, 9, -1)] {
            f.extend_from_slice(&x.to_le_bytes());
            f.extend_from_slice(&[0xAA; 3]);
            f.extend_from_slice(&y.to_le_bytes());
            f.extend_from_slice(&z.to_le_bytes());
            f.push(l as u8);
        }
        // WIDTH says 2: the third record is trailing bytes, ignored.
        let p = parse_pcd(&f, &opts()).unwrap();
        assert_eq!(p.cloud.xyz, vec![[1.25, -4.5, -2.0]]);
        assert_eq!(p.cloud.labels, vec![40]);
        assert_eq!(p.skipped_non_finite, 1);
        // Truncated by one byte (with WIDTH 3).
        let f3 = String::from_utf8_lossy(&f).replace("WIDTH 2", "WIDTH 3").replace("POINTS 2", "POINTS 3");
        let f3 = [&f3.as_bytes()[..f3.find("DATA binary\n").unwrap() + 12], &f[f.len() - 54..f.len() - 1]]
            .concat();
        let e = parse_pcd(&f3, &opts()).unwrap_err();
        assert_eq!(e.to_string(), "truncated payload: 3 binary points of 18 bytes: need 54 bytes, got 53");
        assert!(e.to_string().starts_with("truncated payload"), "{e}");
    }

    #[test]
    fn all_encodings_round_trip() {
        let c = sample();
        for enc in [PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed] {
            let bytes = write_pcd(&c, enc);
            let p = parse_pcd(&bytes, &opts()).unwrap_or_else(|e| panic!("{enc:?}: {e}"));
            assert_eq!(p.cloud, c, "{enc:?}");
            assert_eq!(p.skipped_non_finite, 0);
        }
        let empty = PointCloud::default();
        for enc in [PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed] {
            assert_eq!(parse_pcd(&write_pcd(&empty, enc), &opts()).unwrap().cloud, empty, "{enc:?}");
        }
    }

    #[test]
    fn hand_written_compressed_columns() {
        // Two points, fields label(U2) x y z (F4), columns stored literally in one LZF run.
        let mut raw = Vec::new();
        raw.extend_from_slice(&40u16.to_le_bytes());
        raw.extend_from_slice(&50u16.to_le_bytes());
        for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        let mut lzf_block = vec![(raw.len() - 1) as u8];
        lzf_block.extend_from_slice(&raw);
        let mut f =
            b"FIELDS label x y z\nSIZE 2 4 4 4\nTYPE U F F F\nWIDTH 2\nDATA binary_compressed\n".to_vec();
        f.extend_from_slice(&(lzf_block.len() as u32).to_le_bytes());
        f.extend_from_slice(&(raw.len() as u32).to_le_bytes());
        f.extend_from_slice(&lzf_block);
        let p = parse_pcd(&f, &opts()).unwrap();
        assert_eq!(p.cloud.xyz, vec![[1.0, 3.0, 5.0], [2.0, 4.0, 6.0]]);
        assert_eq!(p.cloud.labels, vec![40, 50]);
    }

    fn err(text: &str) -> LidarError {
        parse_pcd(text.as_bytes(), &opts()).unwrap_err()
    }

    const H: &str = "FIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n";

    #[test]
    fn bad_headers_name_the_problem() {
        let e = err(&format!("{H}WIDTH 3\nHEIGHT 2\nPOINTS 5\nDATA ascii\n"));
        assert_eq!(e.code(), "header_mismatch");
        assert!(e.to_string().contains("WIDTH × HEIGHT = 3 × 2 = 6 but POINTS = 5"), "{e}");

        let e = err(&format!("{H}WIDTH 1\nDATA lzma\n"));
        assert_eq!(e.code(), "unknown_encoding");
        assert!(e.to_string().contains("lzma"));

        let e = err("FIELDS x y label\nSIZE 4 4 4\nTYPE F F U\nWIDTH 1\nDATA ascii\n1 2 3\n");
        assert!(
            matches!(&e, LidarError::MissingField { name, present, .. } if name == "z" && present == "x y label")
        );
        assert!(e.to_string().contains("missing coordinate field `z`"), "{e}");

        let e = err("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n");
        assert!(e.to_string().contains("missing label field `label`"), "{e}");

        let e = err("FIELDS x y z label\nSIZE 4 4 4\nTYPE F F F U\nWIDTH 1\nDATA ascii\n");
        assert!(e.to_string().contains("SIZE has 3 entries but FIELDS has 4"), "{e}");

        let e = err("FIELDS x y z label\nSIZE 4 4 2 4\nTYPE F F F U\nWIDTH 1\nDATA ascii\n");
        assert!(e.to_string().contains("field `z` has TYPE F with SIZE 2"), "{e}");

        let e = err(&format!("{H}WIDTH ten\nDATA ascii\n"));
        assert_eq!(e.code(), "malformed_number");
        assert!(e.to_string().contains("`ten` for WIDTH"), "{e}");

        let e = err(&format!("{H}WIDTH 1\nVIEWPOINT 0 0 0 1 0 0\nDATA ascii\n"));
        assert!(e.to_string().contains("VIEWPOINT takes 7 numbers"), "{e}");

        let e = err(&format!("{H}WIDTH 1\nFOO 3\nDATA ascii\n"));
        assert!(e.to_string().contains("unrecognised header line `FOO 3`"), "{e}");

        let e = err(&format!("{H}WIDTH 1\n"));
        assert!(e.to_string().contains("no DATA line"), "{e}");

        let e = err("FIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 3 1\nWIDTH 1\nDATA ascii\n");
        assert!(e.to_string().contains("field `z` has COUNT 3"), "{e}");

        let e = err("FIELDS x x z label\nSIZE 4 4 4 4\nTYPE F F F U\nWIDTH 1\nDATA ascii\n");
        assert!(e.to_string().contains("field `x` appears twice"), "{e}");

        let e = parse_pcd(&[0xff, 0xfe, b'\n', 0], &opts()).unwrap_err();
        assert!(e.to_string().contains("not text"), "{e}");
    }

    #[test]
    fn point_limit_is_checked_before_allocating() {
        // A tiny file claiming 4 billion points fails at once on the limit.
        let e = err(&format!("{H}WIDTH 65536\nHEIGHT 65536\nDATA binary\n"));
        assert_eq!(e, LidarError::TooManyPoints { points: 1 << 32, limit: 2_000_000 });
        let e = err(&format!("{H}WIDTH 18446744073709551615\nHEIGHT 2\nDATA binary\n"));
        assert!(e.to_string().contains("overflows"), "{e}");
        let mut o = opts();
        o.max_points = 2;
        let bytes = write_pcd(&sample(), PcdEncoding::Binary);
        assert_eq!(parse_pcd(&bytes, &o).unwrap_err(), LidarError::TooManyPoints { points: 3, limit: 2 });
        // Within the limit but with no payload: truncated, not an allocation of 1.9 M points.
        let e = err(&format!("{H}WIDTH 1900000\nDATA binary\n"));
        assert_eq!(e.code(), "truncated");
        let e = err(&format!("{H}WIDTH 1900000\nDATA ascii\n1 2 3 4\n"));
        assert_eq!(e.code(), "truncated");
        assert!(e.to_string().contains("need 1900000 lines, got 1"), "{e}");
    }

    #[test]
    fn bad_ascii_values() {
        let e = err(&format!("{H}WIDTH 2\nDATA ascii\n1 2 3 40\n1 2,5 3 40\n"));
        assert_eq!(e.to_string(), "malformed number `2,5` for y of ascii point 1");
        let e = err(&format!("{H}WIDTH 1\nDATA ascii\n1 2 3 -4\n"));
        assert!(e.to_string().contains("`-4` for label `label` of ascii point 0"), "{e}");
        let e = err(&format!("{H}WIDTH 1\nDATA ascii\n1 2 3\n"));
        assert!(e.to_string().contains("ascii point 0 has 3 values but the fields need 4"), "{e}");
        let e = err(&format!("{H}WIDTH 1\nDATA ascii\n1 2 3 4\n5 6 7 8\n"));
        assert!(e.to_string().contains("more than the 1 points"), "{e}");
        let e = err("FIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F F\nWIDTH 1\nDATA ascii\n1 2 3 4.5\n");
        assert!(e.to_string().contains("label field `label` of point 0"), "{e}");
        // CRLF line endings and blank lines are fine.
        let text = format!("{H}WIDTH 2\nDATA ascii\n1 2 3 40\n\n4 5 6 50\n").replace('\n', "\r\n");
        assert_eq!(parse_pcd(text.as_bytes(), &opts()).unwrap().cloud.labels, vec![40, 50]);
    }

    #[test]
    fn bad_compressed_payloads() {
        let bytes = write_pcd(&sample(), PcdEncoding::BinaryCompressed);
        let data_at =
            bytes.windows(5).position(|w| w == b"DATA ").unwrap() + "DATA binary_compressed\n".len();
        // Size words cut off.
        let e = parse_pcd(&bytes[..data_at + 6], &opts()).unwrap_err();
        assert_eq!(e.code(), "truncated");
        // Compressed block cut off.
        let e = parse_pcd(&bytes[..bytes.len() - 1], &opts()).unwrap_err();
        assert_eq!(e.code(), "truncated");
        assert!(e.to_string().contains("LZF block"), "{e}");
        // Uncompressed size disagreeing with the header.
        let mut b = bytes.clone();
        b[data_at + 4] ^= 1;
        let e = parse_pcd(&b, &opts()).unwrap_err();
        assert_eq!(e.code(), "header_mismatch");
        assert!(e.to_string().contains("need 48"), "{e}");
        // Corrupt stream: a back-reference as the first instruction.
        let mut b = bytes.clone();
        b[data_at + 8] = 0xE0;
        let e = parse_pcd(&b, &opts()).unwrap_err();
        assert_eq!(e.code(), "corrupt_compression");
        // Decompression limit.
        let mut o = opts();
        o.max_decompressed_bytes = 47;
        assert_eq!(parse_pcd(&bytes, &o).unwrap_err(), LidarError::TooLarge { bytes: 48, limit: 47 });
    }
}
