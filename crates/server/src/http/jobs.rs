//! Map import over HTTP (admin): `POST /v1/maps` streams the upload to disk and starts a job;
//! `GET /v1/jobs/{id}` and `GET /v1/jobs` report it. The job itself is `app::import_jobs`.

use super::error::{ApiError, ErrorBody};
use super::extract::{media_type, multer_error, unsupported, ApiPath, ApiQuery};
use super::AppState;
use crate::app::error::ErrorKind;
use crate::app::import_jobs::{ImportJob, ImportRequest, RasterFormat, RasterUpload};
use axum::extract::{FromRequest, Request, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;
use utoipa::{IntoParams, ToSchema};

/// Most bytes of the small parts (`import`, `world_file`).
const SMALL_PART_LIMIT: usize = 64 << 10;

/// Multipart form of `POST /v1/maps`.
#[derive(ToSchema)]
#[allow(dead_code)]
pub struct ImportForm {
    /// What to import the raster as (JSON).
    import: ImportRequest,
    /// The semantic raster: a single-band uint8 GeoTIFF in a UTM CRS, or an 8-bit grayscale or
    /// palette PNG of class indices (then with `world_file` and `epsg`). Told by its first bytes.
    #[schema(value_type = String, format = Binary)]
    raster: Vec<u8>,
    /// The PNG's ESRI world file (six lines of text).
    #[schema(value_type = Option<String>)]
    world_file: Option<String>,
}

/// Starts importing a semantic raster as a map: the answer (202) is the queued job, polled at
/// its `Location`. The map appears, with all its submaps, in one transaction when the job
/// succeeds, exactly as after `l2rsi map import`; until then an existing map of the name stays
/// as it was. One job per map name at a time (409 `import_running`); a job does not survive its
/// server (a restart ends it as `import_interrupted`).
#[utoipa::path(post, operation_id = "importMap", path = "/v1/maps", tag = "maps", security(("bearer" = [])),
    request_body(content((ImportForm = "multipart/form-data"))),
    responses((status = 202, body = ImportJob, description = "The job, queued",
               headers(("Location" = String, description = "/v1/jobs/{id}"))),
              (status = 409, body = ErrorBody, description = "The map exists (no `replace`), or an import of it is running")))]
pub async fn import_map(State(s): State<AppState>, req: Request) -> Result<Response, ApiError> {
    let mt = media_type(req.headers());
    if mt != "multipart/form-data" {
        return Err(unsupported("multipart/form-data", &mt));
    }
    let mut mp = axum::extract::Multipart::from_request(req, &s).await.map_err(|e| {
        ApiError::new(
            ErrorKind::BadRequest,
            "bad_multipart",
            format!("malformed multipart body: {}", e.body_text()),
        )
    })?;
    let (request, upload) = match read_form(&s, &mut mp).await {
        Ok(form) => form,
        Err(refusal) => {
            drain_rest(&mut mp).await;
            return Err(refusal);
        }
    };
    let job = s.start_import(request, upload).await?;
    let location = format!("/v1/jobs/{}", job.id);
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, location)], Json(job)).into_response())
}

/// The form's parts: the import request and the spooled raster (with its world file).
async fn read_form(
    s: &AppState,
    mp: &mut axum::extract::Multipart,
) -> Result<(ImportRequest, RasterUpload), ApiError> {
    let (mut request, mut world_file, mut raster) = (None, None, None);
    while let Some(field) = mp.next_field().await.map_err(multer_error)? {
        let name = field.name().unwrap_or("").to_string();
        let seen = match name.as_str() {
            "import" => request.is_some(),
            "world_file" => world_file.is_some(),
            "raster" => raster.is_some(),
            _ => {
                return Err(ApiError::new(
                    ErrorKind::Unprocessable,
                    "unknown_part",
                    format!("unknown part {name:?}: send `import`, `raster` and (PNG) `world_file`"),
                ))
            }
        };
        if seen {
            return Err(ApiError::new(
                ErrorKind::Unprocessable,
                "duplicate_part",
                format!("part {name:?} twice"),
            ));
        }
        match name.as_str() {
            "import" => {
                let bytes = small_part(field, &name).await?;
                request = Some(crate::app::query::parse_json::<ImportRequest>(&bytes)?);
            }
            "world_file" => {
                let bytes = small_part(field, &name).await?;
                let text = String::from_utf8(bytes.to_vec()).map_err(|_| {
                    ApiError::new(ErrorKind::Unprocessable, "bad_world_file", "world_file is not UTF-8 text")
                })?;
                world_file = Some(text);
            }
            _ => raster = Some(spool(s, field).await?),
        }
    }
    let missing = |part: &str| {
        ApiError::new(ErrorKind::Unprocessable, "missing_part", format!("the part `{part}` is missing"))
    };
    let request = request.ok_or_else(|| missing("import"))?;
    let mut upload = raster.ok_or_else(|| missing("raster"))?;
    upload.world_file = world_file;
    Ok((request, upload))
}

/// How long a refused upload is read on, at most.
const DRAIN_WINDOW: std::time::Duration = std::time::Duration::from_secs(10);

/// Reads and discards what is left of a refused upload, within the route's body limit and
/// [`DRAIN_WINDOW`], so that an HTTP client still writing it reads the refusal instead of a
/// connection reset (and may keep the connection). Past either bound the connection closes
/// unread, as it would without this.
async fn drain_rest(mp: &mut axum::extract::Multipart) {
    let _ = tokio::time::timeout(DRAIN_WINDOW, async {
        while let Ok(Some(mut field)) = mp.next_field().await {
            while let Ok(Some(_)) = field.chunk().await {}
        }
    })
    .await;
}

