//! `.ply` point clouds: `ascii` and `binary_little_endian` (big-endian is refused by name).
//!
//! The `vertex` element must have scalar properties `x`, `y`, `z` and the label property
//! (name configurable, default `label`); its other properties, list properties included, are
//! skipped, and so are the elements before it (walked, since they may hold lists) and after it
//! (never read). The ascii body is read as a stream of whitespace-separated values, so line
//! breaks inside an element are tolerated.

use super::scalar::{bad_label, Scalar};
use super::{CloudBuilder, LidarError, ParseOptions, ParsedCloud, PointCloud};
use std::fmt::Write as _;

const MAX_HEADER_BYTES: usize = 256 * 1024;

/// The body encoding named by a PLY header's `format` line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PlyEncoding {
    /// `ascii`: whitespace-separated values.
    Ascii,
    /// `binary_little_endian`: packed little-endian values.
    BinaryLittleEndian,
}

#[derive(Debug, Clone, Copy)]
enum Prop {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<(String, Prop)>,
}

impl Element {
    /// Byte size of one instance when it holds no lists.
    fn fixed_size(&self) -> Option<usize> {
        self.props.iter().try_fold(0usize, |acc, (_, p)| match p {
            Prop::Scalar(s) => Some(acc + s.size()),
            Prop::List { .. } => None,
        })
    }
}

struct Header {
    encoding: PlyEncoding,
    elements: Vec<Element>,
    body_start: usize,
}

fn header_err(line: usize, msg: impl std::fmt::Display) -> LidarError {
    LidarError::BadHeader(format!("PLY line {line}: {msg}"))
}

fn parse_header(data: &[u8]) -> Result<Header, LidarError> {
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if pos >= data.len() {
            return Err(LidarError::BadHeader("PLY header has no end_header line".into()));
        }
        if pos > MAX_HEADER_BYTES {
            return Err(LidarError::BadHeader(format!(
                "no end_header in the first {MAX_HEADER_BYTES} bytes"
            )));
        }
        line_no += 1;
        let rest = data.get(pos..).unwrap_or(&[]);
        let (raw, next) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (rest.get(..i).unwrap_or(&[]), pos + i + 1),
            None => (rest, data.len()),
        };
        pos = next;
        let line = std::str::from_utf8(raw).map_err(|_| header_err(line_no, "not text"))?.trim();
        if line_no == 1 {
            if line != "ply" {
                return Err(LidarError::BadHeader("not a PLY file: the first line must be `ply`".into()));
            }
            continue;
        }
        let toks: Vec<&str> = line.split_ascii_whitespace().collect();
        match toks.as_slice() {
            [] => {}
            ["comment" | "obj_info", ..] => {}
            ["format", enc, _version] => {
                if encoding.is_some() {
                    return Err(header_err(line_no, "format given twice"));
                }
                encoding = Some(match *enc {
                    "ascii" => PlyEncoding::Ascii,
                    "binary_little_endian" => PlyEncoding::BinaryLittleEndian,
                    other => {
                        return Err(LidarError::UnknownEncoding(format!(
                            "PLY format `{}` (expected ascii or binary_little_endian)",
                            other.chars().take(40).collect::<String>()
                        )))
                    }
                });
            }
            ["element", name, count] => {
                let count = count.parse::<u64>().map_err(|_| LidarError::MalformedNumber {
                    what: format!("element count in PLY header line {line_no}"),
                    token: count.chars().take(40).collect(),
                })?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            ["property", rest @ ..] => {
                let el =
                    elements.last_mut().ok_or_else(|| header_err(line_no, "property before any element"))?;
                let ty = |t: &str| {
                    Scalar::from_ply(t).ok_or_else(|| {
                        header_err(
                            line_no,
                            format!("unknown property type `{}`", t.chars().take(20).collect::<String>()),
                        )
                    })
                };
                let (name, prop) = match rest {
                    ["list", c, i, name] => {
                        let count = ty(c)?;
                        if count.is_float() {
                            return Err(header_err(line_no, "list count type must be an integer type"));
                        }
                        (name, Prop::List { count, item: ty(i)? })
                    }
                    [t, name] => (name, Prop::Scalar(ty(t)?)),
                    _ => return Err(header_err(line_no, "malformed property line")),
                };
                el.props.push((name.to_string(), prop));
            }
            ["end_header"] => break,
            _ => {
                return Err(header_err(
                    line_no,
                    format!("unrecognised header line `{}`", line.chars().take(60).collect::<String>()),
                ))
            }
        }
    }
    let encoding = encoding.ok_or_else(|| LidarError::BadHeader("PLY header has no format line".into()))?;
    Ok(Header { encoding, elements, body_start: pos })
}

