//! Georeferencing of GeoTIFF and PNG + world-file semantic rasters, and refusal of bad files.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use l2rsi::geo::{CrsError, UtmCrs};
use l2rsi::raster::{geotiff, png as rpng, GeoTransform, RasterError, SemanticRaster};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use tiff::encoder::colortype::{Gray16, Gray8, RGB8};
use tiff::encoder::TiffEncoder;
use tiff::tags::Tag;

const E0: f64 = 500_000.0;
const N0: f64 = 5_200_000.0;

fn sample_raster() -> SemanticRaster {
    // 4 × 3 with every class and a non-trivial pattern.
    SemanticRaster {
        width: 4,
        height: 3,
        data: vec![0, 1, 2, 3, 4, 3, 2, 1, 1, 1, 4, 0],
        transform: GeoTransform { origin_e: E0, origin_n: N0, pixel_w: 0.5, pixel_h: 0.5 },
        crs: UtmCrs::from_epsg(32632).unwrap(),
    }
}

fn close(a: (f64, f64), b: (f64, f64)) -> bool {
    (a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9
}

/// GeoKeyDirectory with model type projected, the given raster type and EPSG.
fn geokeys(raster_type: u16, epsg: u16) -> Vec<u16> {
    vec![1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, raster_type, 3072, 0, 1, epsg]
}

#[derive(Default)]
struct Tags {
    scale: Option<Vec<f64>>,
    tie: Option<Vec<f64>>,
    matrix: Option<Vec<f64>>,
    keys: Option<Vec<u16>>,
}

/// Writes a 4 × 3 uint8 TIFF with exactly the given GeoTIFF tags.
fn write_tiff(path: &Path, tags: &Tags) {
    let mut enc = TiffEncoder::new(BufWriter::new(File::create(path).unwrap())).unwrap();
    let mut img = enc.new_image::<Gray8>(4, 3).unwrap();
    let d = img.encoder();
    if let Some(s) = &tags.scale {
        d.write_tag(Tag::ModelPixelScaleTag, &s[..]).unwrap();
    }
    if let Some(t) = &tags.tie {
        d.write_tag(Tag::ModelTiepointTag, &t[..]).unwrap();
    }
    if let Some(m) = &tags.matrix {
        d.write_tag(Tag::ModelTransformationTag, &m[..]).unwrap();
    }
    if let Some(k) = &tags.keys {
        d.write_tag(Tag::GeoKeyDirectoryTag, &k[..]).unwrap();
    }
    img.write_data(&sample_raster().data).unwrap();
}

fn with_geo<W: std::io::Write + std::io::Seek, K: tiff::encoder::TiffKind>(
    d: &mut tiff::encoder::DirectoryEncoder<'_, W, K>,
) {
    let t = area_tags();
    d.write_tag(Tag::ModelPixelScaleTag, &t.scale.unwrap()[..]).unwrap();
    d.write_tag(Tag::ModelTiepointTag, &t.tie.unwrap()[..]).unwrap();
    d.write_tag(Tag::GeoKeyDirectoryTag, &t.keys.unwrap()[..]).unwrap();
}

fn area_tags() -> Tags {
    Tags {
        scale: Some(vec![0.5, 0.5, 0.0]),
        tie: Some(vec![0.0, 0.0, 0.0, E0, N0, 0.0]),
        matrix: None,
        keys: Some(geokeys(1, 32632)),
    }
}

#[test]
fn geotiff_round_trip_maps_pixel_centres() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("map.tif");
    let r = sample_raster();
    geotiff::write(&r, &path).unwrap();
    let back = geotiff::read(&path).unwrap();
    assert_eq!((back.width, back.height), (4, 3));
    assert_eq!(back.data, r.data);
    assert_eq!(back.crs.epsg(), 32632);
    // Centre of column 2, row 1: 500000 + 2.5·0.5, 5200000 − 1.5·0.5.
    assert!(close(back.transform.pixel_centre(2.0, 1.0), (500_001.25, 5_199_999.25)));
    assert_eq!(back.class_at(500_001.25, 5_199_999.25), 2);
    assert_eq!(back.class_at(500_000.1, 5_199_998.6), 1); // column 0, row 2
}

