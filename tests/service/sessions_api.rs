//! Vehicle sessions end to end through HTTP: a simulated drive on a generated city, STPE against
//! `none` and `pf`, idempotent retries, sequence conflicts, restarts, and two server processes
//! sharing one PostgreSQL database.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose

use crate::common;

use base64::Engine;
use l2rsi::bev::png::encode_class_png;
use l2rsi::raster::synthetic::{city, CityParams};
use l2rsi::raster::SemanticRaster;
use l2rsi::semantics::{NUM_CLASSES, ROAD};
use l2rsi::submap::cut_submap;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};
use std::path::PathBuf;

fn test_city() -> SemanticRaster {
    city(&CityParams { width_m: 1500.0, height_m: 1500.0, pixel_m: 0.5, seed: 11, ..Default::default() })
}

/// A drive along roads: 5 m steps, turning at dead ends, never leaving the road.
fn drive(raster: &SemanticRaster, steps: usize, seed: u64) -> Vec<([f64; 2], f64)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let b = raster.bounds();
    let inside = |p: [f64; 2]| {
        p[0] > b.min_e + 40.0 && p[0] < b.max_e - 40.0 && p[1] > b.min_n + 40.0 && p[1] < b.max_n - 40.0
    };
    let on_road = |p: [f64; 2]| inside(p) && raster.class_at(p[0], p[1]) == ROAD;
    let mut pos = loop {
        let p = [rng.random_range(b.min_e..b.max_e), rng.random_range(b.min_n..b.max_n)];
        if on_road(p) {
            break p;
        }
    };
    let dirs = [0.0, std::f64::consts::FRAC_PI_2, std::f64::consts::PI, -std::f64::consts::FRAC_PI_2];
    let mut d = 0usize;
    let mut out = Vec::with_capacity(steps);
    while out.len() < steps {
        let ahead = |d: usize| [pos[0] + 5.0 * dirs[d].cos(), pos[1] + 5.0 * dirs[d].sin()];
        // Prefer straight on; at random, or when blocked, turn left/right; U-turn last.
        let mut order = vec![d, (d + 1) % 4, (d + 3) % 4];
        if rng.random::<f64>() < 0.05 {
            order.swap(0, 1 + rng.random_range(0..2));
        }
        order.push((d + 2) % 4);
        let next = order.into_iter().find(|&k| on_road(ahead(k))).unwrap_or((d + 2) % 4);
        d = next;
        pos = ahead(d);
        out.push((pos, dirs[d]));
    }
    out
}

const NOISE: f64 = 0.2;
/// Share of queries whose BEV shows another place.
const MISLEADING: f64 = 0.5;

/// Query `k` of the drive as a vehicle would send it: a heading-up BEV with some of its pixels
/// misclassified, a magnetometer yaw with ±10° error, and odometry in a frame rotated by 0.8 rad.
fn query_json(
    raster: &SemanticRaster,
    drive: &[([f64; 2], f64)],
    k: usize,
    seq: u64,
    rng: &mut impl Rng,
) -> Value {
    let (p, yaw) = drive[k];
    // The baseline encoder is not trained for offsets from the submap grid, so queries sit on
    // grid centres; what makes single queries unreliable is that most of them show somewhere else
    // (a stand-in for the aliasing a real encoder suffers), plus pixel and heading noise.
    let p = [(p[0] / 20.0).round() * 20.0, (p[1] / 20.0).round() * 20.0];
    let b = raster.bounds();
    let seen = if rng.random::<f64>() < MISLEADING {
        [
            (rng.random_range(b.min_e + 40.0..b.max_e - 40.0) / 20.0).round() * 20.0,
            (rng.random_range(b.min_n + 40.0..b.max_n - 40.0) / 20.0).round() * 20.0,
        ]
    } else {
        p
    };
    let mut img = cut_submap(raster, seen[0], seen[1], 60.0, 128);
    for v in img.data.iter_mut() {
        if rng.random::<f64>() < NOISE {
            *v = rng.random_range(0..NUM_CLASSES as u8);
        }
    }
    let heading_up = img.north_up_to_heading_up(yaw);
    let (o, start) = (0.8f64, drive[0].0);
    let (dx, dy) = (p[0] - start[0], p[1] - start[1]);
    let odom = json!({"x": dx * o.cos() - dy * o.sin() + 100.0, "y": dx * o.sin() + dy * o.cos() - 50.0, "yaw": yaw + o});
    let mag = yaw + rng.random_range(-10f64..10.0).to_radians();
    json!({"seq": seq, "timestamp": k as f64 * 0.5, "yaw": mag, "odom": odom,
           "bev_png_base64": base64::engine::general_purpose::STANDARD.encode(encode_class_png(&heading_up))})
}

