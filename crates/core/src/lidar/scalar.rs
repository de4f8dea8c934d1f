//! Numeric field types shared by the PCD and PLY readers, with bounds-checked little-endian
//! reads and the label conversion rules.

use super::LidarError;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }

    /// PCD `TYPE` letter + `SIZE`.
    pub(crate) fn from_pcd(ty: &str, size: u64) -> Option<Self> {
        Some(match (ty, size) {
            ("F", 4) => Scalar::F32,
            ("F", 8) => Scalar::F64,
            ("U", 1) => Scalar::U8,
            ("U", 2) => Scalar::U16,
            ("U", 4) => Scalar::U32,
            ("U", 8) => Scalar::U64,
            ("I", 1) => Scalar::I8,
            ("I", 2) => Scalar::I16,
            ("I", 4) => Scalar::I32,
            ("I", 8) => Scalar::I64,
            _ => return None,
        })
    }

    /// PLY property type names (both the classic and the sized spellings).
    pub(crate) fn from_ply(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "int64" => Scalar::I64,
            "uint64" => Scalar::U64,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    pub(crate) fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }

    /// A coordinate value as f32 (F8 beyond the f32 range becomes ±inf and is skipped later).
    #[inline]
    pub(crate) fn read_f32(self, b: &[u8], off: usize) -> Option<f32> {
        Some(match self {
            Scalar::F32 => f32::from_le_bytes(arr(b, off)?),
            Scalar::F64 => f64::from_le_bytes(arr(b, off)?) as f32,
            Scalar::U8 => *b.get(off)? as f32,
            Scalar::I8 => *b.get(off)? as i8 as f32,
            Scalar::U16 => u16::from_le_bytes(arr(b, off)?) as f32,
            Scalar::I16 => i16::from_le_bytes(arr(b, off)?) as f32,
            Scalar::U32 => u32::from_le_bytes(arr(b, off)?) as f32,
            Scalar::I32 => i32::from_le_bytes(arr(b, off)?) as f32,
            Scalar::U64 => u64::from_le_bytes(arr(b, off)?) as f32,
            Scalar::I64 => i64::from_le_bytes(arr(b, off)?) as f32,
        })
    }

    /// A raw label value; `Some(Err(value))` when the value is not a valid label.
    #[inline]
    pub(crate) fn read_label(self, b: &[u8], off: usize) -> Option<Result<u32, String>> {
        Some(match self {
            Scalar::U32 => Ok(u32::from_le_bytes(arr(b, off)?)),
            Scalar::I32 => Ok(i32::from_le_bytes(arr(b, off)?) as u32),
            Scalar::U8 => Ok(*b.get(off)? as u32),
            Scalar::I8 => label_from_i64(*b.get(off)? as i8 as i64),
            Scalar::U16 => Ok(u16::from_le_bytes(arr(b, off)?) as u32),
            Scalar::I16 => label_from_i64(i16::from_le_bytes(arr(b, off)?) as i64),
            Scalar::U64 => label_from_u64(u64::from_le_bytes(arr(b, off)?)),
            Scalar::I64 => label_from_i64(i64::from_le_bytes(arr(b, off)?)),
            Scalar::F32 => label_from_f64(f32::from_le_bytes(arr(b, off)?) as f64),
            Scalar::F64 => label_from_f64(f64::from_le_bytes(arr(b, off)?)),
        })
    }

    /// An integer value (list lengths); `None` for float types or out-of-range reads.
    #[inline]
    pub(crate) fn read_int(self, b: &[u8], off: usize) -> Option<i128> {
        Some(match self {
            Scalar::U8 => (*b.get(off)?).into(),
            Scalar::I8 => (*b.get(off)? as i8).into(),
            Scalar::U16 => u16::from_le_bytes(arr(b, off)?).into(),
            Scalar::I16 => i16::from_le_bytes(arr(b, off)?).into(),
            Scalar::U32 => u32::from_le_bytes(arr(b, off)?).into(),
            Scalar::I32 => i32::from_le_bytes(arr(b, off)?).into(),
            Scalar::U64 => u64::from_le_bytes(arr(b, off)?).into(),
            Scalar::I64 => i64::from_le_bytes(arr(b, off)?).into(),
            Scalar::F32 | Scalar::F64 => return None,
        })
    }

    /// Parses an ascii coordinate token of this type.
    pub(crate) fn parse_f32(self, tok: &str) -> Option<f32> {
        if self.is_float() {
            if matches!(self, Scalar::F32) {
                tok.parse::<f32>().ok()
            } else {
                tok.parse::<f64>().ok().map(|v| v as f32)
            }
        } else {
            self.parse_int(tok).map(|v| v as f32)
        }
    }

    /// Parses an ascii label token of this type.
    pub(crate) fn parse_label(self, tok: &str) -> Option<Result<u32, String>> {
        if self.is_float() {
            tok.parse::<f64>().ok().map(label_from_f64)
        } else {
            self.parse_int(tok).map(
                |v| {
                    if v < 0 {
                        label_from_i64(v as i64)
                    } else {
                        label_from_u64(v as u64)
                    }
                },
            )
        }
    }

    /// An integer token, range-checked against this type.
    fn parse_int(self, tok: &str) -> Option<i128> {
        let v: i128 = tok.strip_prefix('+').unwrap_or(tok).parse().ok()?;
        let (lo, hi): (i128, i128) = match self {
            Scalar::I8 => (i8::MIN.into(), i8::MAX.into()),
            Scalar::U8 => (0, u8::MAX.into()),
            Scalar::I16 => (i16::MIN.into(), i16::MAX.into()),
            Scalar::U16 => (0, u16::MAX.into()),
            Scalar::I32 => (i32::MIN.into(), i32::MAX.into()),
            Scalar::U32 => (0, u32::MAX.into()),
            Scalar::I64 => (i64::MIN.into(), i64::MAX.into()),
            Scalar::U64 => (0, u64::MAX.into()),
            Scalar::F32 | Scalar::F64 => return None,
        };
        (lo..=hi).contains(&v).then_some(v)
    }
}