#[test]
fn geotiff_pixel_is_point_shifts_half_a_pixel() {
    let dir = tempfile::tempdir().unwrap();
    // Hand-made: tiepoint (0,0) is the CENTRE of the top-left pixel under PixelIsPoint.
    let path = dir.path().join("point.tif");
    let mut tags = area_tags();
    tags.tie = Some(vec![0.0, 0.0, 0.0, E0 + 0.25, N0 - 0.25, 0.0]);
    tags.keys = Some(geokeys(2, 32632));
    write_tiff(&path, &tags);
    let r = geotiff::read(&path).unwrap();
    assert_eq!(r.transform, sample_raster().transform);
    assert!(close(r.transform.pixel_centre(0.0, 0.0), (E0 + 0.25, N0 - 0.25)));

    // The same coordinates read as PixelIsArea put the corner there instead.
    let path = dir.path().join("area.tif");
    tags.keys = Some(geokeys(1, 32632));
    write_tiff(&path, &tags);
    let r = geotiff::read(&path).unwrap();
    assert!(close((r.transform.origin_e, r.transform.origin_n), (E0 + 0.25, N0 - 0.25)));

    // Our own writer in PixelIsPoint mode round-trips to the same georeference.
    let path = dir.path().join("own_point.tif");
    let opts = geotiff::WriteOptions { deflate: false, pixel_is_point: true };
    geotiff::write_with(&sample_raster(), &path, opts).unwrap();
    let r = geotiff::read(&path).unwrap();
    assert_eq!(r.transform, sample_raster().transform);
    assert_eq!(r.data, sample_raster().data);
}