/// The vertex element's x, y, z and label property indices.
fn locate(el: &Element, label: &str) -> Result<[(usize, Scalar); 4], LidarError> {
    let mut out = [(0usize, Scalar::U8); 4];
    for (k, want) in ["x", "y", "z", label].iter().enumerate() {
        let mut hits = el.props.iter().enumerate().filter(|(_, (n, _))| n == want);
        let Some((i, (_, p))) = hits.next() else {
            return Err(LidarError::MissingField {
                what: if k == 3 { "label property" } else { "coordinate property" },
                name: want.to_string(),
                present: el.props.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(" "),
            });
        };
        if hits.next().is_some() {
            return Err(LidarError::HeaderMismatch(format!("vertex property `{want}` appears twice")));
        }
        match p {
            Prop::Scalar(s) => out[k] = (i, *s),
            Prop::List { .. } => {
                return Err(LidarError::HeaderMismatch(format!("vertex property `{want}` is a list")));
            }
        }
    }
    Ok(out)
}

/// Parses a PLY file held in memory.
pub fn parse_ply(data: &[u8], opts: &ParseOptions) -> Result<ParsedCloud, LidarError> {
    let h = parse_header(data)?;
    let vi = h.elements.iter().position(|e| e.name == "vertex").ok_or_else(|| LidarError::MissingField {
        what: "element",
        name: "vertex".into(),
        present: h.elements.iter().map(|e| e.name.as_str()).collect::<Vec<_>>().join(" "),
    })?;
    let (before, rest) = h.elements.split_at(vi);
    let vertex = rest.first().ok_or_else(|| LidarError::BadHeader("no vertex element".into()))?;
    if vertex.count > opts.max_points as u64 {
        return Err(LidarError::TooManyPoints { points: vertex.count, limit: opts.max_points });
    }
    let slots = locate(vertex, &opts.label_field)?;
    let body = data.get(h.body_start..).unwrap_or(&[]);
    match h.encoding {
        PlyEncoding::BinaryLittleEndian => read_binary(before, vertex, slots, body, &opts.label_field),
        PlyEncoding::Ascii => {
            let text = std::str::from_utf8(body).map_err(|e| LidarError::MalformedNumber {
                what: format!("ascii PLY body (not text at byte {})", e.valid_up_to()),
                token: "non-UTF-8 bytes".into(),
            })?;
            read_ascii(before, vertex, slots, text, &opts.label_field)
        }
    }
}

fn truncated(what: String, needed: u64, got: usize) -> LidarError {
    LidarError::Truncated { what, needed, got: got as u64, unit: "bytes" }
}

/// Reads a list length in binary at `pos` (`Err` for a negative length).
fn list_len(count: Scalar, b: &[u8], pos: usize) -> Option<Result<u64, i128>> {
    let v = count.read_int(b, pos)?;
    Some(u64::try_from(v).map_err(|_| v))
}

/// Skips one binary instance with lists starting at `pos`, returning the new position.
fn skip_instance(el: &Element, b: &[u8], mut pos: usize) -> Result<usize, LidarError> {
    for (name, p) in &el.props {
        match *p {
            Prop::Scalar(s) => pos += s.size(),
            Prop::List { count, item } => {
                let short =
                    || truncated(format!("list `{name}` of element `{}`", el.name), pos as u64 + 1, b.len());
                let n =
                    list_len(count, b, pos).ok_or_else(short)?.map_err(|v| LidarError::MalformedNumber {
                        what: format!("length of list `{name}`"),
                        token: v.to_string(),
                    })?;
                let bytes = n.saturating_mul(item.size() as u64);
                pos =
                    (pos as u64 + count.size() as u64).saturating_add(bytes).min(usize::MAX as u64) as usize;
            }
        }
        if pos > b.len() {
            return Err(truncated(format!("element `{}`", el.name), pos as u64, b.len()));
        }
    }
    Ok(pos)
}

