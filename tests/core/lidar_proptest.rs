//! Property tests for the point-cloud parsers: no input makes them panic, and generated clouds
//! of many layouts round-trip through writers.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use l2rsi::lidar::{
    parse_kitti, parse_pcd, parse_ply, write_kitti, write_pcd, write_ply, ParseOptions, PcdEncoding,
    PlyEncoding, PointCloud,
};
use proptest::prelude::*;

fn opts() -> ParseOptions {
    ParseOptions { max_points: 100_000, max_decompressed_bytes: 8 << 20, ..ParseOptions::default() }
}

// ---------------------------------------------------------------------------------------------
// Field types and values shared by the PCD and PLY generators.

#[derive(Debug, Clone, Copy, PartialEq)]
enum Ty {
    F4,
    F8,
    U1,
    U2,
    U4,
    U8,
    I1,
    I2,
    I4,
    I8,
}

const ALL: [Ty; 10] = [Ty::F4, Ty::F8, Ty::U1, Ty::U2, Ty::U4, Ty::U8, Ty::I1, Ty::I2, Ty::I4, Ty::I8];
/// Types whose values convert exactly to f32 coordinates (I4 and wider may not).
const COORD: [Ty; 5] = [Ty::F4, Ty::F8, Ty::I1, Ty::I2, Ty::U2];
const LABEL: [Ty; 9] = [Ty::F4, Ty::F8, Ty::U1, Ty::U2, Ty::U4, Ty::U8, Ty::I1, Ty::I2, Ty::I4];

impl Ty {
    fn size(self) -> usize {
        match self {
            Ty::U1 | Ty::I1 => 1,
            Ty::U2 | Ty::I2 => 2,
            Ty::F4 | Ty::U4 | Ty::I4 => 4,
            Ty::F8 | Ty::U8 | Ty::I8 => 8,
        }
    }
    fn pcd_letter(self) -> char {
        match self {
            Ty::F4 | Ty::F8 => 'F',
            Ty::U1 | Ty::U2 | Ty::U4 | Ty::U8 => 'U',
            _ => 'I',
        }
    }
    fn ply_name(self) -> &'static str {
        match self {
            Ty::F4 => "float",
            Ty::F8 => "double",
            Ty::U1 => "uchar",
            Ty::U2 => "ushort",
            Ty::U4 => "uint",
            Ty::U8 => "uint64",
            Ty::I1 => "char",
            Ty::I2 => "short",
            Ty::I4 => "int32",
            Ty::I8 => "int64",
        }
    }
}

/// One value: its little-endian bytes and its ascii text.
#[derive(Debug, Clone)]
struct Val {
    bytes: Vec<u8>,
    text: String,
}

fn int_val(v: i128, size: usize) -> Val {
    Val { bytes: v.to_le_bytes()[..size].to_vec(), text: v.to_string() }
}

/// A value of type `ty` derived from `seed`; with it, what it reads back as.
fn coord_val(ty: Ty, seed: u64) -> (Val, f32) {
    match ty {
        Ty::F4 | Ty::F8 => {
            // Any f32 bit pattern: NaN and ±inf included (they must be skipped and counted).
            let v = f32::from_bits(seed as u32);
            let v = if seed % 7 == 0 { (seed % 20_000) as f32 / 64.0 - 150.0 } else { v };
            let val = if ty == Ty::F4 {
                Val { bytes: v.to_le_bytes().to_vec(), text: v.to_string() }
            } else {
                Val { bytes: f64::from(v).to_le_bytes().to_vec(), text: f64::from(v).to_string() }
            };
            (val, v)
        }
        Ty::I1 => (int_val((seed as i8).into(), 1), seed as i8 as f32),
        Ty::I2 => (int_val((seed as i16).into(), 2), seed as i16 as f32),
        Ty::U2 => (int_val((seed as u16).into(), 2), seed as u16 as f32),
        _ => unreachable!("not a coordinate type in these tests"),
    }
}