#[test]
fn geotiff_tiepoint_away_from_origin_and_transformation_matrix() {
    let dir = tempfile::tempdir().unwrap();
    // Tiepoint at raster (10, 20) → model (E0 + 5, N0 − 10): the grid origin is still (E0, N0).
    let path = dir.path().join("tie.tif");
    let mut tags = area_tags();
    tags.tie = Some(vec![10.0, 20.0, 0.0, E0 + 5.0, N0 - 10.0, 0.0]);
    write_tiff(&path, &tags);
    assert_eq!(geotiff::read(&path).unwrap().transform, sample_raster().transform);

    // A north-up ModelTransformation instead of scale + tiepoint.
    let path = dir.path().join("matrix.tif");
    #[rustfmt::skip]
    let m = vec![0.5, 0.0, 0.0, E0, 0.0, -0.5, 0.0, N0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    write_tiff(&path, &Tags { matrix: Some(m), keys: Some(geokeys(1, 32632)), ..Default::default() });
    assert_eq!(geotiff::read(&path).unwrap().transform, sample_raster().transform);
}

fn expect_georef(r: Result<SemanticRaster, RasterError>, needle: &str) {
    match r {
        Err(RasterError::Georef(m)) => assert!(m.contains(needle), "message {m:?} lacks {needle:?}"),
        other => panic!("expected a georef error containing {needle:?}, got {other:?}"),
    }
}

fn expect_format(r: Result<SemanticRaster, RasterError>, needle: &str) {
    match r {
        Err(RasterError::Format(m)) => assert!(m.contains(needle), "message {m:?} lacks {needle:?}"),
        other => panic!("expected a format error containing {needle:?}, got {other:?}"),
    }
}

#[test]
fn geotiff_refuses_bad_georeference() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);

    write_tiff(
        &p("rot.tif"),
        &Tags {
            #[rustfmt::skip]
        matrix: Some(vec![0.5, 0.1, 0.0, E0, 0.1, -0.5, 0.0, N0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            keys: Some(geokeys(1, 32632)),
            ..Default::default()
        },
    );
    expect_georef(geotiff::read(p("rot.tif")), "rotated");

    write_tiff(&p("nogeo.tif"), &Tags { keys: Some(geokeys(1, 32632)), ..Default::default() });
    expect_georef(geotiff::read(p("nogeo.tif")), "missing georeference");

    write_tiff(&p("nokeys.tif"), &Tags { keys: None, ..area_tags() });
    expect_georef(geotiff::read(p("nokeys.tif")), "GeoKeyDirectory");

    // Web Mercator is projected but not UTM.
    write_tiff(&p("merc.tif"), &Tags { keys: Some(geokeys(1, 3857)), ..area_tags() });
    match geotiff::read(p("merc.tif")) {
        Err(RasterError::Crs(CrsError::UnsupportedEpsg(3857))) => {}
        other => panic!("expected UnsupportedEpsg(3857), got {other:?}"),
    }

    // Geographic WGS84 in degrees.
    let keys = vec![1, 1, 0, 2, 1024, 0, 1, 2, 2048, 0, 1, 4326];
    write_tiff(&p("geo.tif"), &Tags { keys: Some(keys), ..area_tags() });
    expect_georef(geotiff::read(p("geo.tif")), "geographic");

    // South-up pixel scale.
    write_tiff(&p("south.tif"), &Tags { scale: Some(vec![0.5, -0.5, 0.0]), ..area_tags() });
    expect_georef(geotiff::read(p("south.tif")), "north-up");
}

#[test]
fn geotiff_refuses_wrong_pixel_formats_and_corrupt_files() {
    let dir = tempfile::tempdir().unwrap();

    let path = dir.path().join("u16.tif");
    let mut enc = TiffEncoder::new(BufWriter::new(File::create(&path).unwrap())).unwrap();
    let mut img = enc.new_image::<Gray16>(2, 2).unwrap();
    with_geo(img.encoder());
    img.write_data(&[1u16, 2, 3, 4]).unwrap();
    drop(enc);
    expect_format(geotiff::read(&path), "8-bit");

    let path = dir.path().join("rgb.tif");
    let mut enc = TiffEncoder::new(BufWriter::new(File::create(&path).unwrap())).unwrap();
    let mut img = enc.new_image::<RGB8>(2, 1).unwrap();
    with_geo(img.encoder());
    img.write_data(&[1u8, 2, 3, 4, 5, 6]).unwrap();
    drop(enc);
    expect_format(geotiff::read(&path), "band");

    let path = dir.path().join("junk.tif");
    std::fs::write(&path, b"II*\0this is not really a tiff at all").unwrap();
    expect_format(geotiff::read(&path), "not a readable TIFF");

    // Truncated after the header of a valid file.
    let good = dir.path().join("good.tif");
    geotiff::write_with(
        &sample_raster(),
        &good,
        geotiff::WriteOptions { deflate: false, pixel_is_point: false },
    )
    .unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let path = dir.path().join("trunc.tif");
    std::fs::write(&path, &bytes[..20]).unwrap();
    assert!(geotiff::read(&path).is_err());

    match geotiff::read(dir.path().join("absent.tif")) {
        Err(RasterError::Io { path, .. }) => assert!(path.ends_with("absent.tif")),
        other => panic!("expected Io, got {other:?}"),
    }
}

/// Writes a PNG with the png crate directly (any colour type / depth).
fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    pal: Option<Vec<u8>>,
    data: &[u8],
) {
    let mut enc = png::Encoder::new(BufWriter::new(File::create(path).unwrap()), w, h);
    enc.set_color(color);
    enc.set_depth(depth);
    if let Some(p) = pal {
        enc.set_palette(p);
    }
    let mut wr = enc.write_header().unwrap();
    wr.write_image_data(data).unwrap();
    wr.finish().unwrap();
}

#[test]
fn png_world_file_round_trip_maps_pixel_centres() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("map.png");
    let r = sample_raster();
    rpng::write(&r, &path).unwrap();
    let wf = std::fs::read_to_string(dir.path().join("map.pgw")).unwrap();
    let vals: Vec<f64> = wf.split_whitespace().map(|v| v.parse().unwrap()).collect();
    // C/F are the centre of the top-left pixel.
    assert_eq!(vals, vec![0.5, 0.0, 0.0, -0.5, E0 + 0.25, N0 - 0.25]);

    let back = rpng::read(&path, None, 32632).unwrap();
    assert_eq!(back.data, r.data);
    assert_eq!(back.transform, r.transform);
    assert_eq!(back.crs.epsg(), 32632);
    assert!(close(back.transform.pixel_centre(3.0, 2.0), (500_001.75, 5_199_998.75)));

    // A hand-written world file with 1 m pixels, explicit path, southern hemisphere zone.
    let wf = dir.path().join("other.wld");
    std::fs::write(&wf, "1.0\n0.0\n0.0\n-1.0\n300000.5\n6200000.5\n").unwrap();
    let r = rpng::read(&path, Some(&wf), 32734).unwrap();
    assert_eq!(
        r.transform,
        GeoTransform { origin_e: 300_000.0, origin_n: 6_200_001.0, pixel_w: 1.0, pixel_h: 1.0 }
    );
    assert!(close(r.transform.pixel_centre(0.0, 0.0), (300_000.5, 6_200_000.5)));
    assert_eq!(r.crs, UtmCrs { zone: 34, north: false });
}

