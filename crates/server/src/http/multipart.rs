//! `multipart/form-data` (RFC 7578, RFC 2046 §5.1) over a body's frames as they arrived, without
//! copying the parts' contents: each part is a list of `Bytes` slices of those frames.
//!
//! Written here instead of reading through `multer` (axum's `Multipart`), which appends every
//! byte of the body to its own buffer before it hands out a part: a KITTI upload is ≈ 2 MB per
//! query, and that copy, the buffer's growth and its page faults were ≈ 7 % of a cloud query's
//! server CPU. Map imports (`POST /v1/maps`) stream to disk and keep `multer`. The tests hold
//! this parser to `multer`'s reading of the same bodies, cut into frames in every way.

use bytes::Bytes;
use memchr::memmem::Finder;

/// Frames under this size are gathered into one buffer as they arrive (each of their bytes
/// copied once), so a body trickled in tiny frames costs a bounded number of `Bytes`.
pub const SMALL_FRAME: usize = 4096;

/// The longest block of headers a part may have.
const MAX_HEADER_BYTES: usize = 8 * 1024;
/// The most headers a part may have.
const MAX_HEADERS: usize = 32;
/// The most transport padding (spaces and tabs) after a boundary.
const MAX_PADDING: usize = 64;

/// Why a body was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MultipartError {
    #[error("{0}")]
    Malformed(String),
    #[error("more than {0} parts")]
    TooManyParts(usize),
}

fn malformed(what: impl Into<String>) -> MultipartError {
    MultipartError::Malformed(what.into())
}

/// One part: its name and file name from `Content-Disposition` (an empty name when it has
/// none) and its content as slices of the body's frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawPart {
    pub name: String,
    pub file_name: Option<String>,
    pub chunks: Vec<Bytes>,
}

/// The boundary of a `multipart/form-data` content type (RFC 2046: 1 to 70 characters).
pub fn boundary(content_type: &str) -> Result<String, MultipartError> {
    let mime: mime::Mime = content_type.parse().map_err(|_| malformed("the content type does not parse"))?;
    let b = mime.get_param(mime::BOUNDARY).ok_or_else(|| malformed("the content type has no boundary"))?;
    let b = b.as_str();
    if b.is_empty() || b.len() > 70 {
        return Err(malformed("the boundary must be 1 to 70 characters"));
    }
    Ok(b.to_string())
}

/// A body's frames, in order, addressed as one byte string.
#[derive(Default)]
pub struct Frames {
    chunks: Vec<Bytes>,
    /// Offset of each chunk's first byte in the body.
    starts: Vec<usize>,
    len: usize,
    small: bytes::BytesMut,
}

impl Frames {
    /// Appends the next frame of the body.
    pub fn push(&mut self, frame: Bytes) {
        if frame.len() >= SMALL_FRAME {
            self.flush_small();
            self.push_chunk(frame);
            return;
        }
        self.small.extend_from_slice(&frame);
        if self.small.len() >= SMALL_FRAME {
            self.flush_small();
        }
    }

    /// Bytes pushed so far.
    pub fn bytes_pushed(&self) -> usize {
        self.len + self.small.len()
    }

    fn flush_small(&mut self) {
        if !self.small.is_empty() {
            let chunk = self.small.split().freeze();
            self.push_chunk(chunk);
        }
    }

    fn push_chunk(&mut self, chunk: Bytes) {
        if !chunk.is_empty() {
            self.starts.push(self.len);
            self.len += chunk.len();
            self.chunks.push(chunk);
        }
    }

    /// The chunk holding byte `pos` (`pos < len`).
    fn chunk_at(&self, pos: usize) -> usize {
        self.starts.partition_point(|&s| s <= pos) - 1
    }

    /// Bytes `from..to` as slices of the chunks (no copy).
    fn slices(&self, from: usize, to: usize) -> Vec<Bytes> {
        let mut out = Vec::new();
        if from >= to {
            return out;
        }
        let mut c = self.chunk_at(from);
        while c < self.chunks.len() && self.starts[c] < to {
            let start = self.starts[c];
            let lo = from.saturating_sub(start);
            let hi = (to - start).min(self.chunks[c].len());
            out.push(self.chunks[c].slice(lo..hi));
            c += 1;
        }
        out
    }