fn label_val(ty: Ty, seed: u64) -> (Val, u32) {
    match ty {
        Ty::F4 => {
            let v = (seed % (1 << 24)) as f32;
            (Val { bytes: v.to_le_bytes().to_vec(), text: v.to_string() }, v as u32)
        }
        Ty::F8 => {
            let v = f64::from(seed as u32);
            (Val { bytes: v.to_le_bytes().to_vec(), text: v.to_string() }, seed as u32)
        }
        Ty::U1 => (int_val((seed as u8).into(), 1), seed as u8 as u32),
        Ty::U2 => (int_val((seed as u16).into(), 2), seed as u16 as u32),
        Ty::U4 => (int_val((seed as u32).into(), 4), seed as u32),
        Ty::U8 => (int_val((seed as u32).into(), 8), seed as u32),
        Ty::I1 => (int_val((seed as i8).into(), 1), seed as i8 as i32 as u32),
        Ty::I2 => (int_val((seed as i16).into(), 2), seed as i16 as i32 as u32),
        Ty::I4 => (int_val((seed as i32).into(), 4), seed as i32 as u32),
        Ty::I8 => unreachable!(),
    }
}

fn any_val(ty: Ty, seed: u64) -> Val {
    match ty {
        Ty::F4 => coord_val(Ty::F4, seed).0,
        Ty::F8 => coord_val(Ty::F8, seed).0,
        Ty::U1 => int_val((seed as u8).into(), 1),
        Ty::U2 => int_val((seed as u16).into(), 2),
        Ty::U4 => int_val((seed as u32).into(), 4),
        Ty::U8 => int_val(seed.into(), 8),
        Ty::I1 => int_val((seed as i8).into(), 1),
        Ty::I2 => int_val((seed as i16).into(), 2),
        Ty::I4 => int_val((seed as i32).into(), 4),
        Ty::I8 => int_val((seed as i64).into(), 8),
    }
}

#[derive(Debug, Clone)]
enum Role {
    X,
    Y,
    Z,
    Label,
    Extra,
}

#[derive(Debug, Clone)]
struct FieldSpec {
    name: String,
    ty: Ty,
    count: usize,
    role: Role,
}

/// A shuffled layout: x, y, z, the label (name `label_name`) and 0–4 extra fields.
fn layout(label_name: &'static str) -> impl Strategy<Value = Vec<FieldSpec>> {
    let extras = prop::collection::vec(
        (
            prop::sample::select(vec!["intensity", "rgb", "ring", "t", "_", "normal_x", "fpfh"]),
            prop::sample::select(ALL.to_vec()),
            1usize..4,
        ),
        0..5,
    );
    (
        prop::sample::select(COORD.to_vec()),
        prop::sample::select(COORD.to_vec()),
        prop::sample::select(COORD.to_vec()),
        prop::sample::select(LABEL.to_vec()),
        extras,
    )
        .prop_flat_map(move |(tx, ty, tz, tl, extras)| {
            let mut v = vec![
                FieldSpec { name: "x".into(), ty: tx, count: 1, role: Role::X },
                FieldSpec { name: "y".into(), ty, count: 1, role: Role::Y },
                FieldSpec { name: "z".into(), ty: tz, count: 1, role: Role::Z },
                FieldSpec { name: label_name.into(), ty: tl, count: 1, role: Role::Label },
            ];
            for (i, (name, t, count)) in extras.into_iter().enumerate() {
                let name = if name == "_" { "_".to_string() } else { format!("{name}{i}") };
                v.push(FieldSpec { name, ty: t, count, role: Role::Extra });
            }
            Just(v).prop_shuffle()
        })
}

/// Values of every field of every point, and the cloud a reader should return.
fn values(fields: &[FieldSpec], seeds: &[Vec<u64>]) -> (Vec<Vec<Vec<Val>>>, PointCloud, usize) {
    let mut all = Vec::new();
    let mut expect = PointCloud::default();
    let mut non_finite = 0;
    for ps in seeds {
        let mut s = ps.iter().copied().cycle();
        let mut p = [0f32; 3];
        let mut lab = 0;
        let mut point = Vec::new();
        for (fi, f) in fields.iter().enumerate() {
            let mut vals = Vec::new();
            for k in 0..f.count {
                let mix = (fi * 8 + k) as u64;
                let seed = (s.next().unwrap_or(0) ^ mix).wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17);
                let v = match f.role {
                    Role::X | Role::Y | Role::Z => {
                        let (v, c) = coord_val(f.ty, seed);
                        p[match f.role {
                            Role::X => 0,
                            Role::Y => 1,
                            _ => 2,
                        }] = c;
                        v
                    }
                    Role::Label => {
                        let (v, l) = label_val(f.ty, seed);
                        lab = l;
                        v
                    }
                    Role::Extra => any_val(f.ty, seed),
                };
                vals.push(v);
            }
            point.push(vals);
        }
        if p.iter().all(|c| c.is_finite()) {
            expect.push(p, lab);
        } else {
            non_finite += 1;
        }
        all.push(point);
    }
    (all, expect, non_finite)
}

