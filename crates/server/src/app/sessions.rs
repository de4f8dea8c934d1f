//! Vehicle sessions: a stream of queries re-ranked by STPE (or PF, or none). The session's state
//! lives in the database and is read, advanced and written by one atomic update per batch
//! (`SessionStore::update_session`), so retries are idempotent and concurrent posts — in one
//! process or several sharing a PostgreSQL database — apply each query once with no lost update.

use super::localize::{rank_hits, RankedSubmap, StageTimings};
use super::query::{self, Parts};
use super::session_headers::SessionHeader;
use super::{AppError, LoadedMap, Service};
use crate::storage::{now_ms, MapImportNow, QueryRow, SessionRecord, StorageError};
use l2rsi_core::bev::SemanticImage;
use l2rsi_core::refine::{self, Candidate, OdomPose, QueryInput, RefineParams, Refiner, SessionState};
use rand::RngCore;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;
use utoipa::ToSchema;

/// Body of `POST /v1/sessions`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    /// Map to localise on.
    pub map: String,
    /// `stpe-recover` (default: the benchmark's best), `stpe` (the paper's method, SPEC §5), `pf`
    /// or `none`.
    pub refiner: Option<Refiner>,
    /// Refinement parameters (SPEC §5); missing ones take their defaults, unknown ones are refused.
    #[schema(value_type = Option<RefineParams>)]
    pub params: Option<serde_json::Value>,
}

/// A session as the API shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionInfo {
    pub id: String,
    pub map: String,
    pub refiner: Refiner,
    /// The effective parameters (defaults filled in).
    pub params: RefineParams,
    pub query_count: u64,
    pub last_seq: Option<u64>,
    pub created_at_ms: i64,
    pub updated_at_ms: i64,
    /// Dead-reckoned track `[seq, x, y]` (metres, ENU, origin at the first query); with `?track=true`.
    pub track: Option<Vec<[f64; 3]>>,
    /// Answer to the last query.
    pub last: Option<QueryResult>,
}

/// Odometry pose of `base_link` in the vehicle's `odom` frame (REP-105): metres, radians.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct OdomIn {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// One query after parsing: a north-up BEV at the encoder's size plus its motion data.
pub struct PreparedQuery {
    pub seq: u64,
    pub timestamp: Option<f64>,
    pub mag_yaw: f64,
    pub odom: OdomPose,
    pub bev: SemanticImage,
    pub bev_ms: f64,
    /// Ground truth in the map CRS, when the client knows it.
    pub truth: Option<TruthIn>,
}

/// A ground-truth position a test vehicle may send (RTK-GNSS, a simulator): stored with the
/// answer and shown on the dashboard with the error to the estimate; never used to localise.
#[derive(Debug, Clone, Copy, Deserialize, Serialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TruthIn {
    /// Map CRS, metres.
    pub easting: f64,
    pub northing: f64,
}

/// A refined submap in an answer.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RefinedSubmap {
    pub rank: usize,
    pub submap: u32,
    pub easting: f64,
    pub northing: f64,
    pub lon: f64,
    pub lat: f64,
    /// STPE: mean density over the submap's square (eq. 10); PF: particles within R; none: similarity.
    pub score: f64,
    /// Share of the probability over all scored submaps (STPE, PF).
    pub share: Option<f64>,
    /// Descriptor similarity, when the submap is among this query's candidates.
    pub similarity: Option<f32>,
}

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct EstimateOut {
    pub easting: f64,
    pub northing: f64,
    pub lon: f64,
    pub lat: f64,
    /// 2×2 covariance (m²) in the map CRS.
    pub cov: [[f64; 2]; 2],
    /// √ of the covariance's largest eigenvalue (m): the spread along the worst axis.
    pub sigma_major_m: f64,
}

