//! SemanticKITTI scans: `velodyne/NNNNNN.bin` (float32 x y z remission, little-endian) and
//! `labels/NNNNNN.label` (one uint32 per point: class id in the low 16 bits, instance id in
//! the high 16). Remission is not kept.

use super::bev::{BevAccumulator, BevParams, BevStats, LabelLut};
use super::{CloudBuilder, LidarError, ParseOptions, ParsedCloud, PointCloud};
use crate::bev::SemanticImage;

const POINT_BYTES: usize = 16;

/// Refuses a `.bin` of `bin_len` bytes that is not whole records, has more than
/// `opts.max_points` points or does not match its `.label` file of `labels_len` bytes; the
/// number of points otherwise.
fn check(bin_len: usize, labels_len: usize, opts: &ParseOptions) -> Result<usize, LidarError> {
    if bin_len % POINT_BYTES != 0 {
        return Err(LidarError::Truncated {
            what: format!(
                "a KITTI .bin of float32 x y z remission records ({bin_len} bytes is not a multiple of 16)"
            ),
            needed: bin_len.div_ceil(POINT_BYTES) as u64 * POINT_BYTES as u64,
            got: bin_len as u64,
            unit: "bytes",
        });
    }
    let n = bin_len / POINT_BYTES;
    if n > opts.max_points {
        return Err(LidarError::TooManyPoints { points: n as u64, limit: opts.max_points });
    }
    if labels_len != 4 * n {
        return Err(LidarError::LabelLength {
            bytes: labels_len as u64,
            points: n as u64,
            expected: 4 * n as u64,
        });
    }
    Ok(n)
}

/// Fixed-size records of a byte stream that arrived in chunks (a multipart part as the
/// network delivered it), read across chunk boundaries without copying the chunks into one
/// buffer first.
struct Records<'a, B, const N: usize> {
    rest: std::slice::Iter<'a, B>,
    current: &'a [u8],
}

impl<'a, B: AsRef<[u8]>, const N: usize> Records<'a, B, N> {
    fn new(chunks: &'a [B]) -> Self {
        Self { rest: chunks.iter(), current: &[] }
    }

    /// The next record; `None` once fewer than `N` bytes are left.
    #[inline]
    fn next_record(&mut self) -> Option<[u8; N]> {
        if let Some((record, tail)) = self.current.split_first_chunk::<N>() {
            self.current = tail;
            return Some(*record);
        }
        self.across_chunks()
    }

    /// A record that starts in the current chunk's tail (or at the next chunk's start).
    #[inline(never)]
    fn across_chunks(&mut self) -> Option<[u8; N]> {
        let mut record = [0u8; N];
        let mut filled = 0;
        loop {
            let take = (N - filled).min(self.current.len());
            let (head, tail) = self.current.split_at(take);
            record[filled..filled + take].copy_from_slice(head);
            (filled, self.current) = (filled + take, tail);
            if filled == N {
                return Some(record);
            }
            self.current = self.rest.next()?.as_ref();
        }
    }
}

/// Calls `run` with the records of a scan in chunks, in order, as pairs of slices holding the
/// same number of whole records (`.bin` and `.label`): the runs that the current chunks of both
/// streams hold are passed in place (the whole scan when it is one buffer), a record across a
/// boundary as a copy of one record.
fn for_each_run<B: AsRef<[u8]>>(bin: &[B], labels: &[B], mut run: impl FnMut(&[u8], &[u8])) {
    let (mut points, mut labels) = (Records::<B, POINT_BYTES>::new(bin), Records::<B, 4>::new(labels));
    loop {
        let n = (points.current.len() / POINT_BYTES).min(labels.current.len() / 4);
        let (run_points, points_tail) = points.current.split_at(n * POINT_BYTES);
        let (run_labels, labels_tail) = labels.current.split_at(n * 4);
        if n > 0 {
            run(run_points, run_labels);
        }
        (points.current, labels.current) = (points_tail, labels_tail);
        let (Some(p), Some(l)) = (points.next_record(), labels.next_record()) else { return };
        run(&p, &l);
    }
}

