//! `/v1/jobs`: batches, sweeps, Monte Carlo studies, tunes and leagues on the worker pool.

use std::convert::Infallible;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::{Stream, StreamExt};
use serde::{Deserialize, Serialize};
use uuid::Uuid;

use super::answer::{ChannelSink, ColumnarFile, encode, find, run_now};
use super::error::{ApiError, AuthErrors, BodyErrors, JobErrors, ProblemDetails};
use super::extract::{JsonBody, Representation};
use super::state::AppState;
use crate::columnar::{self, Columnar};
use crate::job::{JobKind, JobRequest};
use crate::jobs::{JobInfo, JobState, Progress, RunRow, Summary};
use crate::sim::SimulationResult;

/// Where to find a job.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobLinks {
    /// This job.
    #[serde(rename = "self")]
    pub this: String,
    /// Its Server-Sent Events stream.
    pub events: String,
}

/// A job in a list, or as accepted.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobBrief {
    /// Identifier.
    pub id: Uuid,
    /// What kind of job it is.
    pub kind: JobKind,
    /// Submission time, seconds since the Unix epoch.
    pub created_at: f64,
    /// State and runs done.
    pub progress: Progress,
    /// Its name, if it was given one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Its labels.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub labels: std::collections::BTreeMap<String, String>,
    /// Links.
    pub links: JobLinks,
    /// Predicted CPU-seconds of all its runs, estimated at submission from the cost model
    /// (absent for jobs from before estimates were kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimated_cpu_s: Option<f64>,
    /// CPU-seconds its finished runs have used (their integration time), to set against the estimate.
    pub used_cpu_s: f64,
}

/// A job with its run table and summary.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobView {
    /// Identifier, kind, time, progress, links.
    #[serde(flatten)]
    pub brief: JobBrief,
    /// Index of the first row in `runs`.
    pub runs_offset: usize,
    /// Per-run parameters, state and metrics (no series; see `/runs/{index}`).
    pub runs: Vec<RunRow>,
    /// Best and worst run per metric and joint; mean, median, p95, max.
    pub summary: Summary,
    /// For a tune: the incumbent, the history per generation, every candidate,
    /// the Pareto set and the validation, as far as its runs have gone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tune: Option<crate::tune::study::TuneReport>,
    /// For a league: every cell (its tuned gains and held-out judgement), the
    /// ranks per scenario and the standings (null for other kinds).
    pub league: Option<crate::league::LeagueReport>,
}

/// A page of jobs.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobList {
    /// Newest first.
    pub items: Vec<JobBrief>,
    /// Number of jobs.
    pub total: usize,
    /// Offset of the first item.
    pub offset: usize,
    /// Page size asked for.
    pub limit: usize,
}

/// Pagination and, for lists of jobs, a label to filter by.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct Page {
    /// Only jobs with this label: `key=value`, or `key` for any value (lists of jobs only).
    pub label: Option<String>,
    /// Items to skip. Default 0.
    pub offset: Option<usize>,
    /// Items to return. Default 100 for jobs, 10000 for runs.
    pub limit: Option<usize>,
    /// For a tune: every candidate's runs on each member of the set, with their metrics. Default false.
    pub members: Option<bool>,
}

fn brief(job: JobInfo) -> JobBrief {
    JobBrief {
        id: job.id,
        kind: job.kind,
        created_at: job.created_at,
        progress: job.progress,
        name: job.name,
        labels: job.labels,
        links: JobLinks {
            this: format!("/v1/jobs/{}", job.id),
            events: format!("/v1/jobs/{}/events", job.id),
        },
        estimated_cpu_s: job.estimated_cpu_s,
        used_cpu_s: job.used_cpu_s,
    }
}

/// The Idempotency-Key header, if any (1 to 255 visible ASCII characters).
fn idempotency_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let Some(key) = headers.get("idempotency-key") else { return Ok(None) };
    let key = key.to_str().ok().filter(|k| !k.is_empty() && k.len() <= 255).ok_or_else(|| {
        ApiError::Invalid(vec![crate::spec::Problem::new(
            "",
            "the Idempotency-Key header must be 1 to 255 visible ASCII characters",
        )])
    })?;
    Ok(Some(key.to_string()))
}

