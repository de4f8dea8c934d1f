//! Map imports over HTTP as jobs (`POST /v1/maps`, `GET /v1/jobs/{id}`). The HTTP layer spools
//! the upload to disk; a background task then runs the CLI's import ([`import_raster`]), so the
//! map appears in one transaction when it is done, exactly as after `l2rsi map import`.
//!
//! A job lives only as long as its server: while it is queued or running, its server refreshes
//! the job row's heartbeat, and a job whose heartbeat is older than
//! `import.heartbeat_timeout_s` is ended as `import_interrupted` by whoever sees it first (the map
//! untouched, or `succeeded` if its map was in fact written). A server that starts on a SQLite
//! database ends every active job at once: a SQLite database belongs to one server.

use super::import::{check_map_name, import_raster, new_import_id, ImportOptions, Progress};
use super::{AppError, Service};
use crate::storage::{now_ms, ImportJobRecord, JobProgress, JobState, RasterMeta, StorageError};
use l2rsi_core::geo::UtmCrs;
use l2rsi_core::raster::{Bounds, GeoTransform, RasterError, SemanticRaster};
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Raster formats an upload may have, told by its first bytes (not by its name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RasterFormat {
    GeoTiff,
    Png,
}

impl RasterFormat {
    /// Bytes [`RasterFormat::sniff`] needs.
    pub const HEAD_LEN: usize = 8;

    pub fn sniff(head: &[u8]) -> Option<Self> {
        const TIFF: [&[u8]; 4] = [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"];
        if head.starts_with(b"\x89PNG\r\n\x1a\n") {
            Some(Self::Png)
        } else if TIFF.iter().any(|m| head.starts_with(m)) {
            Some(Self::GeoTiff)
        } else {
            None
        }
    }
}

/// The JSON part `import` of `POST /v1/maps`: what to import the uploaded raster as.
#[derive(Debug, Clone, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"name": "munich", "epsg": 32632, "replace": false}))]
pub struct ImportRequest {
    /// The map's name (1–128 bytes).
    pub name: String,
    /// UTM CRS of a PNG raster (e.g. 32632 for zone 32N); a GeoTIFF carries its own.
    #[serde(default)]
    pub epsg: Option<u32>,
    /// Replace a map of the same name (in the transaction that writes the new one).
    #[serde(default)]
    pub replace: bool,
    /// Import only this box of the raster, in its CRS: `[min_e, min_n, max_e, max_n]`.
    #[serde(default)]
    pub crop_utm: Option<[f64; 4]>,
}

/// A raster upload spooled to disk by the HTTP layer.
pub struct RasterUpload {
    /// The spooled file (deleted when dropped).
    pub path: tempfile::TempPath,
    /// The client's file name: what `raster.source` records (never a server path).
    pub file_name: String,
    pub format: RasterFormat,
    pub sha256: String,
    pub bytes: u64,
    /// The ESRI world file's text (PNG only).
    pub world_file: Option<String>,
}

/// An import job as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
#[schema(example = json!({"id": "5f0c3a9e1b2d4c6f", "map": "munich", "state": "running",
    "phase": "embedding", "done": 2048, "total": 9120, "source": "munich.tif", "error": null,
    "created_at_ms": 1765843200000_i64, "updated_at_ms": 1765843212000_i64, "finished_at_ms": null}))]
pub struct ImportJob {
    /// The job's id; also the `import_id` of the map it writes.
    pub id: String,
    /// The map being imported.
    pub map: String,
    pub state: JobState,
    /// `waiting` (queued), `reading`, `embedding`, `writing`, then `done` or `failed`.
    pub phase: String,
    /// Submaps embedded so far.
    pub done: u64,
    /// Submaps to embed (known once the raster is read).
    pub total: Option<u64>,
    /// The uploaded file's name.
    pub source: String,
    /// Why a failed job failed.
    pub error: Option<JobError>,
    pub created_at_ms: i64,
    /// Last heartbeat or change.
    pub updated_at_ms: i64,
    pub finished_at_ms: Option<i64>,
}