/// The answer to one query of a batch.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct QueryResult {
    pub seq: u64,
    pub timestamp: Option<f64>,
    /// Top-N by descriptor similarity.
    pub raw: Vec<RankedSubmap>,
    /// Top-N after refinement.
    pub refined: Vec<RefinedSubmap>,
    pub estimate: Option<EstimateOut>,
    /// False while the estimate cannot be trusted yet (too few queries in the window, or no clear winner).
    pub trusted: bool,
    /// Top score over the best rival's more than 2r away.
    pub margin: Option<f64>,
    /// Dead-reckoned track position (m, ENU, origin at the first query).
    pub track: [f64; 2],
    pub theta_align: f64,
    pub window_queries: usize,
    pub used_queries: usize,
    pub particles: usize,
    pub timings: StageTimings,
    /// The ground truth sent with the query, if any.
    #[serde(default)]
    pub truth: Option<TruthIn>,
    /// Distance from the estimate to the truth (m), when both exist.
    #[serde(default)]
    pub error_m: Option<f64>,
    /// True when this answer is the stored one of a re-sent sequence number.
    #[serde(default)]
    pub replayed: bool,
}

/// A session as the dashboard's list shows it.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionSummary {
    pub id: String,
    pub map: String,
    pub refiner: String,
    pub query_count: u64,
    pub last_seq: Option<u64>,
    pub created_at_ms: i64,
    pub updated_at_ms: i64,
    pub trusted: bool,
    pub estimate: Option<EstimateOut>,
    /// Distance of the last estimate to the truth the vehicle sent, if it sent one.
    pub error_m: Option<f64>,
}

fn rejected(e: AppError) -> Box<dyn std::error::Error + Send + Sync> {
    Box::new(e)
}

fn from_storage(e: StorageError) -> AppError {
    match e {
        StorageError::Rejected(inner) => match inner.downcast::<AppError>() {
            Ok(app) => *app,
            Err(other) => AppError::internal(other.to_string()),
        },
        StorageError::NotFound(m) => AppError::not_found("session_not_found", m),
        other => AppError::from(other),
    }
}

fn session_gone(id: &str) -> AppError {
    AppError::not_found("session_not_found", format!("no session {id:?} (unknown or expired)"))
}

pub fn new_session_id() -> String {
    let mut bytes = [0u8; 24];
    rand::rng().fill_bytes(&mut bytes);
    hex::encode(bytes)
}

fn to_refined(map: &LoadedMap, ranking: &[refine::RankedSubmap]) -> Vec<RefinedSubmap> {
    ranking
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let (lon, lat) = map.crs.to_lon_lat(r.centre[0], r.centre[1]).unwrap_or((f64::NAN, f64::NAN));
            RefinedSubmap {
                rank: i + 1,
                submap: r.submap,
                easting: r.centre[0],
                northing: r.centre[1],
                lon,
                lat,
                score: r.score,
                share: r.share,
                similarity: r.similarity,
            }
        })
        .collect()
}

fn to_estimate(map: &LoadedMap, e: &refine::Estimate) -> EstimateOut {
    // The spread along the worst axis: √ of the covariance's largest eigenvalue.
    let lmax = nalgebra::Matrix2::from(e.cov).symmetric_eigenvalues().max().max(0.0);
    let (lon, lat) = map.crs.to_lon_lat(e.position[0], e.position[1]).unwrap_or((f64::NAN, f64::NAN));
    EstimateOut {
        easting: e.position[0],
        northing: e.position[1],
        lon,
        lat,
        cov: e.cov,
        sigma_major_m: lmax.sqrt(),
    }
}

impl Service {
    fn session_idle_ms(&self) -> i64 {
        (self.config.sessions.idle_timeout_s as i64).saturating_mul(1000)
    }

    /// The session `id` unless missing or idle past its expiry (without its window rows).
    pub async fn session(&self, id: &str) -> Result<SessionRecord, AppError> {
        self.live_session(self.sessions.get_session(id).await?, id)
    }

    /// [`Self::session`] with its window rows, to decode its state.
    pub async fn session_with_window(&self, id: &str) -> Result<SessionRecord, AppError> {
        self.live_session(self.sessions.get_session_with_window(id).await?, id)
    }

