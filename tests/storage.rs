//! One storage suite, run against SQLite and PostgreSQL.

mod common;

use l2rsi::index::DescriptorMatrix;
use l2rsi::raster::Bounds;
use l2rsi::storage::{self, MapSubmaps, NewMap, RasterMeta, StorageError};
use l2rsi::submap::{SubmapCentre, SubmapParams};
use std::path::PathBuf;

fn new_map(name: &str, dim: usize) -> NewMap {
    NewMap {
        name: name.into(),
        epsg: 32632,
        bounds: Bounds { min_e: 500_000.0, min_n: 5_200_000.0, max_e: 501_000.0, max_n: 5_201_000.0 },
        raster: RasterMeta {
            source: "city.tif".into(),
            source_sha256: "ab".repeat(32),
            width: 2000,
            height: 2000,
            pixel_m: 0.5,
        },
        model_sha256: "cd".repeat(32),
        model_name: "baseline".into(),
        descriptor_dim: dim,
        input_px: 128,
        params: SubmapParams::default(),
        import_id: format!("imp-{name}"),
    }
}

fn submaps(n: usize, dim: usize, offset: f32) -> MapSubmaps {
    let centres = (0..n).map(|i| SubmapCentre { e: 500_040.0 + 20.0 * i as f64, n: 5_200_040.0 }).collect();
    let data = (0..n * dim).map(|i| offset + i as f32 * 0.25).collect();
    MapSubmaps { centres, descriptors: DescriptorMatrix::new(dim, data) }
}

async fn maps_round_trip(url: String, _dir: PathBuf) {
    let store = storage::connect(&url, 2).await.unwrap();
    store.migrate().await.unwrap();
    store.migrate().await.unwrap(); // idempotent
    assert!(store.list_maps().await.unwrap().is_empty());

    // 2,345 submaps: more than one INSERT batch.
    let rec = store.insert_map(&new_map("city", 8), &submaps(2345, 8, 0.0), &[], false).await.unwrap();
    assert_eq!(rec.submap_count, 2345);
    let got = store.get_map("city").await.unwrap().unwrap();
    assert_eq!(got, rec);
    let loaded = store.load_submaps(&got).await.unwrap();
    assert_eq!(loaded.centres.len(), 2345);
    assert_eq!(loaded.centres[7], SubmapCentre { e: 500_180.0, n: 5_200_040.0 });
    // Descriptors come back bit-exact from the little-endian blobs.
    assert_eq!(loaded.descriptors.row(2344), submaps(2345, 8, 0.0).descriptors.row(2344));

    // Same name without replace: conflict, and the stored map is untouched.
    let err = store.insert_map(&new_map("city", 8), &submaps(3, 8, 9.0), &[], false).await.unwrap_err();
    assert!(matches!(err, StorageError::Conflict(_)), "{err}");
    assert_eq!(store.get_map("city").await.unwrap().unwrap().submap_count, 2345);

    // Replace swaps the map atomically.
    let mut replacement = new_map("city", 8);
    replacement.import_id = "second".into();
    let rec2 = store.insert_map(&replacement, &submaps(3, 8, 9.0), &[], true).await.unwrap();
    assert_ne!(rec2.id, rec.id);
    let got = store.get_map("city").await.unwrap().unwrap();
    assert_eq!((got.submap_count, got.import_id.as_str()), (3, "second"));
    assert_eq!(store.load_submaps(&got).await.unwrap().descriptors.row(0)[0], 9.0);

    store.insert_map(&new_map("another", 4), &submaps(2, 4, 1.0), &[], false).await.unwrap();
    let names: Vec<String> = store.list_maps().await.unwrap().into_iter().map(|m| m.name).collect();
    assert_eq!(names, vec!["another".to_string(), "city".to_string()]);

    assert!(store.delete_map("city").await.unwrap());
    assert!(!store.delete_map("city").await.unwrap());
    assert!(store.get_map("city").await.unwrap().is_none());
    assert_eq!(store.list_maps().await.unwrap().len(), 1);
}

async fn inconsistent_input_is_refused(url: String, _dir: PathBuf) {
    let store = storage::connect(&url, 2).await.unwrap();
    store.migrate().await.unwrap();
    let mut bad = submaps(5, 8, 0.0);
    bad.centres.pop();
    assert!(matches!(
        store.insert_map(&new_map("bad", 8), &bad, &[], false).await,
        Err(StorageError::Corrupt(_))
    ));
    // Wrong dimension for the map.
    assert!(store.insert_map(&new_map("bad", 4), &submaps(5, 8, 0.0), &[], false).await.is_err());
    assert!(store.get_map("bad").await.unwrap().is_none(), "nothing half-written");
}

both_backends!(maps, maps_round_trip);
both_backends!(refusals, inconsistent_input_is_refused);

#[tokio::test]
async fn unknown_url_scheme_is_refused() {
    assert!(matches!(storage::connect("mysql://x", 1).await, Err(StorageError::BadUrl(_))));
}