/// Submit a batch, sweep, Monte Carlo study, tune or league.
///
/// Every run is expanded and validated before anything is queued; the job is
/// queued whole or refused whole. Sweep and Monte Carlo parameters are JSON
/// Pointers to numbers of the (default-filled) base spec. A tune or league is
/// planned whole at submission (its total is fixed then) and its runs are
/// queued a generation at a time as earlier ones finish.
#[utoipa::path(
    post,
    path = "/v1/jobs",
    operation_id = "submit_job",
    tag = "jobs",
    request_body = JobRequest,
    params(("Idempotency-Key" = Option<String>, Header, pattern = r"^[!-~]{1,255}$",
        description = "Makes retries safe: the same key with the same request returns the job it created (200, \
                       header Idempotent-Replayed: true); the same key with a different request is refused (422)")),
    responses(
        (status = 202, description = "Accepted; Location names the job", body = JobBrief,
            headers(("Location" = String, description = "The job's URL"))),
        (status = 200, description = "A retry with the same Idempotency-Key and request: the job it created", body = JobBrief,
            headers(("Location" = String, description = "The job's URL"))),
        BodyErrors,
        AuthErrors,
        (status = 422, description = "Invalid request: a pointer that addresses no number, a bad value, too many runs, an invalid spec, or an Idempotency-Key used before with another request", body = ProblemDetails, content_type = "application/problem+json"),
        (status = 503, description = "The queue cannot take these runs now (see Retry-After), shutting down, or the shared job database does not answer", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn create(
    State(state): State<AppState>,
    caller: Option<axum::Extension<super::quota::Caller>>,
    headers: HeaderMap,
    JsonBody(request): JsonBody<JobRequest>,
) -> Result<Response, ApiError> {
    state.refuse_when_draining()?;
    let key = idempotency_key(&headers)?;
    let owner = caller.map(|axum::Extension(caller)| caller.owner());
    let (job, created) = state.jobs().admit(request, owner, key).await?;
    if created {
        tracing::info!(job = %job.id, kind = %job.kind, runs = job.progress.total, estimated_cpu_s = ?job.estimated_cpu_s, "job accepted");
    }
    let status = if created { StatusCode::ACCEPTED } else { StatusCode::OK };
    let location = HeaderValue::from_str(&format!("/v1/jobs/{}", job.id)).expect("ascii");
    let mut response = (status, Json(brief(job))).into_response();
    response.headers_mut().insert(header::LOCATION, location);
    if !created {
        response.headers_mut().insert("idempotent-replayed", HeaderValue::from_static("true"));
    }
    Ok(response)
}

/// List jobs, newest first.
#[utoipa::path(
    get,
    path = "/v1/jobs",
    operation_id = "list_jobs",
    tag = "jobs",
    params(Page),
    responses(
        (status = 200, description = "A page of jobs, newest first", body = JobList),
        (status = 400, description = "A query parameter that does not parse (`offset=abc`)", body = ProblemDetails, content_type = "application/problem+json"),
        AuthErrors,
        (status = 503, description = "The shared job database does not answer (see Retry-After)", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn list(
    State(state): State<AppState>,
    Query(page): Query<Page>,
) -> Result<Json<JobList>, ApiError> {
    let (offset, limit) = (page.offset.unwrap_or(0), page.limit.unwrap_or(100).min(1000));
    let label = page.label.as_deref().map(|l| match l.split_once('=') {
        Some((key, value)) => (key.to_string(), Some(value.to_string())),
        None => (l.to_string(), None),
    });
    let (jobs, total) = state.jobs().list(offset, limit, label).await?;
    Ok(Json(JobList { items: jobs.into_iter().map(brief).collect(), total, offset, limit }))
}

/// A job's state, progress, per-run metrics and summary; with `Accept: text/csv`,
/// its run table (the page asked for) as CSV: run, parameters, state, message,
/// then `METRIC_J` for every metric and joint. A study (a job run in shards) answers CSV,
/// Arrow and Parquet with every run, streamed, not a page; its JSON stays paged.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}",
    operation_id = "get_job",
    tag = "jobs",
    params(("id" = Uuid, Path, description = "Job id"), Page),
    responses(
        (status = 200, description = "The job, its run table and summary as JSON, or the run table as CSV (`Accept: text/csv`), or as \
            an Arrow IPC stream or Parquet (`application/vnd.apache.arrow.stream`, `application/vnd.apache.parquet`; \
            one row per run and joint, a column per parameter and per metric); for a study, CSV, Arrow and Parquet hold every run, \
            streamed",
            content((JobView = "application/json"), (String = "text/csv"),
                (ColumnarFile = "application/vnd.apache.arrow.stream"), (ColumnarFile = "application/vnd.apache.parquet"))),
        (status = 400, description = "A query parameter that does not parse (`offset=abc`)", body = ProblemDetails, content_type = "application/problem+json"),
        AuthErrors,
        JobErrors,
        (status = 406, description = "Accept names none of JSON, CSV, Arrow or Parquet", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn get(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(page): Query<Page>,
    representation: Representation,
) -> Result<Response, ApiError> {
    let job = find(&state, &id).await?;
    let offset = page.offset.unwrap_or(0);
    let limit = page.limit.unwrap_or(10_000);
    if !matches!(representation, Representation::Json)
        && let Some(study) = state.jobs().study_of(job.id).await?
    {
        return Ok(match representation {
            Representation::Columnar(format) => {
                ([(header::CONTENT_TYPE, format.media_type())], stream_table(study, format)).into_response()
            }
            _ => ([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], stream_csv(study)).into_response(),
        });
    }
    let (runs, summary) = state.jobs().table(&job, offset, limit).await?;
    match representation {
        Representation::Json => {
            let tune = if job.kind == JobKind::Tune {
                state.jobs().tune_report_with(job.id, page.members.unwrap_or(false)).await?
            } else {
                None
            };
            let league =
                if job.kind == JobKind::League { state.jobs().league_report(job.id).await? } else { None };
            Ok(Json(JobView { brief: brief(job), runs_offset: offset, runs, summary, tune, league })
                .into_response())
        }
        Representation::Csv => {
            let csv = tokio::task::spawn_blocking(move || crate::output::runs_csv(&runs))
                .await?
                .map_err(|e| ApiError::Internal(format!("writing the run table as CSV: {e}")))?;
            Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], csv).into_response())
        }
        Representation::Columnar(format) => {
            let body = tokio::task::spawn_blocking(move || {
                columnar::encode(&crate::jobs::table::runs_batch(&runs), format)
            })
            .await?
            .map_err(|e| ApiError::Internal(format!("writing the run table as {format:?}: {e}")))?;
            Ok(([(header::CONTENT_TYPE, format.media_type())], body).into_response())
        }
    }
}

/// A study's whole table in `format`, streamed shard by shard (one shard's table in memory at
/// a time): each committed shard's object read back, the others' runs as they stand.
fn stream_table(study: crate::jobs::study::StudyView, format: Columnar) -> axum::body::Body {
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<bytes::Bytes, std::io::Error>>(4);
    tokio::spawn(async move {
        let failed = tx.clone();
        if let Err(e) = write_table(study, format, tx).await {
            tracing::error!("streaming a study's table: {e}");
            let _ = failed.send(Err(std::io::Error::other("the table could not be read to its end"))).await;
        }
    });
    axum::body::Body::from_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
}

/// A study's whole table as CSV (the columns of a paged one), streamed shard by shard.
fn stream_csv(study: crate::jobs::study::StudyView) -> axum::body::Body {
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<bytes::Bytes, std::io::Error>>(4);
    tokio::spawn(async move {
        let failed = tx.clone();
        if let Err(e) = write_csv(study, tx).await {
            tracing::error!("streaming a study's table as CSV: {e}");
            let _ = failed.send(Err(std::io::Error::other("the table could not be read to its end"))).await;
        }
    });
    axum::body::Body::from_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
}

async fn write_csv(
    study: crate::jobs::study::StudyView,
    tx: tokio::sync::mpsc::Sender<Result<bytes::Bytes, std::io::Error>>,
) -> Result<(), String> {
    let (pointers, joints) = study.csv_columns().map_err(|e| e.to_string())?;
    let layout = std::sync::Arc::new(crate::output::RunsCsv::new(pointers, joints));
    let encode = |layout: &crate::output::RunsCsv, rows: Option<&[crate::jobs::RunRow]>| {
        let mut w = csv::Writer::from_writer(Vec::new());
        match rows {
            None => w.write_record(layout.header()),
            Some(rows) => layout.write(&mut w, rows),
        }
        .map_err(|e| e.to_string())?;
        w.into_inner().map_err(|e| e.to_string())
    };
    let header = encode(&layout, None)?;
    tx.send(Ok(header.into())).await.map_err(|_| "the client went away")?;
    for shard in study.shards() {
        let rows = study.rows(shard).await.map_err(|e| e.to_string())?;
        let layout = std::sync::Arc::clone(&layout);
        let bytes = tokio::task::spawn_blocking(move || encode(&layout, Some(&rows)))
            .await
            .map_err(|e| e.to_string())??;
        tx.send(Ok(bytes.into())).await.map_err(|_| "the client went away")?;
    }
    Ok(())
}

async fn write_table(
    study: crate::jobs::study::StudyView,
    format: Columnar,
    tx: tokio::sync::mpsc::Sender<Result<bytes::Bytes, std::io::Error>>,
) -> Result<(), String> {
    let mut writer: Option<columnar::BatchWriter<ChannelSink>> = None;
    for shard in study.shards() {
        let batches = study.batches(shard).await.map_err(|e| e.to_string())?;
        let (sink, mut open) = (ChannelSink::new(tx.clone()), writer.take());
        open = tokio::task::spawn_blocking(move || -> Result<_, String> {
            let mut w = match open {
                Some(w) => w,
                None => {
                    let schema = batches.first().map(|b| b.schema()).ok_or("a shard without a table")?;
                    columnar::BatchWriter::new(sink, schema, format).map_err(|e| e.to_string())?
                }
            };
            for batch in &batches {
                w.write(batch).map_err(|e| e.to_string())?;
            }
            Ok(Some(w))
        })
        .await
        .map_err(|e| e.to_string())??;
        writer = open;
    }
    if let Some(w) = writer {
        tokio::task::spawn_blocking(move || {
            w.finish().and_then(|mut sink| Ok(std::io::Write::flush(&mut sink)?))
        })
        .await
        .map_err(|e| e.to_string())?
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// Cancel a job: queued runs are skipped, running ones stop at their next step.
#[utoipa::path(
    delete,
    path = "/v1/jobs/{id}",
    operation_id = "cancel_job",
    tag = "jobs",
    params(("id" = Uuid, Path, description = "Job id")),
    responses(
        (status = 202, description = "Cancellation under way", body = JobBrief),
        AuthErrors,
        JobErrors,
        (status = 409, description = "The job had already ended", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn cancel(State(state): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let job = find(&state, &id).await?;
    match state.jobs().cancel(job.id).await? {
        Some(cancelled) => Ok((StatusCode::ACCEPTED, Json(brief(cancelled))).into_response()),
        None => {
            let now = find(&state, &id).await?;
            Err(ApiError::Conflict(format!("job {id} has already ended ({:?})", now.progress.state)))
        }
    }
}

/// One run's full result with its series (JSON, or CSV with `Accept: text/csv`).
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/runs/{index}",
    operation_id = "get_run_result",
    tag = "jobs",
    params(("id" = Uuid, Path, description = "Job id"), ("index" = usize, Path, description = "Run index, from 0")),
    responses(
        (status = 200, description = "The run's full result as JSON, or its series as CSV (`Accept: text/csv`), an Arrow IPC stream \
            (`application/vnd.apache.arrow.stream`) or Parquet (`application/vnd.apache.parquet`): one row per sample",
            content((SimulationResult = "application/json"), (String = "text/csv"),
                (ColumnarFile = "application/vnd.apache.arrow.stream"), (ColumnarFile = "application/vnd.apache.parquet"))),
        AuthErrors,
        JobErrors,
        (status = 406, description = "Accept names none of JSON, CSV, Arrow or Parquet", body = ProblemDetails, content_type = "application/problem+json"),
        (status = 409, description = "The run has no result (queued, running, cancelled or failed)", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn run_result(
    State(state): State<AppState>,
    Path((id, index)): Path<(String, String)>,
    representation: Representation,
) -> Result<Response, ApiError> {
    let job = find(&state, &id).await?;
    let total = job.progress.total;
    let missing = || ApiError::NotFound(format!("job {id} has no run {index} (it has {total})"));
    let i: usize = index.parse().map_err(|_| missing())?;
    if let Some(study) = state.jobs().study_of(job.id).await? {
        // A study keeps no series: its run is run again, as its shard ran it (the same status
        // and metrics, bit for bit), with the series its spec records.
        let spec = study.spec_of(i).await?.ok_or_else(missing)?;
        state.refuse_when_draining()?;
        return run_now(&state, &spec, representation).await;
    }
    match state.jobs().result(job.id, i).await?.ok_or_else(missing)? {
        Ok(result) => encode(result, representation).await,
        Err(state) => Err(ApiError::Conflict(format!("run {i} has no result: it is {}", state.as_str()))),
    }
}

/// The best spec a tune has found so far (the base with the incumbent's
/// values), ready to POST to `/v1/simulations`.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/best",
    operation_id = "get_best_spec",
    tag = "jobs",
    params(("id" = Uuid, Path, description = "Job id (a tune)")),
    responses(
        (status = 200, description = "The tuned spec", body = crate::spec::SimulationSpec, content_type = "application/json"),
        AuthErrors,
        JobErrors,
        (status = 409, description = "The job is no tune, or none of its candidates has been evaluated yet", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn best(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<crate::spec::SimulationSpec>, ApiError> {
    let job = find(&state, &id).await?;
    match state.jobs().tune_best(job.id).await? {
        None => Err(ApiError::Conflict(format!("job {id} is a {}, not a tune", job.kind))),
        Some(None) => Err(ApiError::Conflict(format!(
            "job {id} has no feasible evaluated candidate yet ({} of {} runs done)",
            job.progress.done, job.progress.total
        ))),
        Some(Some(spec)) => Ok(Json(spec)),
    }
}

/// Progress as Server-Sent Events.
///
/// Events named `progress` carry a `Progress` object each time runs finish;
/// the stream ends with one event named after the final state (`completed`,
/// `failed` or `cancelled`). It also ends when the server shuts down.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/events",
    operation_id = "job_events",
    tag = "jobs",
    params(("id" = Uuid, Path, description = "Job id")),
    responses(
        (status = 200, description = "Server-sent events: `progress` as runs finish, then one of `completed`, \
            `failed` or `cancelled`, and the stream closes; each event's data is the job's Progress as JSON",
            body = ProgressEvent, content_type = "text/event-stream"),
        AuthErrors,
        JobErrors,
    ),
    security((), ("bearer" = []))
)]
pub async fn events(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let job = find(&state, &id).await?;
    let stream = state
        .jobs()
        .progress(job.id)
        .map(|p| {
            let name = if p.state.is_final() { final_name(p.state) } else { "progress" };
            Ok(Event::default().event(name).json_data(p).expect("progress serialises"))
        })
        .take_until(state.shutdown_signal());
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}

fn final_name(s: JobState) -> &'static str {
    if s.is_final() { s.as_str() } else { "progress" }
}

/// One server-sent event of a job's stream (documentation of what `events` sends).
#[derive(utoipa::ToSchema)]
#[allow(dead_code)]
pub struct ProgressEvent {
    /// `progress` while the job runs; `completed`, `failed` or `cancelled` once, at its end.
    #[schema(pattern = "^(progress|completed|failed|cancelled)$")]
    event: String,
    /// The job's Progress (`done`, `total`, `state`) as JSON text.
    #[schema(content_media_type = "application/json")]
    data: String,
}
