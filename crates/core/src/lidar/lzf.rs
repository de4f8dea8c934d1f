//! LZF (liblzf) as used by PCL's `binary_compressed` PCD encoding.
//!
//! Stream format: a control byte `c`. `c < 32`: a literal run of `c + 1` bytes follows.
//! Otherwise a back-reference: length `c >> 5` (7 means "add the next byte"), offset
//! `((c & 31) << 8 | next byte) + 1` back from the end of the output; copy `length + 2` bytes.
//! The decompressor checks every read and write against its input and the declared size.

use std::fmt;

/// Largest output one input byte can produce (a 3-byte back-reference copies 264 bytes).
pub const MAX_EXPANSION: u64 = 88;

/// Why an LZF stream could not be decompressed; offsets are bytes into the input stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LzfError {
    /// The stream ends inside an instruction.
    TruncatedInstruction {
        /// Offset of the instruction's control byte.
        at: usize,
    },
    /// A back-reference points before the start of the output.
    BadBackReference {
        /// Offset of the instruction's control byte.
        at: usize,
        /// How far back it reaches, bytes.
        offset: usize,
        /// Bytes of output so far.
        produced: usize,
    },
    /// The stream produces more bytes than declared.
    Overflow {
        /// Offset of the instruction's control byte.
        at: usize,
        /// The declared output size, bytes.
        expected: usize,
    },
    /// The stream ends before producing the declared size.
    ShortOutput {
        /// Bytes produced.
        produced: usize,
        /// The declared output size, bytes.
        expected: usize,
    },
}

impl fmt::Display for LzfError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LzfError::TruncatedInstruction { at } => write!(f, "stream ends inside the instruction at byte {at}"),
            LzfError::BadBackReference { at, offset, produced } => write!(
                f,
                "back-reference at byte {at} reaches {offset} bytes back but only {produced} bytes were produced"
            ),
            LzfError::Overflow { at, expected } => {
                write!(f, "instruction at byte {at} writes past the declared {expected} bytes")
            }
            LzfError::ShortOutput { produced, expected } => {
                write!(f, "stream produced {produced} bytes, {expected} were declared")
            }
        }
    }
}

impl std::error::Error for LzfError {}

/// Decompresses `input`, which must produce exactly `expected` bytes. The caller bounds
/// `expected` (it is reserved up front).
pub fn decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, LzfError> {
    let mut out: Vec<u8> = Vec::with_capacity(expected);
    let mut ip = 0usize;
    while let Some(&ctrl) = input.get(ip) {
        let at = ip;
        ip += 1;
        let ctrl = ctrl as usize;
        if ctrl < 32 {
            let len = ctrl + 1;
            let lit = input.get(ip..ip + len).ok_or(LzfError::TruncatedInstruction { at })?;
            if out.len() + len > expected {
                return Err(LzfError::Overflow { at, expected });
            }
            out.extend_from_slice(lit);
            ip += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(ip).ok_or(LzfError::TruncatedInstruction { at })? as usize;
                ip += 1;
            }
            let low = *input.get(ip).ok_or(LzfError::TruncatedInstruction { at })? as usize;
            ip += 1;
            let offset = ((ctrl & 0x1f) << 8) + low + 1;
            len += 2;
            if offset > out.len() {
                return Err(LzfError::BadBackReference { at, offset, produced: out.len() });
            }
            if out.len() + len > expected {
                return Err(LzfError::Overflow { at, expected });
            }
            // The source may overlap what is being written (offset < len repeats a pattern):
            // copy in chunks of at most `offset` bytes, each lying wholly in existing output.
            let mut src = out.len() - offset;
            let mut left = len;
            while left > 0 {
                let n = left.min(offset);
                out.extend_from_within(src..src + n);
                src += n;
                left -= n;
            }
        }
    }
    if out.len() != expected {
        return Err(LzfError::ShortOutput { produced: out.len(), expected });
    }
    Ok(out)
}