    fn live_session(&self, rec: Option<SessionRecord>, id: &str) -> Result<SessionRecord, AppError> {
        match rec {
            Some(r) if now_ms() - r.updated_at_ms <= self.session_idle_ms() => Ok(r),
            _ => Err(session_gone(id)),
        }
    }

    pub async fn create_session(&self, req: CreateSession) -> Result<SessionInfo, AppError> {
        let map = self.maps.get(&self.store, &self.encoder, &req.map).await?;
        let refiner = req.refiner.unwrap_or(Refiner::StpeRecover);
        let params: RefineParams = match req.params {
            Some(v) => serde_json::from_value(v)
                .map_err(|e| AppError::unprocessable("bad_params", format!("refinement parameters: {e}")))?,
            None => RefineParams::default(),
        };
        params.validate().map_err(|e| AppError::unprocessable("bad_params", e.to_string()))?;
        let state = SessionState::new(refiner, rand::rng().next_u64());
        let now = now_ms();
        let rec = SessionRecord {
            id: new_session_id(),
            map_name: map.record.name.clone(),
            map_import_id: map.record.import_id.clone(),
            refiner: refiner.to_string(),
            params: serde_json::to_string(&params).map_err(|e| AppError::internal(e.to_string()))?,
            state: super::session_state::encode(&state)?,
            window_from_seq: None,
            window_rows: Vec::new(),
            last_seq: None,
            query_count: 0,
            last_result: None,
            created_at_ms: now,
            updated_at_ms: now,
            map_import_now: Default::default(),
        };
        self.sessions.create_session(&rec).await?;
        session_info(&rec, None)
    }

    pub async fn session_info(&self, id: &str, with_track: bool) -> Result<SessionInfo, AppError> {
        let rec = self.session(id).await?;
        let track = if with_track {
            Some(
                self.sessions
                    .session_track(id)
                    .await?
                    .into_iter()
                    .map(|(s, p)| [s as f64, p[0], p[1]])
                    .collect(),
            )
        } else {
            None
        };
        session_info(&rec, track)
    }

    /// The session's dead-reckoned track placed on the map at its last estimate, as
    /// `(seq, lon, lat)`: the track's shape is the vehicle's odometry, its position the estimate
    /// (as the dashboard draws it). `None` without a track or an estimate.
    pub async fn track_on_map(&self, info: &SessionInfo) -> Result<Option<Vec<(u64, f64, f64)>>, AppError> {
        let (Some(track), Some(last)) = (&info.track, &info.last) else { return Ok(None) };
        let (Some(estimate), Some(anchor)) = (&last.estimate, track.iter().find(|p| p[0] as u64 == last.seq))
        else {
            return Ok(None);
        };
        let crs = l2rsi_core::geo::UtmCrs::from_epsg(self.map_record(&info.map).await?.epsg)
            .map_err(|e| AppError::internal(format!("the map's CRS: {e}")))?;
        let (de, dn) = (estimate.easting - anchor[1], estimate.northing - anchor[2]);
        let placed = track
            .iter()
            .filter_map(|p| {
                crs.to_lon_lat(p[1] + de, p[2] + dn).ok().map(|(lon, lat)| (p[0] as u64, lon, lat))
            })
            .collect();
        Ok(Some(placed))
    }