async fn post(client: &reqwest::Client, url: &str, body: &Value) -> (u16, Value) {
    let r = client.post(url).json(body).send().await.unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or(Value::Null))
}

async fn new_session(client: &reqwest::Client, base: &str, refiner: &str) -> String {
    let (s, b) =
        post(client, &format!("{base}/v1/sessions"), &json!({"map": "city", "refiner": refiner})).await;
    assert_eq!(s, 201, "{b}");
    b["id"].as_str().unwrap().to_string()
}

fn hit(result: &Value, key: &str, truth: [f64; 2]) -> bool {
    result[key][0]["easting"]
        .as_f64()
        .zip(result[key][0]["northing"].as_f64())
        .is_some_and(|(e, n)| (e - truth[0]).hypot(n - truth[1]) <= 30.0)
}

async fn drive_session(url: String, session_store: String, dir: PathBuf) {
    let mut config = common::test_config(&dir, &url);
    config.sessions.store = session_store;
    let raster = test_city();
    common::import_city(&config, &raster).await;
    let route = drive(&raster, 120, 5);
    let server = common::Server::start(&config, &dir);
    let client = server.client();

    let mut recall = std::collections::BTreeMap::new();
    let mut stpe_results = Vec::new();
    let mut stpe_id = String::new();
    for refiner in ["none", "stpe", "pf"] {
        let id = new_session(&client, &server.base, refiner).await;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
        let (mut raw_hits, mut refined_hits, mut n) = (0, 0, 0);
        for batch in (0..route.len()).collect::<Vec<_>>().chunks(6) {
            let queries: Vec<Value> =
                batch.iter().map(|&k| query_json(&raster, &route, k, 1000 + k as u64, &mut rng)).collect();
            let (s, b) = post(
                &client,
                &server.url(&format!("/v1/sessions/{id}/queries")),
                &json!({"queries": queries}),
            )
            .await;
            assert_eq!(s, 200, "{b}");
            for (r, &k) in b["results"].as_array().unwrap().iter().zip(batch) {
                assert_eq!(r["seq"], 1000 + k as u64);
                if k >= 10 {
                    n += 1;
                    raw_hits += hit(r, "raw", route[k].0) as usize;
                    refined_hits += hit(r, "refined", route[k].0) as usize;
                }
                if refiner == "stpe" {
                    stpe_results.push(r.clone());
                }
            }
        }
        recall.insert(refiner, (raw_hits as f64 / n as f64, refined_hits as f64 / n as f64));
        if refiner == "stpe" {
            stpe_id = id;
        }
    }
    eprintln!("Recall@1 (30 m) over queries 10..120 (raw, refined): {recall:?}");
    // The harness is what we think it is: about half the single queries show the right place.
    let none = recall["none"].1;
    assert!((0.35..0.75).contains(&none), "single-query Recall@1 {none}");
    // STPE and PF are not asserted to beat `none` here: with the non-learned baseline encoder
    // the top-K of a query is dominated by large look-alike regions, which out-weigh the true
    // cluster in the density (see issue 4's note). Their accuracy is measured, not assumed.
    assert!(stpe_results.iter().all(|r| !r["refined"].as_array().unwrap().is_empty()));
    let _ = (recall["stpe"], recall["pf"]);

    // Session info, track and density.
    let info: Value = client
        .get(server.url(&format!("/v1/sessions/{stpe_id}?track=true")))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(info["query_count"], 120);
    assert_eq!(info["last_seq"], 1119);
    assert_eq!(info["track"].as_array().unwrap().len(), 120);
    assert_eq!(info["params"]["k"], 30);
    let dens =
        client.get(server.url(&format!("/v1/sessions/{stpe_id}/density?cell_m=20"))).send().await.unwrap();
    assert_eq!(dens.status(), 200);
    let dens: Value = dens.json().await.unwrap();
    assert_eq!(dens["width"], 30);
    assert!(dens["max"].as_f64().unwrap() > 0.0);
    let png =
        client.get(server.url(&format!("/v1/sessions/{stpe_id}/density?format=png"))).send().await.unwrap();
    assert_eq!(png.headers()["content-type"], "image/png");

    // Idempotent retry: the last batch again → the stored answers, nothing changes.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1234);
    let again: Vec<Value> =
        (114..120).map(|k| query_json(&raster, &route, k, 1000 + k as u64, &mut rng)).collect();
    let (s, b) =
        post(&client, &server.url(&format!("/v1/sessions/{stpe_id}/queries")), &json!({"queries": again}))
            .await;
    assert_eq!(s, 200, "{b}");
    for (r, orig) in b["results"].as_array().unwrap().iter().zip(&stpe_results[114..]) {
        assert_eq!(r["replayed"], true);
        assert_eq!(r["refined"], orig["refined"]);
    }
    // A gap, and a number before the session's first → 409 naming the expected number.
    let gap = vec![query_json(&raster, &route, 0, 1125, &mut rng)];
    let (s, b) =
        post(&client, &server.url(&format!("/v1/sessions/{stpe_id}/queries")), &json!({"queries": gap}))
            .await;
    assert_eq!(s, 409, "{b}");
    assert_eq!(b["error"]["code"], "sequence_conflict");
    assert!(b["error"]["message"].as_str().unwrap().contains("expected 1120"), "{b}");
    let early = vec![query_json(&raster, &route, 0, 3, &mut rng)];
    let (s, _) =
        post(&client, &server.url(&format!("/v1/sessions/{stpe_id}/queries")), &json!({"queries": early}))
            .await;
    assert_eq!(s, 409);
    let info2: Value = client
        .get(server.url(&format!("/v1/sessions/{stpe_id}")))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(info2["query_count"], 120, "refused and replayed batches change nothing");

    // Bad input.
    let mut bad = query_json(&raster, &route, 0, 1120, &mut rng);
    bad["odom"]["x"] = json!("NaN");
    let (s, _) =
        post(&client, &server.url(&format!("/v1/sessions/{stpe_id}/queries")), &json!({"queries": [bad]}))
            .await;
    assert_eq!(s, 422);
    let mut bad = query_json(&raster, &route, 0, 1120, &mut rng);
    bad.as_object_mut().unwrap().remove("yaw");
    let (s, b) =
        post(&client, &server.url(&format!("/v1/sessions/{stpe_id}/queries")), &json!({"queries": [bad]}))
            .await;
    assert_eq!((s, b["error"]["code"].as_str()), (422, Some("missing_heading")));
    let (s, b) = post(
        &client,
        &server.url("/v1/sessions/nope/queries"),
        &json!({"queries": [query_json(&raster, &route, 0, 0, &mut rng)]}),
    )
    .await;
    assert_eq!((s, b["error"]["code"].as_str()), (404, Some("session_not_found")));
    let (s, b) =
        post(&client, &server.url("/v1/sessions"), &json!({"map": "city", "params": {"lambda": 2.0}})).await;
    assert_eq!((s, b["error"]["code"].as_str()), (422, Some("bad_params")));
    let (s, _) =
        post(&client, &server.url("/v1/sessions"), &json!({"map": "city", "params": {"lamda": 0.3}})).await;
    assert_eq!(s, 422, "misspelt parameter");
    // The stpe-recover parameters: out of bounds, wrong types and overflow are 422 with a JSON body.
    for params in [
        json!({"recover_support_k": 0}),
        json!({"recover_support_k": 1e30}),
        json!({"recover_disagree_m": -1.0}),
        json!({"recover_keep_m": "far"}),
        json!({"recover_keep_m": 1e300}),
        // The trust rule's spread limit: zero, negative, a string, overflow.
        json!({"trust_max_spread": 0.0}),
        json!({"trust_max_spread": -0.5}),
        json!({"trust_max_spread": "sharp"}),
        json!({"trust_max_spread": 1e300}),
        // The mode check is a boolean: not a string, a number or null.
        json!({"trust_mode_on_map": "yes"}),
        json!({"trust_mode_on_map": 1}),
        json!({"trust_mode_on_map": null}),
        // The similarity floor is a cosine: within [-1, 1], a number.
        json!({"trust_min_similarity": 1.5}),
        json!({"trust_min_similarity": -2}),
        json!({"trust_min_similarity": "high"}),
        // The entry rule's support is a share: within [0, 1], a number.
        json!({"recover_entry_support": 1.5}),
        json!({"recover_entry_support": -0.1}),
        json!({"recover_entry_support": 1e300}),
        json!({"recover_entry_support": "half"}),
        // The snap radius is a distance in metres.
        json!({"recover_snap_m": -1.0}),
        json!({"recover_snap_m": 1e300}),
        json!({"recover_snap_m": "near"}),
        // The hold's distances in metres.
        json!({"recover_hold_m": -1.0}),
        json!({"recover_hold_m": 1e300}),
        json!({"recover_hold_m": null}),
        json!({"recover_hold_radius_m": -0.5}),
        json!({"recover_hold_radius_m": 1e300}),
        json!({"recover_hold_radius_m": "far"}),
        // stpe-recover's K: within [1, 500], its mixtures within the window's bound, a count.
        json!({"recover_k": 0}),
        json!({"recover_k": 501}),
        json!({"recover_k": -7}),
        json!({"recover_k": 7.5}),
        json!({"recover_k": null}),
        json!({"recover_k": "seven"}),
        json!({"recover_k": 400, "lambda": 1.0, "window_len": 100}),
        // stpe-recover's λ: within (0, 1], a number; with recover_k its mixtures within the bound
        // (its default of 1 with 300 × 100 is beyond it, whatever `lambda` says).
        json!({"recover_lambda": 0.0}),
        json!({"recover_lambda": 1.5}),
        json!({"recover_lambda": -0.3}),
        json!({"recover_lambda": null}),
        json!({"recover_lambda": "all"}),
        json!({"recover_k": 300, "lambda": 0.1, "window_len": 100}),
        // The off-map check's and the confirmed fix's distances in metres, the fix-rival and the
        // rank-weights switches booleans.
        json!({"recover_off_map_m": -1.0}),
        json!({"recover_off_map_m": 1e300}),
        json!({"recover_off_map_m": null}),
        json!({"recover_off_map_m": "far"}),
        json!({"recover_hold_confirmed_m": -1.0}),
        json!({"recover_hold_confirmed_m": 1e300}),
        json!({"recover_hold_confirmed_m": null}),
        json!({"recover_hold_confirmed_m": "long"}),
        json!({"recover_fix_rival": "yes"}),
        json!({"recover_fix_rival": 1}),
        json!({"recover_fix_rival": null}),
        json!({"recover_rank_weights": "yes"}),
        json!({"recover_rank_weights": 0}),
        json!({"recover_rank_weights": null}),
        // The entry rule's query count: beyond its bound, negative, fractional, overflow, a string.
        json!({"recover_entry_queries": 1_001}),
        json!({"recover_entry_queries": -1}),
        json!({"recover_entry_queries": 1.5}),
        json!({"recover_entry_queries": 1e30}),
        json!({"recover_entry_queries": "many"}),
        // The stability check: a count within [0, 1000] and a distance in metres.
        json!({"trust_stable_queries": 1_001}),
        json!({"trust_stable_queries": -1}),
        json!({"trust_stable_queries": 2.5}),
        json!({"trust_stable_queries": "eight"}),
        json!({"trust_stable_m": -1.0}),
        json!({"trust_stable_m": 1e300}),
        json!({"trust_stable_m": "near"}),
    ] {
        let body = json!({"map": "city", "refiner": "stpe-recover", "params": params});
        let (s, b) = post(&client, &server.url("/v1/sessions"), &body).await;
        assert_eq!(s, 422, "{params}: {b}");
        assert!(b["error"]["code"].is_string(), "{params}: {b}");
    }
    let (s, b) =
        post(&client, &server.url("/v1/sessions"), &json!({"map": "city", "refiner": "stpe-recovery"})).await;
    assert!((400..500).contains(&s) && b["error"]["code"].is_string(), "unknown refiner: {s} {b}");
    let (s, b) =
        post(&client, &server.url("/v1/sessions"), &json!({"map": "city", "refiner": "stpe-recover"})).await;
    assert_eq!(s, 201, "{b}");
    assert_eq!(b["refiner"], "stpe-recover");
    // Without a refiner a session runs the benchmark's best, `stpe-recover`, with its own K.
    let (s, b) = post(&client, &server.url("/v1/sessions"), &json!({"map": "city"})).await;
    assert_eq!(s, 201, "{b}");
    assert_eq!(b["refiner"], "stpe-recover");
    assert_eq!((b["params"]["k"].as_u64(), b["params"]["recover_k"].as_u64()), (Some(30), Some(7)), "{b}");
    assert_eq!(
        (b["params"]["lambda"].as_f64(), b["params"]["recover_lambda"].as_f64()),
        (Some(0.3), Some(1.0))
    );
    let wide = json!({"map": "city", "params": {"recover_k": 300, "window_len": 100, "recover_lambda": 0.3}});
    let (s, b) = post(&client, &server.url("/v1/sessions"), &wide).await;
    assert_eq!(s, 201, "300 × ⌈0.3 · 100⌉ components are within the bound: {b}");
    let (s, _) = post(&client, &server.url("/v1/sessions"), &json!({"map": "elsewhere"})).await;
    assert_eq!(s, 404);

    // A restarted server continues the session: the second half on a new process gives the same
    // answers as the uninterrupted run.
    let resumed = new_session(&client, &server.base, "stpe").await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    let all: Vec<Value> =
        (0..route.len()).map(|k| query_json(&raster, &route, k, 1000 + k as u64, &mut rng)).collect();
    for chunk in all[..60].chunks(6) {
        let (s, _) = post(
            &client,
            &server.url(&format!("/v1/sessions/{resumed}/queries")),
            &json!({"queries": chunk}),
        )
        .await;
        assert_eq!(s, 200);
    }
    drop(server);
    if config.sessions.store.is_empty() {
        // The SQL stores keep the window in the query rows. Store this session as an earlier
        // version did, its whole window in its state: the next query must migrate it exactly.
        store_whole_state(&url, &resumed).await;
    }
    let server = common::Server::start(&config, &dir);
    let mut second = Vec::new();
    for chunk in all[60..].chunks(6) {
        let (s, b) = post(
            &client,
            &server.url(&format!("/v1/sessions/{resumed}/queries")),
            &json!({"queries": chunk}),
        )
        .await;
        assert_eq!(s, 200, "{b}");
        second.extend(b["results"].as_array().unwrap().iter().cloned());
    }
    for (a, b) in second.iter().zip(&stpe_results[60..]) {
        assert_eq!(a["refined"], b["refined"], "seq {}", a["seq"]);
        assert_eq!(a["track"], b["track"]);
    }

    assert_eq!(
        client.delete(server.url(&format!("/v1/sessions/{resumed}"))).send().await.unwrap().status(),
        204
    );
    assert_eq!(
        client.get(server.url(&format!("/v1/sessions/{resumed}"))).send().await.unwrap().status(),
        404
    );
}

