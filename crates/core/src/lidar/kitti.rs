//! SemanticKITTI scans: `velodyne/NNNNNN.bin` (float32 x y z remission, little-endian) and
//! `labels/NNNNNN.label` (one uint32 per point: class id in the low 16 bits, instance id in
//! the high 16). Remission is not kept.

use super::{CloudBuilder, LidarError, ParseOptions, ParsedCloud, PointCloud};

const POINT_BYTES: usize = 16;

/// Parses a `.bin` scan and its `.label` file.
pub fn parse_kitti(bin: &[u8], labels: &[u8], opts: &ParseOptions) -> Result<ParsedCloud, LidarError> {
    if bin.len() % POINT_BYTES != 0 {
        return Err(LidarError::Truncated {
            what: format!(
                "a KITTI .bin of float32 x y z remission records ({} bytes is not a multiple of 16)",
                bin.len()
            ),
            needed: bin.len().div_ceil(POINT_BYTES) as u64 * POINT_BYTES as u64,
            got: bin.len() as u64,
            unit: "bytes",
        });
    }
    let n = bin.len() / POINT_BYTES;
    if n > opts.max_points {
        return Err(LidarError::TooManyPoints { points: n as u64, limit: opts.max_points });
    }
    if labels.len() != 4 * n {
        return Err(LidarError::LabelLength {
            bytes: labels.len() as u64,
            points: n as u64,
            expected: 4 * n as u64,
        });
    }
    let mut b = CloudBuilder::new(n, bin.len(), POINT_BYTES);
    for (rec, lab) in bin.chunks_exact(POINT_BYTES).zip(labels.chunks_exact(4)) {
        let word = |o: usize| rec.get(o..o + 4).and_then(|s| <[u8; 4]>::try_from(s).ok()).unwrap_or([0; 4]);
        let label = <[u8; 4]>::try_from(lab).map(u32::from_le_bytes).unwrap_or(0);
        b.push(f32::from_le_bytes(word(0)), f32::from_le_bytes(word(4)), f32::from_le_bytes(word(8)), label);
    }
    Ok(b.finish())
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
}
