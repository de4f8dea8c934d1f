//! A real SemanticKITTI scan (sequence 00, frame 0) through the parser and the BEV.
//! The data lives outside the repository (`L2RSI_SHARED_DIR`, else `../shared/data/`); without it the test says so
//! loudly and passes.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use l2rsi::bev::SemanticImage;
use l2rsi::lidar::{
    bev_from_points, encode_index_png, parse_kitti, render_color_png, BevParams, LabelLut, ParseOptions,
    ParsedCloud, PALETTE,
};
use l2rsi::semantics::{BUILDING, ROAD, SIDEWALK, UNKNOWN, VEGETATION};
use std::f64::consts::FRAC_PI_2;

fn load() -> Option<ParsedCloud> {
    let bin_path = crate::common::shared_data("semantickitti/sequences/00/velodyne/000000.bin");
    let label_path = crate::common::shared_data("semantickitti/sequences/00/labels/000000.label");
    let (Ok(bin), Ok(label)) = (std::fs::read(&bin_path), std::fs::read(&label_path)) else {
        assert!(
            std::env::var("L2RSI_TEST_DATA").as_deref() != Ok("require"),
            "L2RSI_TEST_DATA=require but the shared data is missing"
        );
        eprintln!(
            "\n*** SKIPPED: SemanticKITTI scan not found at {} / {} ***\n",
            bin_path.display(),
            label_path.display()
        );
        return None;
    };
    Some(parse_kitti(&bin, &label, &ParseOptions::default()).expect("the real scan parses"))
}

/// Rotates a north-up image by +90° (counter-clockwise): what a heading 90° larger shows.
fn rotate_ccw(img: &SemanticImage) -> SemanticImage {
    let px = img.width;
    let mut out = SemanticImage::empty(px, px);
    for r in 0..px {
        for c in 0..px {
            out.set(r, px - 1 - c, img.get(c, r));
        }
    }
    out
}

#[test]
fn real_scan_bev_has_plausible_classes_and_rotates() {
    let Some(parsed) = load() else { return };
    let cloud = &parsed.cloud;
    assert_eq!(cloud.len() + parsed.skipped_non_finite, 124_668);
    let lut = LabelLut::default();
    let params = BevParams::default(); // 60 m, 128 px
    let (img, stats) = bev_from_points(cloud, 0.0, &lut, &params).unwrap();
    let shares = img.class_shares();
    println!("stats: {stats:?}");
    println!(
        "shares of all cells: unknown {:.4}, road {:.4}, sidewalk {:.4}, vegetation {:.4}, building {:.4}",
        shares[0], shares[1], shares[2], shares[3], shares[4]
    );
    let occupied = 1.0 - shares[UNKNOWN as usize];
    let of_occupied: Vec<f64> = shares.iter().map(|s| s / occupied).collect();
    println!("shares of occupied cells: {:.4?}", &of_occupied[1..]);

    // Measured on this scan (yaw 0, 60 m, 128 px): 30.5 % of cells occupied; of those, road
    // 41.9 %, sidewalk 20.4 %, vegetation 31.8 %, building 5.9 % (the buildings are mostly
    // walls seen edge-on, a few cells each). The ranges reject a broken pipeline (a wrong label
    // map, dropped classes, a wrong cell size or square) while allowing harmless changes.
    assert!((0.20..=0.45).contains(&occupied), "occupied share {occupied}");
    let within = |k: u8, lo: f64, hi: f64| {
        let s = of_occupied[k as usize];
        assert!((lo..=hi).contains(&s), "class {k}: share of occupied cells {s} not in [{lo}, {hi}]");
    };
    within(ROAD, 0.30, 0.55);
    within(SIDEWALK, 0.12, 0.30);
    within(VEGETATION, 0.20, 0.42);
    within(BUILDING, 0.03, 0.12);
    assert!(stats.kept > 60_000 && stats.ignored_class > 10_000, "{stats:?}");

    // The road runs along the vehicle's x axis: facing east, the centre row is mostly road.
    let centre_row_road = (0..img.width).filter(|&c| img.get(c, img.height / 2) == ROAD).count();
    assert!(centre_row_road > img.width / 3, "centre row road cells: {centre_row_road}");

    // Two headings 90° apart give images that are rotations of each other.
    let (img90, _) = bev_from_points(cloud, FRAC_PI_2, &lut, &params).unwrap();
    let rotated = rotate_ccw(&img);
    let same = rotated.data.iter().zip(&img90.data).filter(|(a, b)| a == b).count();
    let agree = same as f64 / img.data.len() as f64;
    println!("90° rotation agreement: {agree:.5}");
    assert!(agree >= 0.99, "{agree}");
    // …and not trivially: the image is not rotation-symmetric.
    let unrotated = img.data.iter().zip(&img90.data).filter(|(a, b)| a == b).count();
    assert!((unrotated as f64 / img.data.len() as f64) < 0.8);

    // Artifacts for people: colour preview and the index PNG.
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/target/lidar-artifacts");
    std::fs::create_dir_all(dir).unwrap();
    let color = render_color_png(&img).unwrap();
    std::fs::write(format!("{dir}/kitti00_000000_bev_yaw0.png"), &color).unwrap();
    std::fs::write(format!("{dir}/kitti00_000000_bev_yaw0_index.png"), encode_index_png(&img).unwrap())
        .unwrap();
    std::fs::write(format!("{dir}/kitti00_000000_bev_yaw90.png"), render_color_png(&img90).unwrap()).unwrap();
    // An upscaled preview (4×) is easier to look at.
    let big = {
        let f = 4;
        let mut b = SemanticImage::empty(img.width * f, img.height * f);
        for r in 0..b.height {
            for c in 0..b.width {
                b.set(c, r, img.get(c / f, r / f));
            }
        }
        b
    };
    std::fs::write(format!("{dir}/kitti00_000000_bev_yaw0_x4.png"), render_color_png(&big).unwrap()).unwrap();
    println!("wrote {dir}/kitti00_000000_bev_yaw0*.png");

    // The colour PNG decodes to the palette colours of the classes.
    let mut dec = png::Decoder::new(std::io::Cursor::new(color));
    dec.set_transformations(png::Transformations::IDENTITY);
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    reader.next_frame(&mut buf).unwrap();
    for (i, &k) in img.data.iter().enumerate().step_by(97) {
        assert_eq!(&buf[3 * i..3 * i + 3], &PALETTE[k as usize]);
    }
}
