//! Every shipped learned model gives, through the service's own ONNX Runtime binding, the
//! descriptors PyTorch gave when it was exported (`models/NAME.parity.json`, written by
//! `training/export.py`), and its `.sha256` file matches.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use base64::Engine;
use l2rsi::bev::SemanticImage;
use l2rsi::encoder::{sha256_file, Encoder, EncoderOptions};
use serde_json::Value;

#[test]
fn shipped_models_match_their_pytorch_descriptors() {
    let mut checked = 0;
    for entry in std::fs::read_dir(common::root().join("models")).unwrap() {
        let path = entry.unwrap().path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
        let Some(stem) = name.strip_suffix(".parity.json") else { continue };
        let fixture: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        let model = path.with_file_name(format!("{stem}.onnx"));
        let sha_line = std::fs::read_to_string(path.with_file_name(format!("{stem}.onnx.sha256"))).unwrap();
        assert_eq!(sha_line.split_whitespace().next(), Some(sha256_file(&model).unwrap().as_str()), "{stem}");

        let encoder = Encoder::load(&EncoderOptions {
            model: model.clone(),
            dylib: common::ort_dylib(),
            threads: 1,
            batch_size: 8,
            spin_wait: false,
        })
        .unwrap();
        let px = fixture["px"].as_u64().unwrap() as usize;
        assert_eq!(encoder.input_px(), px);
        let images: Vec<SemanticImage> = fixture["images_u8_base64"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| {
                let data = base64::engine::general_purpose::STANDARD.decode(b.as_str().unwrap()).unwrap();
                assert_eq!(data.len(), px * px);
                let mut img = SemanticImage::empty(px, px);
                img.data = data;
                img
            })
            .collect();
        let got = encoder.embed(&images).unwrap();
        let want: Vec<f32> = fixture["torch_descriptors"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32))
            .collect();
        assert_eq!(got.len(), want.len(), "{stem}: descriptor count × dim");
        let max_diff = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        eprintln!("{stem}: {} images, max |service − PyTorch| = {max_diff:.3e}", images.len());
        assert!(max_diff < 1e-4, "{stem}: max abs difference {max_diff}");
        checked += 1;
    }
    assert!(checked > 0, "no models/*.parity.json found");
}

/// A descriptor does not depend on the batch it is computed in: the same BEV alone, first or
/// last of a batch of 8, or inside a full batch of 32 gives the same bits (fp32 and int8). Batching requests
/// from different vehicles together is only safe because of this.
#[test]
fn descriptors_do_not_depend_on_their_batch() {
    for name in ["l2rsi-cnn-v2.onnx", "l2rsi-cnn-v2-int8.onnx"] {
        descriptors_of(name);
    }
}

fn descriptors_of(name: &str) {
    use l2rsi::raster::synthetic::{city, CityParams};
    let model = common::root().join("models").join(name);
    let encoder = Encoder::load(&EncoderOptions {
        model,
        dylib: common::ort_dylib(),
        threads: 1,
        batch_size: 32,
        spin_wait: false,
    })
    .unwrap();
    let px = encoder.input_px();
    let raster = city(&CityParams { width_m: 600.0, height_m: 600.0, ..CityParams::default() });
    let params = l2rsi::submap::SubmapParams::default();
    let images: Vec<SemanticImage> = l2rsi::submap::grid_centres(&raster, &params)
        .iter()
        .take(64)
        .map(|c| l2rsi::submap::cut_submap(&raster, c.e, c.n, params.submap_m, px))
        .collect();
    assert!(images.len() >= 64, "{} submaps", images.len());
    let dim = encoder.dim();
    let alone: Vec<Vec<f32>> =
        images.iter().map(|i| encoder.embed(std::slice::from_ref(i)).unwrap()).collect();
    for (batch, offset) in [(8, 0), (8, 7), (32, 0), (32, 31), (33, 5)] {
        let got = encoder.embed(&images[offset..offset + batch]).unwrap();
        for (k, row) in got.chunks_exact(dim).enumerate() {
            assert!(
                row == alone[offset + k].as_slice(),
                "{name}: image {} in a batch of {batch} differs from alone",
                offset + k
            );
        }
    }
}