/// Compresses `input` into an LZF stream that [`decompress`] (and liblzf) accept.
/// A simple greedy single-probe hash matcher: ratios close to liblzf's default.
pub fn compress(input: &[u8]) -> Vec<u8> {
    const HLOG: u32 = 14;
    const MAX_OFF: usize = 1 << 13;
    const MAX_REF: usize = 264;
    let mut table = vec![usize::MAX; 1 << HLOG];
    let mut out = Vec::with_capacity(input.len() + input.len() / 32 + 4);
    let mut lit_start = 0usize;
    let mut ip = 0usize;
    while let Some(w) = input.get(ip..ip + 3) {
        let key = u32::from(w[0]) << 16 | u32::from(w[1]) << 8 | u32::from(w[2]);
        let h = (key.wrapping_mul(2_654_435_761) >> (32 - HLOG)) as usize;
        let cand = std::mem::replace(&mut table[h], ip);
        if cand < ip && ip - cand <= MAX_OFF && input.get(cand..cand + 3) == Some(w) {
            let max_len = MAX_REF.min(input.len() - ip);
            let mut len = 3;
            while len < max_len && input.get(cand + len) == input.get(ip + len) {
                len += 1;
            }
            flush_literals(&mut out, &input[lit_start..ip]);
            let off = ip - cand - 1;
            let l = len - 2;
            if l < 7 {
                out.push(((l << 5) | (off >> 8)) as u8);
            } else {
                out.push(((7 << 5) | (off >> 8)) as u8);
                out.push((l - 7) as u8);
            }
            out.push((off & 0xff) as u8);
            ip += len;
            lit_start = ip;
        } else {
            ip += 1;
        }
    }
    flush_literals(&mut out, &input[lit_start..]);
    out
}

fn flush_literals(out: &mut Vec<u8>, lits: &[u8]) {
    for chunk in lits.chunks(32) {
        out.push((chunk.len() - 1) as u8);
        out.extend_from_slice(chunk);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_hand_made_stream() {
        // "abc", then copy 6 from 3 back (overlapping), then a long copy of 20 from 1 back.
        let stream = [2, b'a', b'b', b'c', (4 << 5), 2, (7 << 5), 11, 0];
        let out = decompress(&stream, 3 + 6 + 20).unwrap();
        assert_eq!(&out[..9], b"abcabcabc");
        assert!(out[9..].iter().all(|&b| b == b'c'));
    }

    #[test]
    fn errors_name_the_problem() {
        assert_eq!(decompress(&[5, 1, 2], 6), Err(LzfError::TruncatedInstruction { at: 0 }));
        assert_eq!(decompress(&[0, 1, 0x20], 3), Err(LzfError::TruncatedInstruction { at: 2 }));
        assert_eq!(
            decompress(&[0, 1, 0x20, 5], 4),
            Err(LzfError::BadBackReference { at: 2, offset: 6, produced: 1 })
        );
        assert_eq!(decompress(&[1, 1, 2], 1), Err(LzfError::Overflow { at: 0, expected: 1 }));
        assert_eq!(decompress(&[1, 1, 2], 3), Err(LzfError::ShortOutput { produced: 2, expected: 3 }));
        assert_eq!(decompress(&[], 0), Ok(vec![]));
    }

    #[test]
    fn round_trips_and_compresses() {
        let mut data = Vec::new();
        for i in 0..20_000u32 {
            data.extend_from_slice(&((i / 7) as f32).to_le_bytes());
        }
        data.extend((0..5000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
        let c = compress(&data);
        assert!(c.len() < data.len() / 2, "{} vs {}", c.len(), data.len());
        assert_eq!(decompress(&c, data.len()).unwrap(), data);
        for n in 0..40 {
            let d = &data[..n];
            assert_eq!(decompress(&compress(d), n).unwrap(), d);
        }
        let zeros = vec![0u8; 100_000];
        let c = compress(&zeros);
        assert!((c.len() as u64) * MAX_EXPANSION >= zeros.len() as u64);
        assert_eq!(decompress(&c, zeros.len()).unwrap(), zeros);
    }
}