fn read_binary(
    before: &[Element],
    vertex: &Element,
    slots: [(usize, Scalar); 4],
    b: &[u8],
    label_field: &str,
) -> Result<ParsedCloud, LidarError> {
    let mut pos = 0usize;
    for el in before {
        match el.fixed_size() {
            Some(size) => {
                let bytes = (size as u64).saturating_mul(el.count);
                if pos as u64 + bytes > b.len() as u64 {
                    return Err(truncated(
                        format!("{} `{}` elements", el.count, el.name),
                        pos as u64 + bytes,
                        b.len(),
                    ));
                }
                pos += bytes as usize;
            }
            None => {
                // Each instance takes at least one byte (its first list length), so this loop
                // ends within the payload whatever the declared count.
                for _ in 0..el.count {
                    pos = skip_instance(el, b, pos)?;
                }
            }
        }
    }
    let n = vertex.count as usize; // ≤ max_points
    let payload = b.get(pos..).unwrap_or(&[]);
    let [sx, sy, sz, sl] = slots;
    if let Some(size) = vertex.fixed_size() {
        let need = (size as u64) * (n as u64);
        if (payload.len() as u64) < need {
            return Err(truncated(format!("{n} vertices of {size} bytes"), need, payload.len()));
        }
        let offset = |i: usize| {
            vertex
                .props
                .iter()
                .take(i)
                .map(|(_, p)| if let Prop::Scalar(s) = p { s.size() } else { 0 })
                .sum::<usize>()
        };
        let (ox, oy, oz, ol) = (offset(sx.0), offset(sy.0), offset(sz.0), offset(sl.0));
        if size == 0 {
            return Err(LidarError::HeaderMismatch("vertex element has no properties".into()));
        }
        let mut out = CloudBuilder::new(n, payload.len(), size);
        let bug = || LidarError::HeaderMismatch("property offset outside its record (internal error)".into());
        for (i, rec) in payload.chunks_exact(size).take(n).enumerate() {
            let label =
                sl.1.read_label(rec, ol).ok_or_else(bug)?.map_err(|v| bad_label(label_field, i, v))?;
            out.push(
                sx.1.read_f32(rec, ox).ok_or_else(bug)?,
                sy.1.read_f32(rec, oy).ok_or_else(bug)?,
                sz.1.read_f32(rec, oz).ok_or_else(bug)?,
                label,
            );
        }
        return Ok(out.finish());
    }
    // Vertices with lists: walk each one.
    let mut out = CloudBuilder::new(n, payload.len(), 1);
    let mut p = 0usize;
    for i in 0..n {
        let (mut v, mut lab) = ([0f32; 3], 0u32);
        for (k, (name, prop)) in vertex.props.iter().enumerate() {
            let short = || truncated(format!("vertex {i} property `{name}`"), p as u64 + 1, payload.len());
            match *prop {
                Prop::Scalar(s) => {
                    if k == sl.0 {
                        lab = s
                            .read_label(payload, p)
                            .ok_or_else(short)?
                            .map_err(|val| bad_label(label_field, i, val))?;
                    } else if k == sx.0 || k == sy.0 || k == sz.0 {
                        let c = s.read_f32(payload, p).ok_or_else(short)?;
                        v[if k == sx.0 {
                            0
                        } else if k == sy.0 {
                            1
                        } else {
                            2
                        }] = c;
                    } else if p + s.size() > payload.len() {
                        return Err(short());
                    }
                    p += s.size();
                }
                Prop::List { .. } => {
                    let el = Element { name: "vertex".into(), count: 1, props: vec![(name.clone(), *prop)] };
                    p = skip_instance(&el, payload, p)?;
                }
            }
        }
        out.push(v[0], v[1], v[2], lab);
    }
    Ok(out.finish())
}

fn read_ascii(
    before: &[Element],
    vertex: &Element,
    slots: [(usize, Scalar); 4],
    text: &str,
    label_field: &str,
) -> Result<ParsedCloud, LidarError> {
    let mut toks = text.split_ascii_whitespace();
    let mut taken = 0u64;
    let mut next = |what: &dyn Fn() -> String| {
        taken += 1;
        toks.next().ok_or_else(|| LidarError::Truncated {
            what: format!("ascii PLY body ({})", what()),
            needed: taken,
            got: taken - 1,
            unit: "values",
        })
    };
    let list_len = |tok: &str, what: &str| {
        tok.parse::<u64>().map_err(|_| LidarError::MalformedNumber {
            what: format!("length of list `{what}`"),
            token: tok.chars().take(40).collect(),
        })
    };
    for el in before {
        if el.props.is_empty() {
            continue; // consumes no values, however many instances it declares
        }
        // Every instance consumes at least one value, so running out of values ends the loop.
        for _ in 0..el.count {
            for (name, p) in &el.props {
                let tok = next(&|| format!("element `{}` property `{name}`", el.name))?;
                if let Prop::List { .. } = p {
                    for _ in 0..list_len(tok, name)? {
                        next(&|| format!("list `{name}`"))?;
                    }
                }
            }
        }
    }
    let n = vertex.count as usize; // ≤ max_points
    let [sx, sy, sz, sl] = slots;
    let min_per_vertex = 2 * vertex.props.len().max(1);
    let mut out = CloudBuilder::new(n, text.len(), min_per_vertex);
    for i in 0..n {
        let (mut v, mut lab) = ([0f32; 3], 0u32);
        for (k, (name, p)) in vertex.props.iter().enumerate() {
            let tok = next(&|| format!("vertex {i} property `{name}`"))?;
            let bad = || LidarError::MalformedNumber {
                what: format!("property `{name}` of vertex {i}"),
                token: tok.chars().take(40).collect(),
            };
            match *p {
                Prop::Scalar(s) if k == sl.0 => {
                    lab =
                        s.parse_label(tok).ok_or_else(bad)?.map_err(|val| bad_label(label_field, i, val))?;
                }
                Prop::Scalar(s) if k == sx.0 || k == sy.0 || k == sz.0 => {
                    let c = s.parse_f32(tok).ok_or_else(bad)?;
                    v[if k == sx.0 {
                        0
                    } else if k == sy.0 {
                        1
                    } else {
                        2
                    }] = c;
                }
                Prop::Scalar(_) => {}
                Prop::List { .. } => {
                    for _ in 0..list_len(tok, name)? {
                        next(&|| format!("list `{name}`"))?;
                    }
                }
            }
        }
        out.push(v[0], v[1], v[2], lab);
    }
    Ok(out.finish())
}