    /// Live sessions of a map, most recently updated first.
    pub async fn map_sessions(&self, map: &str, limit: u32) -> Result<Vec<SessionSummary>, AppError> {
        self.map_record(map).await?;
        let live_since = now_ms() - self.session_idle_ms();
        let records = self.sessions.list_sessions(map, limit.clamp(1, 1000)).await?;
        Ok(records
            .into_iter()
            .filter(|r| r.updated_at_ms >= live_since)
            .map(|r| {
                let last: Option<QueryResult> =
                    r.last_result.as_deref().and_then(|s| serde_json::from_str(s).ok());
                SessionSummary {
                    id: r.id,
                    map: r.map_name,
                    refiner: r.refiner,
                    query_count: r.query_count,
                    last_seq: r.last_seq,
                    created_at_ms: r.created_at_ms,
                    updated_at_ms: r.updated_at_ms,
                    trusted: last.as_ref().is_some_and(|l| l.trusted),
                    error_m: last.as_ref().and_then(|l| l.error_m),
                    estimate: last.and_then(|l| l.estimate),
                }
            })
            .collect())
    }

    pub async fn delete_session(&self, id: &str) -> Result<(), AppError> {
        self.session_headers.forget(id);
        if !self.sessions.delete_session(id).await? {
            return Err(AppError::not_found("session_not_found", format!("no session {id:?}")));
        }
        Ok(())
    }

    /// The immutable part of session `id`: from this replica's cache, or read (and checked
    /// live) when the session is not in it. Also gives the session's `last_seq` when it was just
    /// read and has one (a cached header says nothing of it).
    async fn session_header(&self, id: &str) -> Result<(Arc<SessionHeader>, Option<u64>), AppError> {
        if let Some(h) = self.session_headers.get(id) {
            return Ok((h, None));
        }
        let rec = self.session(id).await?;
        let params: RefineParams = serde_json::from_str(&rec.params)
            .map_err(|e| AppError::internal(format!("stored session parameters are unreadable: {e}")))?;
        let refiner: Refiner =
            rec.refiner.parse().map_err(|e| AppError::internal(format!("stored refiner: {e}")))?;
        let header = Arc::new(SessionHeader {
            map_name: rec.map_name,
            map_import_id: rec.map_import_id,
            refiner,
            params,
        });
        self.session_headers.insert(id, header.clone());
        Ok((header, rec.last_seq))
    }