async fn small_part(
    field: axum::extract::multipart::Field<'_>,
    name: &str,
) -> Result<bytes::Bytes, ApiError> {
    let mut field = field;
    let mut out = bytes::BytesMut::new();
    while let Some(chunk) = field.chunk().await.map_err(multer_error)? {
        if out.len() + chunk.len() > SMALL_PART_LIMIT {
            return Err(ApiError::new(
                ErrorKind::PayloadTooLarge,
                "payload_too_large",
                format!("the part {name:?} exceeds {SMALL_PART_LIMIT} bytes"),
            ));
        }
        out.extend_from_slice(&chunk);
    }
    Ok(out.freeze())
}

/// Streams the raster part to a file in `import.spool_dir`, hashing it on the way, within
/// `import.max_upload_bytes` (413 `upload_too_large`; the partial file is deleted).
async fn spool(
    s: &AppState,
    mut field: axum::extract::multipart::Field<'_>,
) -> Result<RasterUpload, ApiError> {
    let file_name = client_file_name(field.file_name());
    let configured = &s.config.import.spool_dir;
    let dir = if configured.as_os_str().is_empty() { std::env::temp_dir() } else { configured.clone() };
    let spool_failed = |e: std::io::Error| {
        tracing::error!(error = %e, dir = %dir.display(), "cannot spool an upload");
        ApiError::new(ErrorKind::Unavailable, "spool_unavailable", "the server cannot store the upload now")
    };
    tokio::fs::create_dir_all(&dir).await.map_err(spool_failed)?;
    let named = tempfile::Builder::new().prefix("l2rsi-upload-").tempfile_in(&dir).map_err(spool_failed)?;
    let (file, path) = named.into_parts();
    let mut file = tokio::io::BufWriter::with_capacity(1 << 20, tokio::fs::File::from_std(file));
    let limit = s.config.import.max_upload_bytes;
    let (mut hasher, mut bytes, mut head) = (Sha256::new(), 0u64, Vec::with_capacity(RasterFormat::HEAD_LEN));
    while let Some(chunk) = field.chunk().await.map_err(multer_error)? {
        bytes += chunk.len() as u64;
        if bytes > limit {
            return Err(ApiError::new(
                ErrorKind::PayloadTooLarge,
                "upload_too_large",
                format!("the raster exceeds {limit} bytes (import.max_upload_bytes)"),
            ));
        }
        let want = RasterFormat::HEAD_LEN.saturating_sub(head.len()).min(chunk.len());
        head.extend_from_slice(&chunk[..want]);
        hasher.update(&chunk);
        file.write_all(&chunk).await.map_err(spool_failed)?;
    }
    file.flush().await.map_err(spool_failed)?;
    let format = RasterFormat::sniff(&head).ok_or_else(|| {
        ApiError::new(
            ErrorKind::UnsupportedMediaType,
            "unsupported_raster",
            "the raster part must be a GeoTIFF or a PNG (told by its first bytes)",
        )
    })?;
    Ok(RasterUpload {
        path,
        file_name,
        format,
        sha256: hex::encode(hasher.finalize()),
        bytes,
        world_file: None,
    })
}

/// The client's file name as it may be recorded: its last path component, printable, ≤ 200 chars.
fn client_file_name(name: Option<&str>) -> String {
    let base = name.unwrap_or("").rsplit(['/', '\\']).next().unwrap_or("");
    let clean: String = base.chars().filter(|c| !c.is_control()).take(200).collect();
    if clean.trim().is_empty() {
        "upload".into()
    } else {
        clean
    }
}

/// One import job: state, progress (submaps embedded / total) and, if it failed, why.
#[utoipa::path(get, operation_id = "getJob", path = "/v1/jobs/{id}", tag = "maps", params(("id" = String, Path)),
    security(("bearer" = [])), responses((status = 200, body = ImportJob)))]
pub async fn get_job(
    State(s): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<ImportJob>, ApiError> {
    Ok(Json(s.import_job(&id).await?))
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct JobListParams {
    /// Most jobs to list (1–200), newest first.
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct JobList {
    pub jobs: Vec<ImportJob>,
}

/// The newest import jobs (running ones and those that ended), newest first.
#[utoipa::path(get, operation_id = "listJobs", path = "/v1/jobs", tag = "maps", params(JobListParams),
    security(("bearer" = [])), responses((status = 200, body = JobList)))]
pub async fn list_jobs(
    State(s): State<AppState>,
    ApiQuery(params): ApiQuery<JobListParams>,
) -> Result<Json<JobList>, ApiError> {
    let limit = params.limit.unwrap_or(20);
    if !(1..=200).contains(&limit) {
        return Err(ApiError::new(ErrorKind::Unprocessable, "bad_limit", "limit must be 1–200"));
    }
    Ok(Json(JobList { jobs: s.import_jobs(limit).await? }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_file_names_lose_their_folders_and_control_characters() {
        assert_eq!(client_file_name(Some("/home/me/munich.tif")), "munich.tif");
        assert_eq!(client_file_name(Some("C:\\maps\\city.png")), "city.png");
        assert_eq!(client_file_name(Some("a\u{7}b\n.tif")), "ab.tif");
        assert_eq!(client_file_name(Some("../")), "upload");
        assert_eq!(client_file_name(None), "upload");
        assert_eq!(client_file_name(Some(&"x".repeat(300))).len(), 200);
    }
}