/// Writes a cloud as PLY with vertex properties `float x, float y, float z, uint label`.
pub fn write_ply(cloud: &PointCloud, encoding: PlyEncoding) -> Vec<u8> {
    let n = cloud.len();
    let enc = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
    };
    let mut out = String::new();
    let _ = write!(
        out,
        "ply\nformat {enc} 1.0\ncomment l2rsi labelled cloud\nelement vertex {n}\nproperty float x\n\
         property float y\nproperty float z\nproperty uint label\nend_header\n"
    );
    let points = cloud.xyz.iter().zip(&cloud.labels);
    match encoding {
        PlyEncoding::Ascii => {
            for (p, l) in points {
                let _ = writeln!(out, "{} {} {} {l}", p[0], p[1], p[2]);
            }
            out.into_bytes()
        }
        PlyEncoding::BinaryLittleEndian => {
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
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> ParseOptions {
        ParseOptions::default()
    }

    #[test]
    fn ascii_with_other_elements_and_lists() {
        let text =
            "ply\r\nformat ascii 1.0\ncomment made by hand\nelement camera 1\nproperty list uchar float k\n\
                    property int id\nelement vertex 3\nproperty double z\nproperty uchar red\n\
                    property list uchar int idx\nproperty float x\nproperty short label\nproperty float y\n\
                    element face 1\nproperty list uchar int vertex_indices\nend_header\n\
                    3 0.1 0.2 0.3 7\n-1.5 255 2 1 2 1 40 2\n0.25 0 0\n 3 48 4\nnan 1 0 5 50 6\n3 0 1 2\n";
        let p = parse_ply(text.as_bytes(), &opts()).unwrap();
        assert_eq!(p.cloud.xyz, vec![[1.0, 2.0, -1.5], [3.0, 4.0, 0.25]]);
        assert_eq!(p.cloud.labels, vec![40, 48]);
        assert_eq!(p.skipped_non_finite, 1);
    }

    #[test]
    fn binary_hand_written_fixed_and_with_lists() {
        // Fixed-size vertex: uchar label, float x, double y, float z, plus a preceding element.
        let mut f = b"ply\nformat binary_little_endian 1.0\nelement meta 2\nproperty short a\n\
                      element vertex 2\nproperty uchar label\nproperty float x\nproperty double y\n\
                      property float z\nend_header\n"
            .to_vec();
        f.extend_from_slice(&[1, 0, 2, 0]);
        for (l, x, y, z) in [(40u8, 1.0f32, 2.0f64, 3.0f32), (70, -1.0, -2.0, -3.0)] {
            f.push(l);
            f.extend_from_slice(&x.to_le_bytes());
            f.extend_from_slice(&y.to_le_bytes());
            f.extend_from_slice(&z.to_le_bytes());
        }
        let p = parse_ply(&f, &opts()).unwrap();
        assert_eq!(p.cloud.xyz, vec![[1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]]);
        assert_eq!(p.cloud.labels, vec![40, 70]);
        let e = parse_ply(&f[..f.len() - 1], &opts()).unwrap_err();
        assert_eq!(e.code(), "truncated");
        assert!(e.to_string().contains("2 vertices of 17 bytes"), "{e}");

        // Vertex with a list between x and the rest.
        let mut g = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n\
                      property list uchar ushort n\nproperty float y\nproperty float z\nproperty int label\nend_header\n"
            .to_vec();
        for (x, list, y, z, l) in
            [(1.0f32, vec![5u16, 6], 2.0f32, 3.0f32, 50i32), (4.0, vec![], 5.0, 6.0, 44)]
        {
            g.extend_from_slice(&x.to_le_bytes());
            g.push(list.len() as u8);
            for v in list {
                g.extend_from_slice(&v.to_le_bytes());
            }
            g.extend_from_slice(&y.to_le_bytes());
            g.extend_from_slice(&z.to_le_bytes());
            g.extend_from_slice(&l.to_le_bytes());
        }
        let p = parse_ply(&g, &opts()).unwrap();
        assert_eq!(p.cloud.xyz, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert_eq!(p.cloud.labels, vec![50, 44]);
        let e = parse_ply(&g[..g.len() - 2], &opts()).unwrap_err();
        assert_eq!(e.code(), "truncated");
    }

    #[test]
    fn round_trips() {
        let c = PointCloud { xyz: vec![[1.5, -2.0, 0.1], [7.0, 8.0, 9.0]], labels: vec![40, 1 << 20 | 48] };
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
            assert_eq!(parse_ply(&write_ply(&c, enc), &opts()).unwrap().cloud, c, "{enc:?}");
        }
    }

    fn err(text: &str) -> LidarError {
        parse_ply(text.as_bytes(), &opts()).unwrap_err()
    }

    const V: &str =
        "element vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uint label\n";

    #[test]
    fn bad_inputs_name_the_problem() {
        let e = err(&format!("ply\nformat binary_big_endian 1.0\n{V}end_header\n"));
        assert_eq!(e.code(), "unknown_encoding");
        assert!(e.to_string().contains("binary_big_endian"), "{e}");
        assert!(err("PLY\n").to_string().contains("first line must be `ply`"));
        assert!(err(&format!("ply\n{V}end_header\n")).to_string().contains("no format line"));
        assert!(err(&format!("ply\nformat ascii 1.0\n{V}")).to_string().contains("no end_header"));
        let e = err(&format!("ply\nformat ascii 1.0\n{}end_header\n1 2 3\n", V.replace("label", "class")));
        assert!(e.to_string().contains("missing label property `label` (present: x y z class)"), "{e}");
        let e = err("ply\nformat ascii 1.0\nelement face 1\nproperty uchar a\nend_header\n1\n");
        assert!(e.to_string().contains("missing element `vertex`"), "{e}");
        let e = err(&format!("ply\nformat ascii 1.0\n{}end_header\n", V.replace("uint label", "quad label")));
        assert!(e.to_string().contains("unknown property type `quad`"), "{e}");
        let e = err(&format!("ply\nformat ascii 1.0\n{}end_header\n1 2 3\n", V));
        assert_eq!(e.code(), "truncated");
        let e = err(&format!("ply\nformat ascii 1.0\n{}end_header\n1 2 x3 4\n", V));
        assert_eq!(e.to_string(), "malformed number `x3` for property `z` of vertex 0");
        let e = err(&format!(
            "ply\nformat ascii 1.0\n{}end_header\n",
            V.replace("vertex 1", "vertex 99999999999")
        ));
        assert_eq!(e, LidarError::TooManyPoints { points: 99_999_999_999, limit: 2_000_000 });
        let e = err(&format!("ply\nformat ascii 1.0\n{}end_header\n", V.replace("vertex 1", "vertex -1")));
        assert_eq!(e.code(), "malformed_number");
        let e = err(&format!("ply\nformat ascii 1.0\n{V}property float x\nend_header\n"));
        assert!(e.to_string().contains("`x` appears twice"), "{e}");
        let e = err("ply\nformat ascii 1.0\nproperty float x\nend_header\n");
        assert!(e.to_string().contains("property before any element"), "{e}");
        let e = err("ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n");
        assert!(e.to_string().contains("list count type must be an integer"), "{e}");
        // A huge list-bearing element before the vertices: fails fast on the payload, no loop of 10^18.
        let e = err(&format!(
            "ply\nformat binary_little_endian 1.0\nelement junk 1000000000000000000\nproperty list uchar int a\n{V}end_header\n\x05"
        ));
        assert_eq!(e.code(), "truncated");
        let e = err(&format!(
            "ply\nformat ascii 1.0\nelement junk 1000000000000000000\nproperty list uchar int a\n{V}end_header\n1 2\n"
        ));
        assert_eq!(e.code(), "truncated");
    }
}