    /// Applies a posted batch in driving order (see the module documentation): the session's
    /// header (cached: it never changes) and its map (the one this replica holds, where the
    /// session store reads the map's import with the session) are looked up first, then one
    /// compute job parses, checks and decodes the batch, embeds it and searches each query; the
    /// refinement runs in a second job inside the session's update, which is also where a
    /// deleted or expired session, a re-imported or deleted map and a sequence gap are found.
    pub async fn post_query_batch(&self, id: &str, body: BatchBody) -> Result<Vec<QueryResult>, AppError> {
        let (header, last_seq) = self.session_header(id).await?;
        // A store that reads the map's import with the session lets a post use the map this
        // replica holds without looking it up first; the update checks it is still current.
        let held = self
            .sessions
            .reads_map_imports()
            .then(|| self.maps.held(&header.map_name, &header.map_import_id))
            .flatten();
        let map = match held {
            Some(map) => map,
            None => {
                let map = self.maps.get(&self.store, &self.encoder, &header.map_name).await?;
                if map.record.import_id != header.map_import_id {
                    return Err(map_changed(&header.map_name));
                }
                map
            }
        };
        let (refiner, params) = (header.refiner, header.params.clone());
        let c = params.candidates_needed(refiner);
        let (config, bev) = (self.config.clone(), self.bev_params());
        let batch = self
            .compute
            .run(move || -> Result<_, AppError> {
                let batch = prepare_batch(&config, &bev, body)?;
                // Fail fast on an obvious gap before paying for the encoder; the update
                // re-checks against the then-current state.
                if let Some(last) = last_seq {
                    let expected = last.saturating_add(1);
                    if batch[0].seq > expected {
                        return Err(seq_conflict(expected, batch[0].seq));
                    }
                }
                Ok(batch)
            })
            .await??;
        let embedded = self.embedder.embed(batch.iter().map(|q| q.bev.clone()).collect()).await?;
        let (index, dim, map2) = (self.config.index.clone(), self.embedder.dim(), map.clone());
        let (batch, searched) = self
            .compute
            .run(move || {
                let searched = search_batch(&embedded, dim, &map2, &index, &batch, c);
                (batch, searched)
            })
            .await?;
        let seqs: Vec<u64> = batch.iter().map(|q| q.seq).collect();
        let (batch, searched, params) = (Arc::new(batch), Arc::new(searched), Arc::new(params));
        // The answers of the update's run that was written (a store may run it more than once).
        let answers: Arc<std::sync::Mutex<Option<Vec<QueryResult>>>> = Arc::default();
        let compute = self.compute.clone();
        let split = self.sessions.keeps_window_rows();
        let idle_ms = self.session_idle_ms();
        let slot = answers.clone();
        let update: crate::storage::SessionUpdate = Box::new(move |rec, stored| {
            let (compute, batch, searched, map, params, slot) =
                (compute.clone(), batch.clone(), searched.clone(), map.clone(), params.clone(), slot.clone());
            let header = header.clone();
            Box::pin(async move {
                if now_ms() - rec.updated_at_ms > idle_ms {
                    return Err(rejected(session_gone(&rec.id)));
                }
                match &rec.map_import_now {
                    MapImportNow::NotRead => {}
                    MapImportNow::Is(import_id) if *import_id == header.map_import_id => {}
                    MapImportNow::Is(_) => return Err(rejected(map_changed(&header.map_name))),
                    MapImportNow::Gone => return Err(rejected(super::maps::map_not_found(&header.map_name))),
                }
                let applied = compute
                    .run(move || apply_batch(rec, &stored, &batch, &searched, &map, &params, split))
                    .await
                    .map_err(rejected)?;
                let (rec, rows, results) = applied.map_err(rejected)?;
                if let Ok(mut slot) = slot.lock() {
                    *slot = Some(results);
                }
                Ok((rec, rows))
            })
        });
        if let Err(e) = self.sessions.update_session(id, &seqs, update).await.map_err(from_storage) {
            if e.code == "session_not_found" {
                self.session_headers.forget(id);
            }
            return Err(e);
        }
        let results = answers
            .lock()
            .ok()
            .and_then(|mut slot| slot.take())
            .ok_or_else(|| AppError::internal("the session update gave no answer"))?;
        for r in results.iter().filter(|r| !r.replayed) {
            self.metrics.observe_stages(&r.timings, true);
        }
        Ok(results)
    }
}

fn map_changed(map_name: &str) -> AppError {
    AppError::conflict(
        "map_changed",
        format!("map {map_name:?} was re-imported after this session began; start a new session"),
    )
}

/// Searches each embedded query's top `c` (CPU work).
fn search_batch(
    embedded: &super::embedder::Embedded,
    dim: usize,
    map: &LoadedMap,
    index: &crate::config::IndexConfig,
    batch: &[PreparedQuery],
    c: usize,
) -> Vec<Searched> {
    let ef = index.ef_search.max(c);
    embedded
        .descriptors
        .chunks_exact(dim)
        .zip(batch)
        .map(|(d, q)| {
            let t = Instant::now();
            let hits = map.search(d, c, index.search, ef);
            Searched {
                hits,
                search_ms: t.elapsed().as_secs_f64() * 1e3,
                bev_ms: q.bev_ms,
                embed_ms: embedded.embed_ms,
            }
        })
        .collect()
}

/// One query's search output, before refinement.
struct Searched {
    hits: Vec<l2rsi_core::index::Hit>,
    search_ms: f64,
    bev_ms: f64,
    embed_ms: f64,
}

fn check_batch_size(n: usize, max_batch: usize) -> Result<(), AppError> {
    if n == 0 {
        return Err(AppError::unprocessable("empty_batch", "a batch holds at least one query"));
    }
    if n > max_batch {
        return Err(AppError::unprocessable(
            "batch_too_large",
            format!("{n} queries; at most {max_batch} per batch (sessions.max_batch)"),
        ));
    }
    Ok(())
}