#[inline]
fn arr<const N: usize>(b: &[u8], off: usize) -> Option<[u8; N]> {
    b.get(off..off.checked_add(N)?)?.try_into().ok()
}

/// Negative labels within the i32 range keep their two's-complement bits (what a C reader
/// would store in a uint32); anything else must fit u32.
fn label_from_i64(v: i64) -> Result<u32, String> {
    if v >= 0 {
        u32::try_from(v).map_err(|_| v.to_string())
    } else {
        i32::try_from(v).map(|v| v as u32).map_err(|_| v.to_string())
    }
}

fn label_from_u64(v: u64) -> Result<u32, String> {
    u32::try_from(v).map_err(|_| v.to_string())
}

/// Float labels (some tools store them so) must be whole numbers in the u32 range.
fn label_from_f64(v: f64) -> Result<u32, String> {
    if v.is_finite() && v >= 0.0 && v <= u32::MAX as f64 && v.fract() == 0.0 {
        Ok(v as u32)
    } else {
        Err(v.to_string())
    }
}

/// The error for a label value that is not a valid label.
pub(crate) fn bad_label(field: &str, point: usize, value: String) -> LidarError {
    LidarError::MalformedNumber {
        what: format!(
            "label field `{field}` of point {point} (labels must be whole numbers in 0..=4294967295)"
        ),
        token: value,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_rules() {
        assert_eq!(label_from_i64(-1), Ok(u32::MAX));
        assert!(label_from_i64(i64::MIN).is_err());
        assert!(label_from_u64(1 << 40).is_err());
        assert_eq!(label_from_f64(40.0), Ok(40));
        assert!(label_from_f64(3.5).is_err());
        assert!(label_from_f64(-1.0).is_err());
        assert!(label_from_f64(f64::NAN).is_err());
    }

    #[test]
    fn reads_are_bounds_checked() {
        let b = [0u8, 0, 128, 63];
        assert_eq!(Scalar::F32.read_f32(&b, 0), Some(1.0));
        assert_eq!(Scalar::F32.read_f32(&b, 1), None);
        assert_eq!(Scalar::F64.read_f32(&b, 0), None);
        assert_eq!(Scalar::U8.read_label(&b, 3), Some(Ok(63)));
        assert_eq!(Scalar::U8.read_label(&b, usize::MAX), None);
        assert_eq!(Scalar::U8.parse_label("256"), None);
        assert_eq!(Scalar::I8.parse_label("-1"), Some(Ok(u32::MAX)));
        assert_eq!(Scalar::U16.parse_f32("+12"), Some(12.0));
        assert_eq!(Scalar::F32.parse_f32("nan").map(f32::is_nan), Some(true));
    }
}