    /// Bytes `from..to` copied into one buffer (for headers and across-chunk searches: short).
    fn copy(&self, from: usize, to: usize) -> Vec<u8> {
        self.slices(from, to.min(self.len)).concat()
    }

    fn starts_with_at(&self, pos: usize, pattern: &[u8]) -> bool {
        pos + pattern.len() <= self.len && self.copy(pos, pos + pattern.len()) == pattern
    }

    /// The first occurrence of `finder`'s needle at or after `from`, across chunk boundaries.
    fn find(&self, finder: &Finder<'_>, from: usize) -> Option<usize> {
        let n = finder.needle().len();
        if from >= self.len {
            return None;
        }
        let mut c = self.chunk_at(from);
        let mut local = from - self.starts[c];
        loop {
            let chunk = &self.chunks[c];
            if let Some(i) = finder.find(&chunk[local..]) {
                return Some(self.starts[c] + local + i);
            }
            let end = self.starts[c] + chunk.len();
            if end >= self.len {
                return None;
            }
            // A match that starts in this chunk and ends in a later one lies within n − 1
            // bytes either side of the junction (one found there starts before it).
            let lo = from.max(end.saturating_sub(n - 1));
            if let Some(i) = finder.find(&self.copy(lo, end + n - 1)) {
                return Some(lo + i);
            }
            c += 1;
            local = 0;
        }
    }

    /// Reads the parts of a body with this boundary, refusing the part after `max_parts`.
    pub fn parts(mut self, boundary: &str, max_parts: usize) -> Result<Vec<RawPart>, MultipartError> {
        self.flush_small();
        let dash_boundary = format!("--{boundary}");
        let delimiter = format!("\r\n{dash_boundary}");
        let next_delimiter = Finder::new(delimiter.as_bytes());
        let header_end = Finder::new(b"\r\n\r\n");
        // The first boundary opens the body, or follows a preamble (RFC 2046) and its CRLF.
        let mut pos = if self.starts_with_at(0, dash_boundary.as_bytes()) {
            dash_boundary.len()
        } else {
            let at = self.find(&next_delimiter, 0).ok_or_else(|| malformed("no boundary in the body"))?;
            at + delimiter.len()
        };
        let mut parts = Vec::new();
        loop {
            if self.starts_with_at(pos, b"--") {
                return Ok(parts); // the close delimiter; an epilogue is ignored
            }
            // Transport padding (linear white space, at most MAX_PADDING bytes), then the CRLF
            // that ends the boundary line.
            let padding = self.copy(pos, pos + MAX_PADDING + 1);
            let padded = padding.iter().take_while(|&&b| b == b' ' || b == b'\t').count();
            if padded > MAX_PADDING {
                return Err(malformed("a boundary line is not followed by CRLF"));
            }
            pos += padded;
            if !self.starts_with_at(pos, b"\r\n") {
                return Err(if pos >= self.len {
                    malformed("the body ends before its closing boundary")
                } else {
                    malformed("a boundary line is not followed by CRLF")
                });
            }
            pos += 2;
            if parts.len() == max_parts {
                return Err(MultipartError::TooManyParts(max_parts));
            }
            let (headers, content_start) = if self.starts_with_at(pos, b"\r\n") {
                (Vec::new(), pos + 2)
            } else {
                // Searched within the limit only: a part without a blank line costs 8 KiB.
                let window = self.copy(pos, pos + MAX_HEADER_BYTES + 4);
                let end = header_end
                    .find(&window)
                    .ok_or_else(|| malformed("a part's headers do not end within 8 KiB"))?;
                (window[..end + 4].to_vec(), pos + end + 4)
            };
            let (name, file_name) = disposition(&headers)?;
            let content_end = self
                .find(&next_delimiter, content_start.min(self.len))
                .ok_or_else(|| malformed("the body ends inside a part (no closing boundary)"))?;
            parts.push(RawPart { name, file_name, chunks: self.slices(content_start, content_end) });
            pos = content_end + delimiter.len();
        }
    }
}

