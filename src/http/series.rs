//! `GET /v1/jobs/{id}/series`: every run's recorded series as one Parquet file
//! (or Arrow IPC stream) in long format, streamed one run at a time, so that the
//! memory it takes is one run's result and a few chunks whatever the job's size.

use std::io::Write;

use axum::body::{Body, Bytes};
use axum::extract::{Path, State};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use tokio::sync::mpsc;
use uuid::Uuid;

use super::answer::{ChannelSink, ColumnarFile, find};
use super::error::{ApiError, AuthErrors, JobErrors, ProblemDetails};
use super::extract::negotiate;
use super::state::AppState;
use crate::columnar::{self, Columnar, ColumnarError, LongSeries};
use crate::jobs::Jobs;

/// Every finished run's recorded series in long format (for a study: the runs it keeps series
/// for, `summary.kept_series`): one row per run, series, column and sample, with columns `run` (u64), `series` (the JSON
/// name, e.g. `q`), `index` (u32, the joint from 1, or the model parameter for
/// `theta_hat`; null for a scalar series), `t` (s) and `value`. Parquet
/// (zstd) by default, or an Arrow IPC stream. Runs without a result (queued,
/// running, failed, cancelled) are left out; one row group (record batch) per run.
#[utoipa::path(
    get,
    path = "/v1/jobs/{id}/series",
    operation_id = "get_job_series",
    tag = "jobs",
    params(("id" = Uuid, Path, description = "Job id")),
    responses(
        (status = 200, description = "The recorded series of every finished run, long format, as Parquet \
            (`Accept: application/vnd.apache.parquet`, the default) or an Arrow IPC stream \
            (`Accept: application/vnd.apache.arrow.stream`)",
            content((ColumnarFile = "application/vnd.apache.parquet"), (ColumnarFile = "application/vnd.apache.arrow.stream"))),
        AuthErrors,
        JobErrors,
        (status = 406, description = "Accept names neither Parquet nor Arrow", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn series(
    State(state): State<AppState>,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let format = negotiate(
        &headers,
        &[(columnar::PARQUET, Columnar::Parquet), (columnar::ARROW_STREAM, Columnar::Arrow)],
    )?;
    let job = find(&state, &id).await?;
    let (tx, rx) = mpsc::channel(4);
    let (jobs, total) = (state.jobs().clone(), job.progress.total);
    let study = jobs.study_of(job.id).await?;
    tokio::spawn(async move {
        let written = match study {
            Some(study) => write_kept_series(study, format, tx).await,
            None => write_series(&jobs, job.id, total, format, tx).await,
        };
        if let Err(e) = written {
            // A client that went away ends the stream; anything else is logged.
            tracing::warn!(job = %job.id, "streaming the job's series stopped: {e}");
        }
    });
    let extension = match format {
        Columnar::Parquet => "parquet",
        Columnar::Arrow => "arrows",
    };
    let disposition = format!("attachment; filename=\"{id}-series.{extension}\"");
    let body = Body::from_stream(tokio_stream::wrappers::ReceiverStream::new(rx));
    Ok((
        [(header::CONTENT_TYPE, format.media_type().to_string()), (header::CONTENT_DISPOSITION, disposition)],
        body,
    )
        .into_response())
}

/// Writes the file run by run; the encoding runs off the async threads.
async fn write_series(
    jobs: &Jobs,
    id: Uuid,
    total: usize,
    format: Columnar,
    tx: mpsc::Sender<std::io::Result<Bytes>>,
) -> Result<(), ColumnarError> {
    let sink = ChannelSink::new(tx);
    let mut writer = blocking(move || LongSeries::new(sink, format)).await?;
    for run in 0..total {
        let result = match jobs.result(id, run).await {
            Ok(Some(Ok(result))) => result,
            Ok(_) => continue,
            Err(e) => return Err(ColumnarError::Source(format!("reading run {run}: {e}"))),
        };
        writer = blocking(move || writer.push(run, &result).map(|()| writer)).await?;
    }
    blocking(move || {
        let mut sink = writer.finish()?;
        Ok(sink.flush()?)
    })
    .await
}

/// Writes a study's kept series, shard by shard (one shard's series in memory at a time).
async fn write_kept_series(
    study: crate::jobs::study::StudyView,
    format: Columnar,
    tx: mpsc::Sender<std::io::Result<Bytes>>,
) -> Result<(), ColumnarError> {
    let sink = ChannelSink::new(tx);
    let mut writer = blocking(move || LongSeries::new(sink, format)).await?;
    let kept =
        study.kept_objects().map_err(|e| ColumnarError::Source(format!("reading a study's shards: {e}")))?;
    for object in &kept {
        let batches = study
            .series_batches(object)
            .await
            .map_err(|e| ColumnarError::Source(format!("reading a shard's series: {e}")))?;
        writer = blocking(move || {
            batches.iter().try_for_each(|b| writer.write_batch(b))?;
            Ok(writer)
        })
        .await?;
    }
    blocking(move || {
        let mut sink = writer.finish()?;
        Ok(sink.flush()?)
    })
    .await
}

async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> Result<T, ColumnarError> + Send + 'static,
) -> Result<T, ColumnarError> {
    tokio::task::spawn_blocking(work)
        .await
        .unwrap_or_else(|e| Err(ColumnarError::Source(format!("the encoding task failed: {e}"))))
}