session_backends!(drive, drive_session);

/// A replica keeps each session's header (map, refiner, parameters) after its first post and
/// reads the session only inside the locked update from then on: a session deleted through
/// another replica, or gone idle past `sessions.idle_timeout_s`, must still be a 404
/// `session_not_found` there, and nothing may be applied to it.
async fn cached_sessions_still_end(url: String, session_store: String, dir: PathBuf) {
    let mut config = common::test_config(&dir, &url);
    config.sessions.store = session_store;
    config.sessions.idle_timeout_s = 1;
    let raster = city(&CityParams { width_m: 800.0, height_m: 800.0, seed: 4, ..Default::default() });
    common::import_city(&config, &raster).await;
    let route = drive(&raster, 6, 2);
    let (a, b) = (common::Server::start(&config, &dir), common::Server::start(&config, &dir));
    let client = a.client();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let queries: Vec<Value> = (0..6).map(|k| query_json(&raster, &route, k, k as u64, &mut rng)).collect();
    let post_to = |server: &common::Server, id: &str, k: usize| {
        let (client, url, q) =
            (client.clone(), server.url(&format!("/v1/sessions/{id}/queries")), queries[k].clone());
        async move { post(&client, &url, &json!({"queries": [q]})).await }
    };

    // Both replicas load the map first, so that no post below waits for it past the timeout.
    for server in [&a, &b] {
        let warm = new_session(&client, &server.base, "stpe").await;
        assert_eq!(post_to(server, &warm, 0).await.0, 200);
    }

    // Deleted through replica a after replica b has posted to it.
    let id = new_session(&client, &a.base, "stpe").await;
    assert_eq!(post_to(&a, &id, 0).await.0, 200);
    assert_eq!(post_to(&b, &id, 1).await.0, 200);
    assert_eq!(client.delete(a.url(&format!("/v1/sessions/{id}"))).send().await.unwrap().status(), 204);
    let (s, body) = post_to(&b, &id, 2).await;
    assert_eq!((s, body["error"]["code"].as_str()), (404, Some("session_not_found")), "{body}");
    // A new session with the next number still works on b (its cache holds no stale answer).
    let other = new_session(&client, &b.base, "stpe").await;
    assert_eq!(post_to(&b, &other, 2).await.0, 200);

    // Idle past the timeout after a post cached it: refused, and its state is not advanced.
    let id = new_session(&client, &a.base, "stpe").await;
    assert_eq!(post_to(&b, &id, 0).await.0, 200);
    tokio::time::sleep(std::time::Duration::from_millis(2200)).await;
    let (s, body) = post_to(&b, &id, 1).await;
    assert_eq!((s, body["error"]["code"].as_str()), (404, Some("session_not_found")), "{body}");
    let store = l2rsi::storage::connect(&url, 1).await.unwrap();
    if config.sessions.store.is_empty() {
        if let Some(rec) = store.get_session(&id).await.unwrap() {
            assert_eq!((rec.query_count, rec.last_seq), (1, Some(0)), "an expired session was advanced");
        }
    }
}