/// `name` and `filename` of a part's `Content-Disposition` header, if it has one.
fn disposition(block: &[u8]) -> Result<(String, Option<String>), MultipartError> {
    if block.is_empty() {
        return Ok((String::new(), None));
    }
    let mut headers = [httparse::EMPTY_HEADER; MAX_HEADERS];
    let parsed = match httparse::parse_headers(block, &mut headers) {
        Ok(httparse::Status::Complete((_, h))) => h,
        Ok(httparse::Status::Partial) => return Err(malformed("a part's headers are incomplete")),
        Err(httparse::Error::TooManyHeaders) => {
            return Err(malformed(format!("a part has more than {MAX_HEADERS} headers")))
        }
        Err(e) => return Err(malformed(format!("a part's headers do not parse: {e}"))),
    };
    let Some(value) = parsed.iter().find(|h| h.name.eq_ignore_ascii_case("content-disposition")) else {
        return Ok((String::new(), None));
    };
    let value = String::from_utf8_lossy(value.value);
    let (mut name, mut file_name) = (None, None);
    for (key, v) in parameters(&value) {
        if key.eq_ignore_ascii_case("name") && name.is_none() {
            name = Some(v);
        } else if key.eq_ignore_ascii_case("filename") && file_name.is_none() {
            file_name = Some(v);
        }
    }
    Ok((name.unwrap_or_default(), file_name))
}