/// Advances the session through the batch inside its update (CPU work: refinement
/// and serialisation). Re-sent sequence numbers return their stored answers. With
/// `split_window`, the STPE window goes into the query rows (`session_state::encode_split`).
#[allow(clippy::type_complexity)]
fn apply_batch(
    mut rec: SessionRecord,
    stored: &[Option<String>],
    batch: &[PreparedQuery],
    searched: &[Searched],
    map: &LoadedMap,
    params: &RefineParams,
    split_window: bool,
) -> Result<(SessionRecord, Vec<QueryRow>, Vec<QueryResult>), AppError> {
    let mut state = super::session_state::decode(&rec.state, &std::mem::take(&mut rec.window_rows))?;
    let index = map.refine_index()?;
    let mut rows = Vec::new();
    let mut results = Vec::with_capacity(batch.len());
    for (i, q) in batch.iter().enumerate() {
        if let Some(json) = stored.get(i).and_then(|s| s.as_ref()) {
            let mut r: QueryResult = serde_json::from_str(json)
                .map_err(|e| AppError::internal(format!("stored answer is unreadable: {e}")))?;
            r.replayed = true;
            results.push(r);
            continue;
        }
        if let Some(last) = rec.last_seq {
            let expected = last.saturating_add(1);
            if q.seq != expected {
                return Err(seq_conflict(expected, q.seq));
            }
        }
        let s = &searched[i];
        let candidates: Vec<Candidate> = s
            .hits
            .iter()
            .filter_map(|h| {
                let c = map.centres.get(h.submap as usize)?;
                Some(Candidate { submap: h.submap, centre: [c.e, c.n], similarity: h.similarity })
            })
            .collect();
        let t = Instant::now();
        let input = QueryInput { seq: q.seq, mag_yaw: q.mag_yaw, odom: q.odom, candidates: &candidates };
        let step = refine::step(&mut state, index, params, &input)
            .map_err(|e| AppError::unprocessable("bad_query", e.to_string()))?;
        let refine_ms = t.elapsed().as_secs_f64() * 1e3;
        let raw = rank_hits(map, &s.hits[..s.hits.len().min(params.top_n)]);
        let result = QueryResult {
            seq: q.seq,
            timestamp: q.timestamp,
            raw,
            refined: to_refined(map, &step.ranking),
            estimate: step.estimate.as_ref().map(|e| to_estimate(map, e)),
            trusted: step.trusted,
            margin: step.margin,
            track: step.track,
            theta_align: step.theta_align,
            window_queries: step.window_queries,
            used_queries: step.used_queries,
            particles: step.particles,
            timings: StageTimings {
                bev_ms: s.bev_ms,
                embed_ms: s.embed_ms,
                search_ms: s.search_ms,
                refine_ms,
            },
            truth: q.truth,
            error_m: q
                .truth
                .zip(step.estimate.as_ref())
                .map(|(t, e)| (t.easting - e.position[0]).hypot(t.northing - e.position[1])),
            replayed: false,
        };
        let json = serde_json::to_string(&result).map_err(|e| AppError::internal(e.to_string()))?;
        // The store reads the session's last answer back from this row.
        rows.push(QueryRow { seq: q.seq, track: step.track, result: json, window_entry: None });
        rec.last_seq = Some(q.seq);
        rec.query_count += 1;
        results.push(result);
    }
    if rows.is_empty() {
        // All replays: nothing changed.
    } else if split_window {
        let new_seqs: Vec<u64> = rows.iter().map(|r| r.seq).collect();
        let enc = super::session_state::encode_split(&mut state, rec.window_from_seq, &new_seqs)?;
        for (seq, entry) in enc.entries {
            if let Some(row) = rows.iter_mut().find(|r| r.seq == seq) {
                row.window_entry = Some(entry);
            }
        }
        rec.state = enc.state;
        rec.window_from_seq = enc.window_from_seq;
    } else {
        rec.state = super::session_state::encode(&state)?;
    }
    Ok((rec, rows, results))
}