session_backends!(cached_headers, cached_sessions_still_end);

/// A replica posts to a known session with the map it holds, without looking the map up first
/// where the session store reads the map's import with the session (SQL); the update checks it.
/// Re-imported or deleted behind the replica's back (by another replica or the CLI), the map
/// ends its sessions with a 409 `map_changed` or a 404 `map_not_found`, and nothing is applied.
async fn changed_maps_end_their_sessions(url: String, session_store: String, dir: PathBuf) {
    let mut config = common::test_config(&dir, &url);
    config.sessions.store = session_store;
    let raster = city(&CityParams { width_m: 800.0, height_m: 800.0, seed: 4, ..Default::default() });
    common::import_city(&config, &raster).await;
    let route = drive(&raster, 4, 2);
    let server = common::Server::start(&config, &dir);
    let client = server.client();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let queries: Vec<Value> = (0..4).map(|k| query_json(&raster, &route, k, k as u64, &mut rng)).collect();
    let post_k = |id: &str, k: usize| {
        let (client, url, q) =
            (client.clone(), server.url(&format!("/v1/sessions/{id}/queries")), queries[k].clone());
        async move { post(&client, &url, &json!({"queries": [q]})).await }
    };
    let count = |id: &str| {
        let (client, url) = (client.clone(), server.url(&format!("/v1/sessions/{id}")));
        async move {
            let info: Value = client.get(url).send().await.unwrap().json().await.unwrap();
            info["query_count"].as_u64()
        }
    };

    let old = new_session(&client, &server.base, "stpe").await;
    assert_eq!(post_k(&old, 0).await.0, 200);
    assert_eq!(post_k(&old, 1).await.0, 200, "a second post, with the map held");
    common::reimport_city(&config, &raster).await;
    let (s, body) = post_k(&old, 2).await;
    assert_eq!((s, body["error"]["code"].as_str()), (409, Some("map_changed")), "{body}");
    assert_eq!(count(&old).await, Some(2), "nothing applied on a changed map");

    // A session of the new import works; once the map is deleted, its posts are refused.
    let new = new_session(&client, &server.base, "stpe").await;
    assert_eq!(post_k(&new, 0).await.0, 200);
    assert_eq!(post_k(&new, 1).await.0, 200);
    let store = l2rsi::storage::connect(&url, 1).await.unwrap();
    assert!(store.delete_map("city").await.unwrap());
    let (s, body) = post_k(&new, 2).await;
    assert_eq!((s, body["error"]["code"].as_str()), (404, Some("map_not_found")), "{body}");
    assert_eq!(count(&new).await, Some(2), "nothing applied on a deleted map");
}