/// The `key=value` parameters after a header value's first `;`, values unquoted (a quoted
/// string's `\x` is `x`).
fn parameters(value: &str) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let Some((_, mut rest)) = value.split_once(';') else { return out };
    loop {
        rest = rest.trim_start_matches([' ', '\t', ';']);
        let Some(eq) = rest.find(['=', ';']) else { return out };
        if rest.as_bytes()[eq] == b';' {
            rest = &rest[eq..]; // a parameter without a value
            continue;
        }
        let key = rest[..eq].trim().to_string();
        rest = rest[eq + 1..].trim_start();
        let mut v = String::new();
        if let Some(quoted) = rest.strip_prefix('"') {
            let mut chars = quoted.char_indices();
            let mut end = quoted.len();
            while let Some((i, ch)) = chars.next() {
                match ch {
                    '\\' => {
                        if let Some((_, escaped)) = chars.next() {
                            v.push(escaped);
                        }
                    }
                    '"' => {
                        end = i + 1;
                        break;
                    }
                    _ => v.push(ch),
                }
            }
            rest = &quoted[end.min(quoted.len())..];
        } else {
            let end = rest.find(';').unwrap_or(rest.len());
            v = rest[..end].trim().to_string();
            rest = &rest[end..];
        }
        out.push((key, v));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn xorshift(s: &mut u64) -> u64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        *s
    }

    /// `body` cut into frames at `cuts`.
    fn frames(body: &[u8], cuts: &[usize]) -> Frames {
        let mut f = Frames::default();
        let mut from = 0;
        for &c in cuts.iter().chain(std::iter::once(&body.len())) {
            let c = c.clamp(from, body.len());
            f.push(Bytes::copy_from_slice(&body[from..c]));
            from = c;
        }
        f
    }

    /// A part as the tests compare them: name, file name, content.
    type Read = (String, Option<String>, Vec<u8>);

    /// multer's reading of the same body (the parser axum's `Multipart` uses): the oracle.
    fn multer_parts(body: &[u8], boundary: &str) -> Result<Vec<Read>, String> {
        let body = Bytes::copy_from_slice(body);
        let stream = futures_util::stream::once(async move { Ok::<_, std::convert::Infallible>(body) });
        let mut mp = multer::Multipart::new(stream, boundary);
        tokio::runtime::Builder::new_current_thread().build().unwrap().block_on(async {
            let mut out = Vec::new();
            while let Some(field) = mp.next_field().await.map_err(|e| e.to_string())? {
                let (name, file) =
                    (field.name().unwrap_or("").to_string(), field.file_name().map(str::to_string));
                out.push((name, file, field.bytes().await.map_err(|e| e.to_string())?.to_vec()));
            }
            Ok(out)
        })
    }

    fn ours(f: Frames, boundary: &str) -> Result<Vec<Read>, MultipartError> {
        Ok(f.parts(boundary, 1000)?.into_iter().map(|p| (p.name, p.file_name, p.chunks.concat())).collect())
    }

    /// A body as reqwest, curl and browsers write it, with contents that nearly hold the
    /// delimiter (CR, LF, dashes, the boundary without its CRLF, a partial delimiter at the end).
    fn random_body(s: &mut u64, boundary: &str) -> Vec<u8> {
        let mut body = Vec::new();
        let nparts = xorshift(s) % 5;
        for i in 0..nparts {
            body.extend_from_slice(format!("--{boundary}\r\n").as_bytes());
            match xorshift(s) % 3 {
                0 => body.extend_from_slice(
                    format!("Content-Disposition: form-data; name=\"p{i}\"\r\n").as_bytes(),
                ),
                1 => body.extend_from_slice(
                    format!(
                        "content-disposition: form-data; name=\"cloud{i}\"; filename=\"scan {i}.bin\"\r\n\
                         Content-Type: application/octet-stream\r\n"
                    )
                    .as_bytes(),
                ),
                _ => body
                    .extend_from_slice(format!("Content-Disposition: form-data; name=p{i}\r\n").as_bytes()),
            }
            body.extend_from_slice(b"\r\n");
            let len = [0, 1, 5, 100, 5_000, 70_000][(xorshift(s) % 6) as usize];
            let pieces = [
                b"\r".to_vec(),
                b"\n".to_vec(),
                b"\r\n".to_vec(),
                b"--".to_vec(),
                boundary.as_bytes().to_vec(),
                format!("\r\n--{}", &boundary[..boundary.len() - 1]).into_bytes(),
            ];
            let mut content = Vec::new();
            while content.len() < len {
                if xorshift(s) % 50 == 0 {
                    content.extend_from_slice(&pieces[(xorshift(s) % 6) as usize]);
                } else {
                    content.push((xorshift(s) % 256) as u8);
                }
            }
            // Never the delimiter itself (that would end the part there for any parser).
            let delimiter = format!("\r\n--{boundary}");
            while let Some(at) = memchr::memmem::find(&content, delimiter.as_bytes()) {
                content[at + 2] = b'x';
            }
            body.extend_from_slice(&content);
            body.extend_from_slice(b"\r\n");
        }
        body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
        body
    }

    #[test]
    fn parts_equal_multers_however_the_body_is_cut() {
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        for round in 0..60 {
            let boundary =
                ["B", "------------------------a1b2c3d4e5f6", "x-boundary.with+odd=chars"][round % 3];
            let body = random_body(&mut s, boundary);
            let expected = multer_parts(&body, boundary).expect("multer reads the body");
            let n = body.len();
            let mut plans: Vec<Vec<usize>> =
                vec![vec![], (1..n).collect::<Vec<_>>().into_iter().step_by(3).collect()];
            let mut random: Vec<usize> =
                (0..20).map(|_| (xorshift(&mut s) % (n as u64 + 1)) as usize).collect();
            random.sort_unstable();
            plans.push(random);
            plans.push((1..n / 4_096 + 1).map(|k| k * 4_096 - 1).collect());
            // A frame boundary inside every delimiter and header end, after its first byte, in
            // its middle and before its last, and a two-byte frame inside it (the match then
            // spans three chunks): the searches across chunks.
            for needle in [format!("\r\n--{boundary}"), "\r\n\r\n".to_string()] {
                let k = needle.len();
                for at in memchr::memmem::find_iter(&body, needle.as_bytes()) {
                    for cut in [1, k / 2, k - 1] {
                        plans.push(vec![at + cut]);
                    }
                    plans.push(vec![at + 1, at + 3]);
                }
            }
            for cuts in plans {
                let got = ours(frames(&body, &cuts), boundary).unwrap();
                assert_eq!(got, expected, "round {round}, {} cuts", cuts.len());
            }
        }
    }

    #[test]
    fn a_part_is_slices_of_the_frames_it_came_in() {
        let content = vec![7u8; 100_000];
        let head =
            b"--B\r\ncontent-disposition: form-data; name=\"cloud\"; filename=\"a.bin\"\r\n\r\n".to_vec();
        let mut f = Frames::default();
        f.push(Bytes::from(head));
        let frame = Bytes::from(content.clone());
        f.push(frame.clone());
        f.push(Bytes::from_static(b"\r\n--B--\r\n"));
        let parts = f.parts("B", 10).unwrap();
        assert_eq!(parts.len(), 1);
        assert_eq!((parts[0].name.as_str(), parts[0].file_name.as_deref()), ("cloud", Some("a.bin")));
        assert_eq!(parts[0].chunks.len(), 1);
        assert_eq!(parts[0].chunks[0].as_ptr(), frame.as_ptr(), "the frame itself, not a copy");
        assert_eq!(parts[0].chunks.concat(), content);
    }

    #[test]
    fn tiny_frames_are_gathered() {
        let body = random_body(&mut 99, "B");
        let mut f = Frames::default();
        for b in &body {
            f.push(Bytes::copy_from_slice(std::slice::from_ref(b)));
        }
        f.flush_small();
        assert!(f.chunks.len() <= body.len() / SMALL_FRAME + 1, "{} chunks", f.chunks.len());
        assert_eq!(f.chunks.concat(), body);
    }

    #[test]
    fn preambles_padding_and_missing_headers_are_read() {
        let body = b"preamble text\r\n--B  \t\r\n\r\nno headers\r\n--B\r\nX-Other: 1\r\n\r\nno disposition\r\n--B--epilogue";
        let parts = ours(frames(body, &[3, 20]), "B").unwrap();
        assert_eq!(
            parts,
            vec![
                (String::new(), None, b"no headers".to_vec()),
                (String::new(), None, b"no disposition".to_vec())
            ]
        );
        let escaped = b"--B\r\nContent-Disposition: form-data; filename=\"a \\\"q\\\".bin\"; name=\"c;d\"\r\n\r\nx\r\n--B--\r\n";
        assert_eq!(
            ours(frames(escaped, &[]), "B").unwrap(),
            vec![("c;d".into(), Some("a \"q\".bin".into()), b"x".to_vec())]
        );
        assert_eq!(ours(frames(b"--B--\r\n", &[]), "B").unwrap(), vec![]);
        let odd =
            b"--B\r\nContent-Disposition: form-data; flag; NAME=plain ;filename=\"f\"\r\n\r\ny\r\n--B--";
        assert_eq!(
            ours(frames(odd, &[]), "B").unwrap(),
            vec![("plain".into(), Some("f".into()), b"y".to_vec())]
        );
    }

    #[test]
    fn malformed_bodies_are_refused() {
        let headers = "--B\r\ncontent-disposition: form-data; name=\"a\"\r\n\r\n";
        for (body, what) in [
            (String::new(), "no boundary"),
            ("just text".to_string(), "no boundary"),
            (format!("{headers}content"), "ends inside a part"),
            (format!("{headers}content\r\n--B"), "ends before its closing boundary"),
            (format!("{headers}x\r\n--Bjunk\r\n"), "not followed by CRLF"),
            ("--B\r\ncontent-disposition: form-data".to_string(), "do not end within 8 KiB"),
            (format!("--B\r\nX: {}\r\n\r\nx\r\n--B--", "v".repeat(9_000)), "do not end within 8 KiB"),
            ("--B\r\nbad header line\r\n\r\nx\r\n--B--".to_string(), "do not parse"),
            (format!("--B\r\n{}\r\nx\r\n--B--", "a: b\r\n".repeat(40)), "more than 32 headers"),
            (format!("--B{}\r\n\r\nx\r\n--B--", " ".repeat(65)), "not followed by CRLF"),
        ] {
            let e = ours(frames(body.as_bytes(), &[1]), "B").unwrap_err();
            assert!(e.to_string().contains(what), "{body:?}: {e}");
        }
        let padded = format!("--B{}\r\n\r\nx\r\n--B--", " \t".repeat(32));
        assert_eq!(ours(frames(padded.as_bytes(), &[5]), "B").unwrap().len(), 1);
        let many = format!("{}--B--", "--B\r\n\r\nx\r\n".repeat(5));
        assert_eq!(frames(many.as_bytes(), &[]).parts("B", 5).map(|p| p.len()), Ok(5));
        assert_eq!(frames(many.as_bytes(), &[]).parts("B", 4).unwrap_err(), MultipartError::TooManyParts(4));
    }

    #[test]
    fn boundaries_come_from_the_content_type() {
        assert_eq!(boundary("multipart/form-data; boundary=abc").unwrap(), "abc");
        assert_eq!(boundary("Multipart/Form-Data; charset=utf-8; boundary=\"a b:c\"").unwrap(), "a b:c");
        for bad in ["multipart/form-data", "multipart/form-data; boundary=\"\"", "not a type", ""] {
            assert!(boundary(bad).is_err(), "{bad}");
        }
        assert!(boundary(&format!("multipart/form-data; boundary={}", "b".repeat(71))).is_err());
    }
}