/// Calls `f` with `(x, y, z, label)` of every record of a scan in chunks, in order.
fn for_each_record<B: AsRef<[u8]>>(bin: &[B], labels: &[B], mut f: impl FnMut(f32, f32, f32, u32)) {
    for_each_run(bin, labels, |points, labels| {
        for (p, l) in points.chunks_exact(POINT_BYTES).zip(labels.chunks_exact(4)) {
            let (x, y, z, label) = decode_record(p, l);
            f(x, y, z, label);
        }
    });
}

/// `(x, y, z, label)` of one `.bin` record (remission ignored) and its label, little-endian.
#[inline(always)]
pub(crate) fn decode_record(point: &[u8], label: &[u8]) -> (f32, f32, f32, u32) {
    let word =
        |b: &[u8], o: usize| b.get(o..o + 4).and_then(|s| <[u8; 4]>::try_from(s).ok()).unwrap_or([0; 4]);
    let coord = |o: usize| f32::from_le_bytes(word(point, o));
    (coord(0), coord(4), coord(8), u32::from_le_bytes(word(label, 0)))
}

/// Total length of a stream in chunks.
fn stream_len<B: AsRef<[u8]>>(chunks: &[B]) -> usize {
    chunks.iter().map(|c| c.as_ref().len()).sum()
}

/// Parses a `.bin` scan and its `.label` file.
pub fn parse_kitti(bin: &[u8], labels: &[u8], opts: &ParseOptions) -> Result<ParsedCloud, LidarError> {
    let n = check(bin.len(), labels.len(), opts)?;
    let mut b = CloudBuilder::new(n, bin.len(), POINT_BYTES);
    for_each_record(&[bin], &[labels], |x, y, z, label| b.push(x, y, z, label));
    Ok(b.finish())
}

/// [`parse_kitti`] then [`bev_from_points`] in one pass, without building the cloud (the
/// service's path for KITTI uploads: ~2 MB less to write and read back per query). The same
/// image, statistics and errors as the two calls, with the points the parser would have
/// skipped as non-finite counted by the BEV instead (as `bev_from_upload` adds them).
pub fn bev_from_kitti(
    bin: &[u8],
    labels: &[u8],
    opts: &ParseOptions,
    yaw_enu: f64,
    lut: &LabelLut,
    params: &BevParams,
) -> Result<(SemanticImage, BevStats), LidarError> {
    bev_from_kitti_chunks(&[bin], &[labels], opts, yaw_enu, lut, params)
}

/// [`bev_from_kitti`] of a scan whose `.bin` and `.label` files arrived in chunks (the parts of
/// a multipart upload as they were received): records are read across the chunks' boundaries,
/// so the upload is never copied into one buffer. The same image, statistics and errors however
/// the bytes are split.
pub fn bev_from_kitti_chunks<B: AsRef<[u8]>>(
    bin: &[B],
    labels: &[B],
    opts: &ParseOptions,
    yaw_enu: f64,
    lut: &LabelLut,
    params: &BevParams,
) -> Result<(SemanticImage, BevStats), LidarError> {
    let n = check(stream_len(bin), stream_len(labels), opts)?;
    let mut acc = BevAccumulator::new(yaw_enu, lut, params)?;
    for_each_run(bin, labels, |points, labels| acc.push_records(points, labels));
    Ok(acc.finish(n))
}