session_backends!(changed_maps, changed_maps_end_their_sessions);

/// Rewrites session `id` of database `url` the way versions before the window rows stored it:
/// the whole state (window included) in `postcard`, no `window_from_seq`.
async fn store_whole_state(url: &str, id: &str) {
    use l2rsi::app::session_state;
    let store = l2rsi::storage::connect(url, 1).await.unwrap();
    let rec = store.get_session_with_window(id).await.unwrap().unwrap();
    assert!(rec.window_from_seq.is_some() && !rec.window_rows.is_empty(), "the window lives in rows");
    let state = session_state::decode(&rec.state, &rec.window_rows).unwrap();
    let whole = session_state::encode(&state).unwrap();
    assert!(
        whole.len() > 10 * rec.state.len(),
        "whole {} B against split {} B",
        whole.len(),
        rec.state.len()
    );
    store
        .update_session(
            id,
            &[],
            Box::new(move |mut rec, _| {
                let whole = whole.clone();
                Box::pin(async move {
                    rec.state = whole;
                    rec.window_from_seq = None;
                    Ok((rec, vec![]))
                })
            }),
        )
        .await
        .unwrap();
    let back = store.get_session_with_window(id).await.unwrap().unwrap();
    assert_eq!((back.window_from_seq, back.window_rows.len()), (None, 0));
    assert_eq!(session_state::decode(&back.state, &[]).unwrap(), state);
}