fn write_general_pcd(
    fields: &[FieldSpec],
    vals: &[Vec<Vec<Val>>],
    enc: PcdEncoding,
    organised: bool,
) -> Vec<u8> {
    let n = vals.len();
    let (w, h) = if organised && n % 2 == 0 && n > 0 { (n / 2, 2) } else { (n, 1) };
    let join = |f: &dyn Fn(&FieldSpec) -> String| fields.iter().map(f).collect::<Vec<_>>().join(" ");
    let enc_name = match enc {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
        PcdEncoding::BinaryCompressed => "binary_compressed",
    };
    let mut out = format!(
        "# generated\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {enc_name}\n",
        join(&|f| f.name.clone()),
        join(&|f| f.ty.size().to_string()),
        join(&|f| f.ty.pcd_letter().to_string()),
        join(&|f| f.count.to_string()),
    )
    .into_bytes();
    match enc {
        PcdEncoding::Ascii => {
            for p in vals {
                let line: Vec<&str> = p.iter().flatten().map(|v| v.text.as_str()).collect();
                out.extend_from_slice(line.join(" ").as_bytes());
                out.push(b'\n');
            }
        }
        PcdEncoding::Binary => {
            for p in vals {
                for v in p.iter().flatten() {
                    out.extend_from_slice(&v.bytes);
                }
            }
        }
        PcdEncoding::BinaryCompressed => {
            let mut raw = Vec::new();
            for k in 0..fields.len() {
                for p in vals {
                    for v in &p[k] {
                        raw.extend_from_slice(&v.bytes);
                    }
                }
            }
            let c = l2rsi::lidar::lzf::compress(&raw);
            out.extend_from_slice(&(c.len() as u32).to_le_bytes());
            out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
            out.extend_from_slice(&c);
        }
    }
    out
}

fn seeds() -> impl Strategy<Value = Vec<Vec<u64>>> {
    prop::collection::vec(prop::collection::vec(any::<u64>(), 1..6), 0..40)
}

fn pcd_encoding() -> impl Strategy<Value = PcdEncoding> {
    prop::sample::select(vec![PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed])
}