/// The error a failed job ended with (the codes of the API's errors).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct JobError {
    pub code: String,
    pub message: String,
}

impl From<ImportJobRecord> for ImportJob {
    fn from(r: ImportJobRecord) -> Self {
        Self {
            id: r.id,
            map: r.map_name,
            state: r.state,
            phase: r.phase,
            done: r.done,
            total: r.total,
            source: r.source,
            error: r.error.map(|(code, message)| JobError { code, message }),
            created_at_ms: r.created_at_ms,
            updated_at_ms: r.heartbeat_at_ms,
            finished_at_ms: r.finished_at_ms,
        }
    }
}

/// An upload checked against its request, ready to run.
struct PlannedImport {
    request: ImportRequest,
    upload: RasterUpload,
    /// PNG only: the world file's transform and the CRS.
    png_georef: Option<(GeoTransform, UtmCrs)>,
    crop: Option<Bounds>,
}

/// Checks everything that can be checked before a job exists, so that a bad upload is a 4xx
/// answer rather than a failed job.
fn plan(request: ImportRequest, upload: RasterUpload, max_pixels: u64) -> Result<PlannedImport, AppError> {
    check_map_name(&request.name)?;
    let crop = request.crop_utm.map(crop_bounds).transpose()?;
    let png_georef = match upload.format {
        RasterFormat::GeoTiff => {
            if request.epsg.is_some() || upload.world_file.is_some() {
                return Err(AppError::unprocessable(
                    "georef_not_applicable",
                    "a GeoTIFF carries its own georeference: send no epsg and no world_file with it",
                ));
            }
            None
        }
        RasterFormat::Png => {
            let Some(epsg) = request.epsg else {
                return Err(AppError::unprocessable(
                    "missing_epsg",
                    "a PNG raster needs `epsg` in the import part (e.g. 32632 for UTM 32N)",
                ));
            };
            let crs =
                UtmCrs::from_epsg(epsg).map_err(|e| AppError::unprocessable("bad_epsg", e.to_string()))?;
            let Some(text) = upload.world_file.as_deref() else {
                return Err(AppError::unprocessable(
                    "missing_part",
                    "a PNG raster needs its ESRI world file in the part `world_file`",
                ));
            };
            let transform = l2rsi_core::raster::png::parse_world_file(text)
                .map_err(|e| AppError::unprocessable("bad_world_file", format!("world_file: {e}")))?;
            Some((transform, crs))
        }
    };
    let (width, height) = raster_dimensions(&upload)?;
    if (width as u64).saturating_mul(height as u64) > max_pixels {
        return Err(AppError::too_large(format!(
            "the raster is {width}×{height} px; at most {max_pixels} pixels are imported over HTTP \
             (import.max_raster_pixels)"
        )));
    }
    Ok(PlannedImport { request, upload, png_georef, crop })
}

fn crop_bounds([min_e, min_n, max_e, max_n]: [f64; 4]) -> Result<Bounds, AppError> {
    if ![min_e, min_n, max_e, max_n].iter().all(|v| v.is_finite()) || min_e >= max_e || min_n >= max_n {
        return Err(AppError::unprocessable(
            "bad_crop",
            "crop_utm must be four finite numbers [min_e, min_n, max_e, max_n] with min < max",
        ));
    }
    Ok(Bounds { min_e, min_n, max_e, max_n })
}

/// The raster's size from its header, without decoding it.
fn raster_dimensions(upload: &RasterUpload) -> Result<(usize, usize), AppError> {
    match upload.format {
        RasterFormat::GeoTiff => {
            l2rsi_core::raster::geotiff::dimensions(&upload.path).map_err(|e| raster_error(e, upload))
        }
        RasterFormat::Png => {
            use std::io::Read;
            let mut head = Vec::with_capacity(33);
            std::fs::File::open(&upload.path)
                .and_then(|f| f.take(33).read_to_end(&mut head))
                .map_err(|e| AppError::internal(format!("cannot read the spooled upload: {e}")))?;
            let (w, h) = l2rsi_core::bev::png::declared_size(&head)
                .map_err(|e| AppError::unprocessable("bad_raster", format!("{}: {e}", upload.file_name)))?;
            Ok((w as usize, h as usize))
        }
    }
}