/// One query of a batch.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct QueryItem {
    /// Sequence number (0..=2^53): consecutive within the session (the first query's number is free).
    pub seq: u64,
    /// Seconds (any epoch), echoed back.
    pub timestamp: Option<f64>,
    /// Magnetometer heading as ENU yaw (radians, |yaw| ≤ 4π). Exactly one of `yaw`, `compass_deg`.
    pub yaw: Option<f64>,
    /// Magnetometer heading in compass degrees (0 = north, clockwise; |compass_deg| ≤ 720).
    pub compass_deg: Option<f64>,
    /// Odometry pose of the submap's reference scan in the vehicle's odom frame.
    pub odom: OdomIn,
    /// Heading-up BEV as a base64 class-index PNG (JSON body).
    pub bev_png_base64: Option<String>,
    /// Name of the multipart part holding the BEV PNG (multipart body).
    pub bev_part: Option<String>,
    /// Instead of a BEV: the multipart part holding a point-cloud submap in base_link
    /// (PCD, PLY or KITTI `.bin`), made into a north-up BEV with the heading (SPEC §3).
    pub cloud_part: Option<String>,
    /// The part holding the KITTI `.label` file of `cloud_part`.
    pub labels_part: Option<String>,
    /// `pcd`, `kitti` or `ply` (default: from the cloud part's file name).
    pub format: Option<String>,
    /// Per-point label field of PCD/PLY (default from the configuration).
    pub label_field: Option<String>,
    /// Ground truth (map CRS), for field tests and demos: stored and shown, never used to localise.
    pub truth: Option<TruthIn>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct QueryBatch {
    /// Queries in driving order.
    pub queries: Vec<QueryItem>,
}

/// A posted batch as it arrived: a JSON body, or the parts of a multipart one (with its
/// `queries` JSON part).
pub enum BatchBody {
    Json(bytes::Bytes),
    Multipart(Parts),
}

fn bad(code: &'static str, m: impl Into<String>) -> AppError {
    AppError::unprocessable(code, m)
}