#[test]
fn png_palette_keeps_indices() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pal.png");
    // A palette whose colours are nothing like the indices: expansion would be caught.
    let pal: Vec<u8> = (0..5u8).flat_map(|i| [200 - i * 10, 17 * i, 99]).collect();
    let data = [4u8, 3, 2, 1, 0, 4];
    write_png(&path, 3, 2, png::ColorType::Indexed, png::BitDepth::Eight, Some(pal), &data);
    std::fs::write(dir.path().join("pal.pgw"), "0.5 0 0 -0.5 500000.25 5199999.75").unwrap();
    let r = rpng::read(&path, None, 32632).unwrap();
    assert_eq!(r.data, data);
    assert_eq!((r.width, r.height), (3, 2));

    // Grayscale 8-bit is accepted as-is too.
    let path = dir.path().join("gray.png");
    write_png(&path, 3, 2, png::ColorType::Grayscale, png::BitDepth::Eight, None, &data);
    std::fs::write(dir.path().join("gray.pgw"), "0.5 0 0 -0.5 500000.25 5199999.75").unwrap();
    assert_eq!(rpng::read(&path, None, 32632).unwrap().data, data);
}

#[test]
fn png_refuses_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let wf_ok = "0.5\n0\n0\n-0.5\n500000.25\n5199999.75\n";
    let put = |name: &str, wf: &str| {
        std::fs::write(dir.path().join(name).with_extension("pgw"), wf).unwrap();
        dir.path().join(name)
    };

    let p16 = put("g16.png", wf_ok);
    write_png(&p16, 2, 1, png::ColorType::Grayscale, png::BitDepth::Sixteen, None, &[0, 1, 0, 2]);
    expect_format(rpng::read(&p16, None, 32632), "16-bit");

    let prgb = put("rgb.png", wf_ok);
    write_png(&prgb, 1, 1, png::ColorType::Rgb, png::BitDepth::Eight, None, &[1, 2, 3]);
    expect_format(rpng::read(&prgb, None, 32632), "Rgb");

    let pjunk = put("junk.png", wf_ok);
    std::fs::write(&pjunk, b"\x89PNG\r\n\x1a\nnot much of a png").unwrap();
    expect_format(rpng::read(&pjunk, None, 32632), "not a readable PNG");

    let good = dir.path().join("good.png");
    rpng::write(&sample_raster(), &good).unwrap();
    std::fs::write(good.with_extension("pgw"), "0.5\n0.01\n0\n-0.5\n500000.25\n5199999.75\n").unwrap();
    expect_georef(rpng::read(&good, None, 32632), "rotated");
    std::fs::write(good.with_extension("pgw"), "0.5\n0\n0\n0.5\n500000.25\n5199999.75\n").unwrap();
    expect_georef(rpng::read(&good, None, 32632), "north-up");
    std::fs::write(good.with_extension("pgw"), "0.5\n0\n0\n-0.5\n500000.25\n").unwrap();
    expect_georef(rpng::read(&good, None, 32632), "6");
    std::fs::write(good.with_extension("pgw"), wf_ok).unwrap();
    match rpng::read(&good, None, 4326) {
        Err(RasterError::Crs(CrsError::UnsupportedEpsg(4326))) => {}
        other => panic!("expected UnsupportedEpsg(4326), got {other:?}"),
    }
    std::fs::remove_file(good.with_extension("pgw")).unwrap();
    match rpng::read(&good, None, 32632) {
        Err(RasterError::Io { path, .. }) => assert!(path.ends_with("good.pgw"), "{path}"),
        other => panic!("expected Io for the missing world file, got {other:?}"),
    }
}