fn cloud() -> impl Strategy<Value = PointCloud> {
    prop::collection::vec((prop::array::uniform3(-1.0e4f32..1.0e4), any::<u32>()), 0..200).prop_map(|v| {
        let mut c = PointCloud::default();
        for (p, l) in v {
            c.push(p, l);
        }
        c
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(data in prop::collection::vec(any::<u8>(), 0..2048), split in any::<prop::sample::Index>()) {
        let _ = parse_pcd(&data, &opts());
        let _ = parse_ply(&data, &opts());
        let k = split.index(data.len() + 1);
        let _ = parse_kitti(&data[..k], &data[k..], &opts());
    }

    #[test]
    fn valid_header_with_arbitrary_payload_never_panics(
        fields in layout("label"),
        enc in pcd_encoding(),
        n in 0usize..50,
        payload in prop::collection::vec(any::<u8>(), 0..1024),
    ) {
        let mut f = write_general_pcd(&fields, &[], enc, false);
        // Re-declare the point count, then append garbage as the payload.
        let text = String::from_utf8(f.clone()).unwrap().replace("WIDTH 0", &format!("WIDTH {n}")).replace("POINTS 0", &format!("POINTS {n}"));
        f = text.into_bytes();
        if enc == PcdEncoding::BinaryCompressed {
            f.truncate(f.len() - 8); // drop the size words written for n = 0
        }
        f.extend_from_slice(&payload);
        let _ = parse_pcd(&f, &opts());
    }

    #[test]
    fn mutated_files_never_panic(
        c in cloud(),
        which in 0usize..6,
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut f = match which {
            0 => write_pcd(&c, PcdEncoding::Ascii),
            1 => write_pcd(&c, PcdEncoding::Binary),
            2 => write_pcd(&c, PcdEncoding::BinaryCompressed),
            3 => write_ply(&c, PlyEncoding::Ascii),
            4 => write_ply(&c, PlyEncoding::BinaryLittleEndian),
            _ => write_kitti(&c).0,
        };
        for (at, b) in &edits {
            if !f.is_empty() {
                let i = at.index(f.len());
                f[i] = *b;
            }
        }
        let k = cut.index(f.len() + 1);
        f.truncate(k.max(f.len() * 3 / 4));
        let res = match which {
            0..=2 => parse_pcd(&f, &opts()),
            3 | 4 => parse_ply(&f, &opts()),
            _ => parse_kitti(&f, &write_kitti(&c).1, &opts()),
        };
        if let Ok(p) = res {
            prop_assert!(p.cloud.xyz.len() == p.cloud.labels.len());
            prop_assert!(p.cloud.xyz.iter().flatten().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn simple_clouds_round_trip_every_writer(c in cloud()) {
        for enc in [PcdEncoding::Ascii, PcdEncoding::Binary, PcdEncoding::BinaryCompressed] {
            let p = parse_pcd(&write_pcd(&c, enc), &opts()).unwrap();
            prop_assert_eq!(&p.cloud, &c, "{:?}", enc);
        }
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
            let p = parse_ply(&write_ply(&c, enc), &opts()).unwrap();
            prop_assert_eq!(&p.cloud, &c, "{:?}", enc);
        }
        let (bin, lab) = write_kitti(&c);
        prop_assert_eq!(parse_kitti(&bin, &lab, &opts()).unwrap().cloud, c);
    }

    #[test]
    fn any_pcd_layout_round_trips(
        fields in layout("label"),
        s in seeds(),
        enc in pcd_encoding(),
        organised in any::<bool>(),
    ) {
        let (vals, expect, non_finite) = values(&fields, &s);
        let f = write_general_pcd(&fields, &vals, enc, organised);
        let p = parse_pcd(&f, &opts()).map_err(|e| TestCaseError::fail(format!("{e}\n{}", String::from_utf8_lossy(&f[..f.len().min(400)]))))?;
        prop_assert_eq!(p.skipped_non_finite, non_finite);
        prop_assert_eq!(p.cloud, expect);
    }

    #[test]
    fn any_ply_layout_round_trips(
        fields in layout("class"),
        lists in prop::collection::vec(prop::collection::vec(any::<u16>(), 0..4), 0..4),
        s in seeds(),
        binary in any::<bool>(),
    ) {
        // PLY: COUNT > 1 extras become list properties; a `meta` element with a list precedes
        // the vertices and a `face` element follows them.
        let (vals, expect, non_finite) = values(&fields, &s);
        let mut o = opts();
        o.label_field = "class".into();
        let mut head = format!("ply\nformat {} 1.0\ncomment generated\nelement meta {}\nproperty list uchar ushort ids\nproperty float w\n", if binary { "binary_little_endian" } else { "ascii" }, lists.len());
        head += &format!("element vertex {}\n", vals.len());
        for (i, f) in fields.iter().enumerate() {
            let name = if f.name == "_" { format!("pad{i}") } else { f.name.clone() };
            if f.count > 1 {
                head += &format!("property list uchar {} {name}\n", f.ty.ply_name());
            } else {
                head += &format!("property {} {name}\n", f.ty.ply_name());
            }
        }
        head += "element face 1\nproperty list uchar int vertex_indices\nend_header\n";
        let mut out = head.into_bytes();
        if binary {
            for l in &lists {
                out.push(l.len() as u8);
                for v in l { out.extend_from_slice(&v.to_le_bytes()); }
                out.extend_from_slice(&1.5f32.to_le_bytes());
            }
            for p in &vals {
                for (f, v) in fields.iter().zip(p) {
                    if f.count > 1 { out.push(v.len() as u8); }
                    for x in v { out.extend_from_slice(&x.bytes); }
                }
            }
            out.extend_from_slice(&[3, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0]);
        } else {
            for l in &lists {
                let items: Vec<String> = l.iter().map(|v| v.to_string()).collect();
                out.extend_from_slice(format!("{} {} 1.5\n", l.len(), items.join(" ")).as_bytes());
            }
            for p in &vals {
                let mut toks = Vec::new();
                for (f, v) in fields.iter().zip(p) {
                    if f.count > 1 { toks.push(v.len().to_string()); }
                    toks.extend(v.iter().map(|x| x.text.clone()));
                }
                out.extend_from_slice(toks.join(" ").as_bytes());
                out.push(b'\n');
            }
            out.extend_from_slice(b"3 0 1 2\n");
        }
        let p = parse_ply(&out, &o).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(p.skipped_non_finite, non_finite);
        prop_assert_eq!(p.cloud, expect);
    }
}