/// A raster error as the client sees it: about its file, never the spool path.
fn raster_error(e: RasterError, upload: &RasterUpload) -> AppError {
    let spool = upload.path.display().to_string();
    match e {
        RasterError::Io { source, .. } => {
            AppError::internal(format!("cannot read the spooled upload: {source}"))
        }
        other => AppError::unprocessable("bad_raster", other.to_string().replace(&spool, &upload.file_name)),
    }
}

/// Decodes the planned raster (blocking) and describes it as a CLI import would.
fn read_planned(plan: &PlannedImport) -> Result<(SemanticRaster, RasterMeta), AppError> {
    let upload = &plan.upload;
    let mut raster = match plan.png_georef {
        None => l2rsi_core::raster::geotiff::read(&upload.path).map_err(|e| raster_error(e, upload))?,
        Some((transform, crs)) => {
            let (width, height, data) =
                l2rsi_core::raster::png::read_pixels(&upload.path).map_err(|e| raster_error(e, upload))?;
            SemanticRaster { width, height, data, transform, crs }
        }
    };
    let mut source = upload.file_name.clone();
    if let Some(b) = plan.crop {
        let full = raster.bounds();
        raster = raster.crop(&b).ok_or_else(|| {
            AppError::unprocessable(
                "bad_crop",
                format!(
                    "crop_utm does not overlap the raster ({:.0}, {:.0}, {:.0}, {:.0})",
                    full.min_e, full.min_n, full.max_e, full.max_n
                ),
            )
        })?;
        source = format!("{source} (crop {},{},{},{})", b.min_e, b.min_n, b.max_e, b.max_n);
    }
    let meta = RasterMeta {
        source,
        source_sha256: upload.sha256.clone(),
        width: raster.width as u64,
        height: raster.height as u64,
        pixel_m: raster.transform.pixel_w,
    };
    Ok((raster, meta))
}

/// What a job is doing, shared by the job and its heartbeat.
type SharedProgress = Arc<Mutex<JobProgress>>;

fn set_progress(p: &SharedProgress, f: impl FnOnce(&mut JobProgress)) {
    // A panic elsewhere cannot leave a progress record half-written: take it as it is.
    f(&mut p.lock().unwrap_or_else(|e| e.into_inner()));
}