/// The encoder worker batches concurrent requests and hands each its own rows: 24 requests of
/// 1–3 BEVs at once get exactly what each would get alone, and a wrong-size BEV fails only its
/// own request.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_encoder_worker_batches_requests_without_mixing_them() {
    use l2rsi::app::embedder::Embedder;
    use l2rsi::raster::synthetic::{city, CityParams};
    use std::sync::Arc;
    let model = common::root().join("models/l2rsi-cnn-v2.onnx");
    let encoder = Arc::new(
        Encoder::load(&EncoderOptions {
            model,
            dylib: common::ort_dylib(),
            threads: 1,
            batch_size: 16,
            spin_wait: false,
        })
        .unwrap(),
    );
    let px = encoder.input_px();
    let raster = city(&CityParams { width_m: 600.0, height_m: 600.0, seed: 3, ..CityParams::default() });
    let params = l2rsi::submap::SubmapParams::default();
    let images: Vec<SemanticImage> = l2rsi::submap::grid_centres(&raster, &params)
        .iter()
        .take(48)
        .map(|c| l2rsi::submap::cut_submap(&raster, c.e, c.n, params.submap_m, px))
        .collect();
    let want = encoder.embed(&images).unwrap();
    let dim = encoder.dim();
    let embedder = Arc::new(Embedder::start(encoder, 16, std::time::Duration::from_millis(2), 64).unwrap());
    let mut tasks = Vec::new();
    let mut start = 0;
    for k in 0..24 {
        let n = 1 + k % 3;
        let (e, imgs) = (embedder.clone(), images[start..(start + n).min(images.len())].to_vec());
        let expected = want[start * dim..(start + imgs.len()) * dim].to_vec();
        tasks.push(tokio::spawn(async move { (e.embed(imgs).await.unwrap().descriptors, expected) }));
        start = (start + n) % (images.len() - 3);
    }
    let bad = embedder.embed(vec![SemanticImage::empty(px + 1, px + 1)]);
    for t in tasks {
        let (got, expected) = t.await.unwrap();
        assert!(got == expected, "a request got another request's descriptors");
    }
    let e = bad.await.err().expect("a wrong-size BEV is refused");
    assert_eq!(e.code, "image_size");
}

/// Every shipped int8 model (`NAME-int8.onnx`, made by `training/quantize.py`) loads through the
/// service's binding with the metadata of its fp32 source and gives descriptors within cosine
/// 0.99 of it on the source's parity images; its `.sha256` file matches.
#[test]
fn int8_models_stay_close_to_their_fp32_source() {
    let load = |model: &std::path::Path| {
        Encoder::load(&EncoderOptions {
            model: model.to_path_buf(),
            dylib: common::ort_dylib(),
            threads: 1,
            batch_size: 8,
            spin_wait: false,
        })
        .unwrap()
    };
    let mut checked = 0;
    for entry in std::fs::read_dir(common::root().join("models")).unwrap() {
        let path = entry.unwrap().path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
        let Some(source) = name.strip_suffix("-int8.onnx") else { continue };
        let sha_line = std::fs::read_to_string(path.with_file_name(format!("{name}.sha256"))).unwrap();
        assert_eq!(sha_line.split_whitespace().next(), Some(sha256_file(&path).unwrap().as_str()), "{name}");
        let (q, f) = (load(&path), load(&path.with_file_name(format!("{source}.onnx"))));
        assert_eq!(q.info().name, format!("{}-int8", f.info().name));
        assert_eq!((q.dim(), q.input_px()), (f.dim(), f.input_px()));
        let fixture: Value = serde_json::from_slice(
            &std::fs::read(path.with_file_name(format!("{source}.parity.json"))).unwrap(),
        )
        .unwrap();
        let px = f.input_px();
        let images: Vec<SemanticImage> = fixture["images_u8_base64"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| {
                let mut img = SemanticImage::empty(px, px);
                img.data = base64::engine::general_purpose::STANDARD.decode(b.as_str().unwrap()).unwrap();
                img
            })
            .collect();
        let (dq, df) = (q.embed(&images).unwrap(), f.embed(&images).unwrap());
        let dim = f.dim();
        let worst = dq
            .chunks_exact(dim)
            .zip(df.chunks_exact(dim))
            .map(|(a, b)| {
                let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
                let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
                dot / (norm(a) * norm(b))
            })
            .fold(1f32, f32::min);
        eprintln!("{name}: {} images, worst cosine to {source} = {worst:.5}", images.len());
        assert!(worst >= 0.99, "{name}: worst cosine {worst}");
        checked += 1;
    }
    assert!(checked >= 1, "no int8 model in models/");
}