/// Parses and checks a batch, cheap checks first (count, sequence numbers, motion data, the
/// declared size of every image), then decodes each query into a north-up BEV. CPU work: run it
/// on the compute pool.
pub fn prepare_batch(
    config: &crate::config::Config,
    bev: &l2rsi_core::lidar::BevParams,
    body: BatchBody,
) -> Result<Vec<PreparedQuery>, AppError> {
    let (batch, mut parts): (QueryBatch, Option<Parts>) = match body {
        BatchBody::Json(bytes) => (query::parse_json(&bytes)?, None),
        BatchBody::Multipart(mut parts) => {
            let q = parts
                .take("queries")
                .ok_or_else(|| bad("missing_part", "multipart needs a `queries` JSON part"))?;
            (query::parse_json(&q.bytes())?, Some(parts))
        }
    };
    check_batch_size(batch.queries.len(), config.sessions.max_batch)?;
    let seqs: Vec<u64> = batch.queries.iter().map(|q| q.seq).collect();
    query::check_sequence(&seqs)?;
    let mut headings = Vec::with_capacity(batch.queries.len());
    let mut budget = query::PixelBudget::new(config);
    for (i, q) in batch.queries.iter().enumerate() {
        let at = |e: AppError| e.context(format!("query {i} (seq {})", q.seq));
        headings.push(query::checked_heading(q.yaw, q.compass_deg).map_err(at)?);
        query::check_odometry(q.odom.x, q.odom.y, q.odom.yaw).map_err(at)?;
        if let Some(t) = q.truth {
            query::check_position("truth", t.easting, t.northing).map_err(at)?;
        }
        let image_sources = [q.bev_png_base64.is_some(), q.bev_part.is_some(), q.cloud_part.is_some()];
        if image_sources.iter().filter(|&&b| b).count() > 1 {
            return Err(at(bad("ambiguous_query", "give one of bev_png_base64, bev_part and cloud_part")));
        }
        if let Some(b64) = &q.bev_png_base64 {
            budget.charge_base64_png(b64).map_err(at)?;
        } else if let Some(name) = q.bev_part.as_ref().or(q.cloud_part.as_ref()) {
            let Some(parts) = parts.as_mut() else {
                return Err(at(bad("missing_part", "bev_part and cloud_part need a multipart body")));
            };
            let part = parts
                .parts
                .iter_mut()
                .find(|p| &p.name == name)
                .ok_or_else(|| at(bad("missing_part", format!("no multipart part named {name:?}"))))?;
            if q.bev_part.is_some() {
                // Joined once here; the decoding below reads the same buffer.
                budget.charge_png(part.contiguous()).map_err(at)?;
            }
        } else {
            return Err(at(bad(
                "missing_bev",
                "give its BEV as bev_png_base64 (JSON) or bev_part (multipart), or a cloud_part",
            )));
        }
    }
    let (max_px, px) = (config.server.max_image_px, bev.input_px);
    let mut prepared = Vec::with_capacity(batch.queries.len());
    for (i, (q, heading)) in batch.queries.into_iter().zip(headings).enumerate() {
        let at = |e: AppError| e.context(format!("query {i} (seq {})", q.seq));
        let t = Instant::now();
        let image = if let Some(cloud_part) = &q.cloud_part {
            let parts =
                parts.as_mut().ok_or_else(|| at(bad("missing_part", "cloud_part needs a multipart body")))?;
            let cloud = parts
                .take(cloud_part)
                .ok_or_else(|| at(bad("missing_part", format!("no multipart part named {cloud_part:?}"))))?;
            let labels = q.labels_part.as_deref().and_then(|l| parts.take(l));
            let p = query::CloudParams {
                format: q.format.clone(),
                label_field: q.label_field.clone(),
                ..Default::default()
            };
            query::north_up_from_cloud(config, *bev, &cloud, labels.as_ref(), &p, heading.yaw())
                .map_err(at)?
                .0
        } else if let Some(b64) = &q.bev_png_base64 {
            let png = query::decode_base64(b64).map_err(at)?;
            query::north_up_from_png(&png, heading, max_px, px).map_err(at)?
        } else {
            let name = q.bev_part.as_deref().unwrap_or_default();
            let part = parts
                .as_mut()
                .and_then(|p| p.take(name))
                .ok_or_else(|| at(bad("missing_part", format!("no multipart part named {name:?}"))))?;
            query::north_up_from_png(&part.bytes(), heading, max_px, px).map_err(at)?
        };
        prepared.push(PreparedQuery {
            seq: q.seq,
            timestamp: q.timestamp,
            mag_yaw: heading.yaw(),
            odom: OdomPose { x: q.odom.x, y: q.odom.y, yaw: q.odom.yaw },
            bev: image,
            bev_ms: t.elapsed().as_secs_f64() * 1e3,
            truth: q.truth,
        });
    }
    Ok(prepared)
}

fn seq_conflict(expected: u64, got: u64) -> AppError {
    AppError::conflict(
        "sequence_conflict",
        format!("query sequence number {got} does not follow the session: expected {expected}"),
    )
}

fn session_info(rec: &SessionRecord, track: Option<Vec<[f64; 3]>>) -> Result<SessionInfo, AppError> {
    Ok(SessionInfo {
        id: rec.id.clone(),
        map: rec.map_name.clone(),
        refiner: rec
            .refiner
            .parse()
            .map_err(|e: String| AppError::internal(format!("stored refiner: {e}")))?,
        params: serde_json::from_str(&rec.params).map_err(|e| AppError::internal(e.to_string()))?,
        query_count: rec.query_count,
        last_seq: rec.last_seq,
        created_at_ms: rec.created_at_ms,
        updated_at_ms: rec.updated_at_ms,
        track,
        last: rec.last_result.as_deref().and_then(|s| serde_json::from_str(s).ok()),
    })
}