fn snapshot(p: &SharedProgress) -> JobProgress {
    p.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

impl Service {
    /// Checks an upload and starts its import job; the answer is the queued job. 409
    /// `map_exists` for an existing map without `replace`, 409 `import_running` while another
    /// job imports the same name (on any replica).
    pub async fn start_import(
        self: &Arc<Self>,
        request: ImportRequest,
        upload: RasterUpload,
    ) -> Result<ImportJob, AppError> {
        let max_pixels = self.config.import.max_raster_pixels;
        let planned = self.compute.run(move || plan(request, upload, max_pixels)).await??;
        let name = planned.request.name.clone();
        if !planned.request.replace && self.store.get_map(&name).await?.is_some() {
            return Err(AppError::conflict(
                "map_exists",
                format!("map {name:?} exists; set \"replace\": true to replace it"),
            ));
        }
        self.end_stale_imports().await?;
        let now = now_ms();
        let record = ImportJobRecord {
            id: new_import_id(),
            map_name: name.clone(),
            state: JobState::Queued,
            phase: "waiting".into(),
            done: 0,
            total: None,
            source: planned.upload.file_name.clone(),
            error: None,
            created_at_ms: now,
            heartbeat_at_ms: now,
            finished_at_ms: None,
        };
        match self.store.create_import_job(&record).await {
            Ok(()) => {}
            Err(StorageError::Conflict(_)) => {
                return Err(AppError::conflict(
                    "import_running",
                    format!(
                        "an import of map {name:?} is already queued or running; wait for its job to end"
                    ),
                ))
            }
            Err(e) => return Err(e.into()),
        }
        tracing::info!(job = %record.id, map = %name, bytes = planned.upload.bytes, "import job queued");
        tokio::spawn(run_job(self.clone(), record.id.clone(), planned));
        Ok(record.into())
    }

    /// One job (404 `job_not_found`), stale verdicts applied first.
    pub async fn import_job(&self, id: &str) -> Result<ImportJob, AppError> {
        self.end_stale_imports().await?;
        match self.store.get_import_job(id).await? {
            Some(r) => Ok(r.into()),
            None => Err(AppError::not_found("job_not_found", format!("no import job {id:?}"))),
        }
    }

    /// The newest `limit` jobs, newest first.
    pub async fn import_jobs(&self, limit: u32) -> Result<Vec<ImportJob>, AppError> {
        self.end_stale_imports().await?;
        Ok(self.store.list_import_jobs(limit).await?.into_iter().map(Into::into).collect())
    }

    /// Ends the active jobs whose server stopped (no heartbeat for `import.heartbeat_timeout_s`).
    pub async fn end_stale_imports(&self) -> Result<u64, AppError> {
        let timeout_ms = (self.config.import.heartbeat_timeout_s.max(1) as i64).saturating_mul(1000);
        let now = now_ms();
        Ok(self.store.end_stale_import_jobs(now - timeout_ms, now).await?)
    }

    /// At server start: ends the jobs this database's previous server left behind. With SQLite
    /// that is every active one (a SQLite database belongs to one server); with PostgreSQL,
    /// which replicas share, only the stale ones.
    pub async fn recover_import_jobs(&self) -> Result<u64, AppError> {
        let n = if self.store.backend() == "sqlite" {
            let now = now_ms();
            self.store.end_stale_import_jobs(now + 1, now).await?
        } else {
            self.end_stale_imports().await?
        };
        if n > 0 {
            tracing::warn!(jobs = n, "ended import jobs interrupted by a restart");
        }
        Ok(n)
    }
}

/// Runs one job to its end and records how it ended; its heartbeat runs beside it.
async fn run_job(service: Arc<Service>, id: String, planned: PlannedImport) {
    let progress: SharedProgress = Arc::new(Mutex::new(JobProgress {
        state: JobState::Queued,
        phase: "waiting".into(),
        done: 0,
        total: None,
    }));
    let heartbeat = tokio::spawn(heartbeat(service.clone(), id.clone(), progress.clone()));
    // A task of its own, so that a panic in the import ends the job as failed, not silently.
    let outcome = tokio::spawn(execute(service.clone(), id.clone(), planned, progress.clone())).await;
    heartbeat.abort();
    let (state, error): (JobState, Option<(String, String)>) = match outcome {
        Ok(Ok(submaps)) => {
            tracing::info!(job = %id, submaps, "import job succeeded");
            (JobState::Succeeded, None)
        }
        Ok(Err(e)) => {
            tracing::warn!(job = %id, code = e.code, error = %e.message, "import job failed");
            (JobState::Failed, Some((e.code.to_string(), e.message)))
        }
        Err(panic) => {
            tracing::error!(job = %id, error = %panic, "import job panicked");
            service.metrics.panics.inc();
            (JobState::Failed, Some(("internal".to_string(), "the import failed unexpectedly".to_string())))
        }
    };
    // The database may be briefly away; past these tries the stale-heartbeat verdict decides
    // (succeeded if the map was written).
    service.metrics.import_jobs.with_label_values(&[state.as_str()]).inc();
    let error = error.as_ref().map(|(c, m)| (c.as_str(), m.as_str()));
    let mut last = snapshot(&progress);
    last.state = state;
    last.phase = if state == JobState::Succeeded { "done" } else { "failed" }.into();
    for attempt in 0..6u32 {
        match service.store.finish_import_job(&id, &last, error, now_ms()).await {
            Ok(_) => return,
            Err(e) => {
                tracing::warn!(job = %id, error = %e, attempt, "cannot record the import job's end");
                tokio::time::sleep(Duration::from_millis(250 << attempt)).await;
            }
        }
    }
}

/// Waits for an import slot, reads the raster, imports it; returns the submap count.
async fn execute(
    service: Arc<Service>,
    id: String,
    planned: PlannedImport,
    progress: SharedProgress,
) -> Result<usize, AppError> {
    let _slot = service
        .import_slots
        .clone()
        .acquire_owned()
        .await
        .map_err(|_| AppError::internal("the import queue is closed"))?;
    set_progress(&progress, |p| {
        p.state = JobState::Running;
        p.phase = "reading".into();
    });
    let (raster, meta, request) = tokio::task::spawn_blocking(move || {
        // The spooled file is deleted as soon as the raster is in memory.
        read_planned(&planned).map(|(r, m)| (r, m, planned.request))
    })
    .await
    .map_err(|e| AppError::internal(format!("raster reading failed: {e}")))??;
    set_progress(&progress, |p| p.phase = "embedding".into());
    let shared = progress.clone();
    let on_progress: Progress = Arc::new(move |done, total| {
        set_progress(&shared, |p| {
            p.done = done as u64;
            p.total = Some(total as u64);
            p.phase = if done == total { "writing" } else { "embedding" }.into();
        })
    });
    let opts = ImportOptions {
        name: request.name,
        replace: request.replace,
        params: service.config.submap_params(),
        import_id: id,
    };
    let record = import_raster(
        &service.store,
        &service.encoder,
        &service.config.index,
        Arc::new(raster),
        meta,
        &opts,
        on_progress,
    )
    .await?;
    Ok(record.submap_count)
}

/// Writes the job's progress and heartbeat 4× per `import.heartbeat_timeout_s` until aborted or
/// until the job is no longer active in the database.
async fn heartbeat(service: Arc<Service>, id: String, progress: SharedProgress) {
    let timeout = Duration::from_secs(service.config.import.heartbeat_timeout_s.max(1));
    let mut tick =
        tokio::time::interval((timeout / 4).clamp(Duration::from_millis(100), Duration::from_secs(10)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        match service.store.update_import_job(&id, &snapshot(&progress), now_ms()).await {
            Ok(true) => {}
            Ok(false) => {
                tracing::warn!(job = %id, "the import job was ended elsewhere (stale heartbeat); it runs on");
                return;
            }
            Err(e) => tracing::warn!(job = %id, error = %e, "cannot write the import job's heartbeat"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_are_told_by_their_magic_bytes() {
        assert_eq!(RasterFormat::sniff(b"\x89PNG\r\n\x1a\nrest"), Some(RasterFormat::Png));
        assert_eq!(RasterFormat::sniff(b"II*\0\x08\0\0\0"), Some(RasterFormat::GeoTiff));
        assert_eq!(RasterFormat::sniff(b"MM\0*\0\0\0\x08"), Some(RasterFormat::GeoTiff));
        assert_eq!(RasterFormat::sniff(b"II+\0\x08\0\0\0"), Some(RasterFormat::GeoTiff));
        assert_eq!(RasterFormat::sniff(b"GIF89a"), None);
        assert_eq!(RasterFormat::sniff(b""), None);
    }

    #[test]
    fn crops_must_be_finite_and_ordered() {
        assert!(crop_bounds([0.0, 0.0, 10.0, 10.0]).is_ok());
        for bad in [
            [0.0, 0.0, 0.0, 10.0],
            [5.0, 0.0, 1.0, 10.0],
            [f64::NAN, 0.0, 1.0, 1.0],
            [0.0, 0.0, f64::INFINITY, 1.0],
        ] {
            assert_eq!(crop_bounds(bad).unwrap_err().code, "bad_crop", "{bad:?}");
        }
    }
}