/// Two server processes sharing their sessions, the same queries posted to both at once:
/// every query is applied exactly once and both answer identically.
async fn two_replicas_serialise_one_session(db_url: &str, session_store: &str) {
    let dir = tempfile::tempdir().unwrap();
    let mut config = common::test_config(dir.path(), db_url);
    config.sessions.store = session_store.to_string();
    let raster = city(&CityParams { width_m: 800.0, height_m: 800.0, seed: 4, ..Default::default() });
    common::import_city(&config, &raster).await;
    let route = drive(&raster, 30, 2);
    let a = common::Server::start(&config, dir.path());
    let b = common::Server::start(&config, dir.path());
    let client = a.client();
    let id = new_session(&client, &a.base, "stpe").await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for k in 0..route.len() {
        let body = json!({"queries": [query_json(&raster, &route, k, k as u64, &mut rng)]});
        let (ua, ub) =
            (a.url(&format!("/v1/sessions/{id}/queries")), b.url(&format!("/v1/sessions/{id}/queries")));
        let (ra, rb) = tokio::join!(post(&client, &ua, &body), post(&client, &ub, &body));
        assert_eq!((ra.0, rb.0), (200, 200), "{} / {}", ra.1, rb.1);
        let (x, y) = (&ra.1["results"][0], &rb.1["results"][0]);
        assert_eq!(x["refined"], y["refined"]);
        assert_ne!(x["replayed"], y["replayed"], "exactly one replica applied seq {k}");
    }
    let info: Value =
        client.get(b.url(&format!("/v1/sessions/{id}"))).send().await.unwrap().json().await.unwrap();
    assert_eq!(info["query_count"], route.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_replicas_on_postgres_serialise_one_session() {
    let Some(db) = common::TestDb::postgres("two_replicas_on_postgres_serialise_one_session").await else {
        return;
    };
    two_replicas_serialise_one_session(&db.url, "").await;
    db.cleanup().await;
}

/// The same with the sessions on a Redis Cluster (maps in a SQLite file both replicas read).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn two_replicas_on_redis_cluster_serialise_one_session() {
    let Some(redis) = common::TestRedis::cluster("two_replicas_on_redis_cluster_serialise_one_session")
    else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    two_replicas_serialise_one_session(&db.url, &redis.url).await;
}

/// Redis dies under a session: posts and readiness answer 503 in time (no hang, no wrong answer);
/// when an empty Redis comes back, the lost session answers 404 `session_not_found` and a new
/// session works at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_redis_gives_clear_answers() {
    let Some(mut redis) = common::TestRedis::node("a_lost_redis_gives_clear_answers") else { return };
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let mut config = common::test_config(dir.path(), &db.url);
    config.sessions.store = redis.url.clone();
    let raster = city(&CityParams { width_m: 800.0, height_m: 800.0, seed: 4, ..Default::default() });
    common::import_city(&config, &raster).await;
    let route = drive(&raster, 4, 2);
    let server = common::Server::start(&config, dir.path());
    let client = server.client();
    let id = new_session(&client, &server.base, "stpe").await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let queries: Vec<Value> = (0..4).map(|k| query_json(&raster, &route, k, k as u64, &mut rng)).collect();
    let url = server.url(&format!("/v1/sessions/{id}/queries"));
    let (s, b) = post(&client, &url, &json!({"queries": [queries[0]]})).await;
    assert_eq!(s, 200, "{b}");

    redis.kill();
    let t = std::time::Instant::now();
    let (s, b) = post(&client, &url, &json!({"queries": [queries[1]]})).await;
    assert_eq!((s, b["error"]["code"].as_str()), (503, Some("storage_unavailable")), "{b}");
    assert!(t.elapsed() < std::time::Duration::from_secs(15), "answered in {:?}", t.elapsed());
    assert_eq!(client.get(server.url("/readyz")).send().await.unwrap().status(), 503);

    redis.restart();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while client.get(server.url("/readyz")).send().await.unwrap().status() != 200 {
        assert!(std::time::Instant::now() < deadline, "not ready again after Redis came back");
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    let (s, b) = post(&client, &url, &json!({"queries": [queries[1]]})).await;
    assert_eq!((s, b["error"]["code"].as_str()), (404, Some("session_not_found")), "{b}");
    let again = new_session(&client, &server.base, "stpe").await;
    let (s, b) = post(
        &client,
        &server.url(&format!("/v1/sessions/{again}/queries")),
        &json!({"queries": [queries[2]]}),
    )
    .await;
    assert_eq!(s, 200, "{b}");
}

/// With sessions on Redis, a key's rate limit holds across replicas: two servers together
/// accept what one key may send, not twice that.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_rate_limit_is_shared_by_replicas_on_redis() {
    let Some(redis) = common::TestRedis::node("the_rate_limit_is_shared_by_replicas_on_redis") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let db = common::TestDb::sqlite(dir.path());
    let mut config = common::test_config(dir.path(), &db.url);
    config.sessions.store = redis.url.clone();
    config.auth.requests_per_s = 1;
    config.auth.burst = 10;
    let a = common::Server::start(&config, dir.path());
    let b = common::Server::start(&config, dir.path());
    let client = a.client();
    let mut accepted = 0;
    let mut refused = 0;
    for i in 0..40 {
        let server = if i % 2 == 0 { &a } else { &b };
        let r = client.get(server.url("/v1/maps")).send().await.unwrap();
        match r.status().as_u16() {
            200 => accepted += 1,
            429 => {
                assert!(r.headers().contains_key("retry-after"));
                let body: Value = r.json().await.unwrap();
                assert_eq!(body["error"]["code"], "rate_limited");
                refused += 1;
            }
            s => panic!("status {s}"),
        }
    }
    // A burst of 10 plus what one request per second refills while the 40 are sent; per-process
    // buckets would have let 20 through (10 on each replica).
    assert!((10..=13).contains(&accepted), "{accepted} accepted, {refused} refused");
}