/// Writes a cloud as a KITTI `.bin` (remission 0) and `.label` pair.
pub fn write_kitti(cloud: &PointCloud) -> (Vec<u8>, Vec<u8>) {
    let n = cloud.len();
    let mut bin = Vec::with_capacity(POINT_BYTES * n);
    for p in cloud.xyz.iter().take(n) {
        for c in p {
            bin.extend_from_slice(&c.to_le_bytes());
        }
        bin.extend_from_slice(&0f32.to_le_bytes());
    }
    let labels = cloud.labels.iter().take(n).flat_map(|l| l.to_le_bytes()).collect();
    (bin, labels)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(x: f32, y: f32, z: f32, r: f32) -> Vec<u8> {
        [x, y, z, r].iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn hand_written_scan() {
        let bin =
            [record(1.0, 2.0, -1.7, 0.3), record(f32::NAN, 0.0, 0.0, 0.0), record(-5.5, 0.25, 3.0, 0.9)]
                .concat();
        let labels: Vec<u8> = [40u32, 40, (3 << 16) | 50].iter().flat_map(|l| l.to_le_bytes()).collect();
        let p = parse_kitti(&bin, &labels, &ParseOptions::default()).unwrap();
        assert_eq!(p.cloud.xyz, vec![[1.0, 2.0, -1.7], [-5.5, 0.25, 3.0]]);
        assert_eq!(p.cloud.labels, vec![40, (3 << 16) | 50]);
        assert_eq!(p.skipped_non_finite, 1);
    }

    #[test]
    fn round_trip() {
        let c = PointCloud { xyz: vec![[0.5, -1.0, 2.0], [3.0, 4.0, 5.0]], labels: vec![72, 0xFFFF_FFFF] };
        let (bin, lab) = write_kitti(&c);
        assert_eq!(parse_kitti(&bin, &lab, &ParseOptions::default()).unwrap().cloud, c);
    }

    #[test]
    fn bad_inputs() {
        let o = ParseOptions::default();
        let bin = record(1.0, 2.0, 3.0, 0.0);
        let e = parse_kitti(&bin[..15], &[0; 4], &o).unwrap_err();
        assert_eq!(e.code(), "truncated");
        assert!(e.to_string().contains("15 bytes is not a multiple of 16"), "{e}");
        let e = parse_kitti(&bin, &[0; 8], &o).unwrap_err();
        assert_eq!(e, LidarError::LabelLength { bytes: 8, points: 1, expected: 4 });
        assert!(e.to_string().contains("label file holds 8 bytes but the scan has 1 points"), "{e}");
        let e = parse_kitti(&bin, &[0; 3], &o).unwrap_err();
        assert_eq!(e.code(), "label_length");
        let mut small = o.clone();
        small.max_points = 1;
        let e = parse_kitti(&[bin.clone(), bin].concat(), &[0; 8], &small).unwrap_err();
        assert_eq!(e, LidarError::TooManyPoints { points: 2, limit: 1 });
        assert_eq!(parse_kitti(&[], &[], &o).unwrap(), ParsedCloud::default());
    }

    /// The two-step path the one-pass BEV replaces: parse, then project, then add the
    /// parser's skipped points (as `bev_from_upload` did).
    fn two_steps(
        bin: &[u8],
        labels: &[u8],
        o: &ParseOptions,
        yaw: f64,
        p: &BevParams,
    ) -> Result<(SemanticImage, BevStats), LidarError> {
        let parsed = parse_kitti(bin, labels, o)?;
        let (img, mut st) = super::super::bev_from_points(&parsed.cloud, yaw, &LabelLut::default(), p)?;
        st.points_in += parsed.skipped_non_finite;
        st.non_finite += parsed.skipped_non_finite;
        Ok((img, st))
    }

    /// The real SemanticKITTI scan where the shared data folder is (scripts/test.sh sets
    /// L2RSI_SHARED_DIR; tests/core/lidar_real_scan.rs requires it in CI), then a synthetic
    /// scan with non-finite coordinates, unknown labels, instance ids and ties.
    fn test_scans() -> Vec<(Vec<u8>, Vec<u8>)> {
        let shared = std::env::var_os("L2RSI_SHARED_DIR")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared"))
            .join("data/semantickitti/sequences/00");
        let mut scans = Vec::new();
        if let (Ok(b), Ok(l)) = (
            std::fs::read(shared.join("velodyne/000000.bin")),
            std::fs::read(shared.join("labels/000000.label")),
        ) {
            scans.push((b, l));
        }
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        let (mut bin, mut labels) = (Vec::new(), Vec::new());
        for i in 0..20_000u32 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let v = |k: u64| ((s >> k) % 10_000) as f32 / 100.0 - 50.0;
            let x = if i % 101 == 0 { f32::NAN } else { v(3) };
            let z = if i % 89 == 0 {
                f32::INFINITY
            } else if i % 7 == 0 {
                1.0
            } else {
                v(40) * 0.3
            };
            bin.extend(record(x, v(20), z, 0.5));
            let label = [40u32, 44, 48, 50, 70, 72, 0, 252, (7 << 16) | 40][(s >> 50) as usize % 9];
            labels.extend(label.to_le_bytes());
        }
        scans.push((bin, labels));
        scans
    }

    #[test]
    fn the_one_pass_bev_equals_parse_then_project() {
        let scans = test_scans();
        let o = ParseOptions::default();
        for (bin, labels) in &scans {
            for (yaw, px) in [(0.0, 128), (0.7, 128), (-2.5, 64), (1e3, 7)] {
                let p = BevParams::with_px(px);
                let one = bev_from_kitti(bin, labels, &o, yaw, &LabelLut::default(), &p).unwrap();
                assert_eq!(one, two_steps(bin, labels, &o, yaw, &p).unwrap(), "yaw {yaw}, {px} px");
                assert!(one.1.kept > 0 && one.1.points_in == bin.len() / 16);
            }
        }
        // The same refusals, in the same order (the file before the heading).
        let (bin, labels) = &scans[scans.len() - 1];
        let p = BevParams::default();
        let mut small = o.clone();
        small.max_points = 10;
        for (b, l, o, yaw) in [
            (&bin[..15], &labels[..4], &o, 0.0),
            (&bin[..], &labels[..8], &o, f64::NAN),
            (&bin[..], &labels[..], &small, 0.0),
            (&bin[..32], &labels[..8], &o, f64::INFINITY),
        ] {
            let one = bev_from_kitti(b, l, o, yaw, &LabelLut::default(), &p).unwrap_err();
            assert_eq!(one, two_steps(b, l, o, yaw, &p).unwrap_err());
        }
    }

    /// `bytes` cut at `cuts` (sorted offsets; repeated offsets give empty chunks).
    fn split<'a>(bytes: &'a [u8], cuts: &[usize]) -> Vec<&'a [u8]> {
        let mut chunks = Vec::new();
        let mut from = 0;
        for &c in cuts.iter().chain(std::iter::once(&bytes.len())) {
            chunks.push(&bytes[from..c]);
            from = c;
        }
        chunks
    }

    #[test]
    fn a_scan_in_chunks_gives_the_bev_of_the_whole() {
        let o = ParseOptions::default();
        let p = BevParams::default();
        let lut = LabelLut::default();
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut cuts = |len: usize, n: usize| {
            let mut c: Vec<usize> = (0..n)
                .map(|_| {
                    s ^= s << 13;
                    s ^= s >> 7;
                    s ^= s << 17;
                    (s % (len as u64 + 1)) as usize
                })
                .collect();
            c.sort_unstable();
            c
        };
        for (bin, labels) in &test_scans() {
            let whole = bev_from_kitti(bin, labels, &o, 0.7, &lut, &p).unwrap();
            // One chunk; network-sized chunks (boundaries mid-record); many tiny and empty ones.
            let plans = [
                (vec![], vec![]),
                ((1..bin.len() / 65_536 + 1).map(|k| k * 65_536 - 7).collect(), vec![3, 3, labels.len() / 2]),
                (cuts(bin.len(), 40), cuts(labels.len(), 25)),
                (cuts(bin.len(), 2_000), cuts(labels.len(), 2_000)),
                (vec![0, 0, 1, 2, 3, 17, 31], vec![0, 1, 2]),
            ];
            for (bin_cuts, label_cuts) in plans {
                let (b, l) = (split(bin, &bin_cuts), split(labels, &label_cuts));
                assert_eq!(
                    bev_from_kitti_chunks(&b, &l, &o, 0.7, &lut, &p).unwrap(),
                    whole,
                    "{} + {} chunks",
                    b.len(),
                    l.len()
                );
            }
        }
        // The same refusals as the whole: lengths are of the stream, not of a chunk.
        let (bin, labels) = &test_scans()[test_scans().len() - 1];
        for (b, l) in [(&bin[..bin.len() - 1], &labels[..]), (&bin[..], &labels[..labels.len() - 4])] {
            let (bc, lc) = (split(b, &[5, 16, 1000]), split(l, &[2, 9]));
            assert_eq!(
                bev_from_kitti_chunks(&bc, &lc, &o, 0.7, &lut, &p).unwrap_err(),
                bev_from_kitti(b, l, &o, 0.7, &lut, &p).unwrap_err()
            );
        }
    }
}
