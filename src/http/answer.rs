//! What the handlers share to answer: a result encoded in the negotiated
//! representation, the columnar file type of the document, and looking a job up
//! by the id in a path. No handler imports another; they import this.

use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use uuid::Uuid;

use super::error::ApiError;
use super::extract::Representation;
use super::state::AppState;
use crate::columnar;
use crate::jobs::pool::QueueFull;
use crate::jobs::{JobInfo, Lookup};
use crate::output;
use crate::sim::{self, SimulationResult};
use crate::spec::{IntegratorKind, Problem, SimulationSpec};

/// A file of columnar data (Parquet or an Arrow IPC stream).
#[derive(utoipa::ToSchema)]
#[schema(value_type = String, format = Binary)]
#[allow(dead_code)]
pub(super) struct ColumnarFile(Vec<u8>);

/// The encoded body and its media type.
pub(super) fn encode_now(
    result: &SimulationResult,
    representation: Representation,
) -> Result<(Vec<u8>, &'static str), ApiError> {
    Ok(match representation {
        Representation::Json => (serde_json::to_vec(result).expect("results serialise"), "application/json"),
        Representation::Csv => (output::series_csv(result).into_bytes(), "text/csv; charset=utf-8"),
        Representation::Columnar(format) => {
            let body = columnar::encode(&columnar::series_batch(result), format)
                .map_err(|e| ApiError::Internal(format!("encoding the series as {format:?}: {e}")))?;
            (body, format.media_type())
        }
    })
}

pub(super) fn with_type(body: Vec<u8>, media: &'static str) -> Response {
    let mut response = body.into_response();
    response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(media));
    response
}

/// Runs a spec now on the pool, with priority over job runs, and answers its result in the
/// negotiated representation: refused when it is too long or costly for a synchronous
/// answer, when the synchronous queue is full, or when it outlasts the synchronous time limit.
pub(super) async fn run_now(
    state: &AppState,
    spec: &SimulationSpec,
    representation: Representation,
) -> Result<Response, ApiError> {
    check_sync_size(spec, state.config.max_sync_steps)?;
    let prepared = sim::prepare(spec, &state.limits()).map_err(ApiError::Invalid)?;
    check_sync_cost(prepared.spec(), state.config.max_sync_cost)?;
    let (cancel, rx) =
        state.node.executor.run_now(prepared, move |result| encode_now(&result, representation)).map_err(
            |QueueFull| ApiError::Unavailable {
                detail: "the synchronous queue is full; retry later".into(),
                retry_after: Some(1),
            },
        )?;
    let timeout = Duration::from_secs_f64(state.config.sync_timeout_s);
    let (body, media) = match tokio::time::timeout(timeout, rx).await {
        Ok(Ok(encoded)) => encoded?,
        Ok(Err(_)) => return Err(ApiError::Internal("the worker dropped the run".into())),
        Err(_) => {
            cancel.store(true, Ordering::Relaxed);
            return Err(ApiError::Unavailable {
                detail: format!(
                    "the run did not finish within the synchronous limit of {} s; submit it to POST /v1/jobs",
                    state.config.sync_timeout_s
                ),
                retry_after: None,
            });
        }
    };
    Ok(with_type(body, media))
}

/// Refuses runs too long for a synchronous answer, pointing at the jobs endpoint.
fn check_sync_size(spec: &SimulationSpec, max_sync_steps: u64) -> Result<(), ApiError> {
    let s = &spec.simulation;
    if s.integrator == IntegratorKind::DormandPrince45 || !(s.dt > 0.0 && s.t_end > 0.0) {
        return Ok(());
    }
    let steps = s.planned_steps();
    if steps > max_sync_steps as f64 {
        return Err(ApiError::Invalid(vec![Problem::new(
            "/simulation/t_end",
            format!(
                "{steps} steps exceed the synchronous limit of {max_sync_steps}; submit the spec as a batch job to POST /v1/jobs"
            ),
        )]));
    }
    Ok(())
}

/// Refuses runs whose predicted cost is too high for a synchronous answer.
fn check_sync_cost(spec: &SimulationSpec, limit: f64) -> Result<(), ApiError> {
    let cost = crate::spec::cost::RunCost::of(spec);
    if cost.cpu_s <= limit {
        return Ok(());
    }
    let why = cost.refusal(limit, "for a synchronous answer (submit it to POST /v1/jobs)");
    Err(ApiError::Invalid(vec![Problem::new(cost.pointer, why)]))
}

/// Serialises a result off the async runtime (a 20,000-sample result takes milliseconds).
pub(super) async fn encode(
    result: std::sync::Arc<SimulationResult>,
    representation: Representation,
) -> Result<Response, ApiError> {
    let (body, media) = tokio::task::spawn_blocking(move || encode_now(&result, representation))
        .await
        .map_err(|e| ApiError::Internal(format!("encoding the result failed: {e}")))??;
    Ok(with_type(body, media))
}

/// The job `id` names: 404 when there is none, 410 when its time to live has ended.
pub(super) async fn find(state: &AppState, id: &str) -> Result<JobInfo, ApiError> {
    let lookup = match Uuid::parse_str(id) {
        Ok(uuid) => state.jobs().lookup(uuid).await?,
        Err(_) => Lookup::Missing,
    };
    match lookup {
        Lookup::Found(job) => Ok(job),
        Lookup::Expired => Err(ApiError::Gone(format!(
            "job {id} and its results were removed when their time to live ended"
        ))),
        Lookup::Missing => Err(ApiError::NotFound(format!("no job {id}"))),
    }
}

/// Bytes sent to the client at a time.
const CHUNK: usize = 1 << 16;

/// A `Write` that sends what it is given to the response body in chunks (on
/// blocking threads only). A client that has gone away is a broken pipe.
pub(super) struct ChannelSink {
    tx: tokio::sync::mpsc::Sender<std::io::Result<bytes::Bytes>>,
    pending: Vec<u8>,
}

impl ChannelSink {
    /// A sink into a response body's channel.
    pub(super) fn new(tx: tokio::sync::mpsc::Sender<std::io::Result<bytes::Bytes>>) -> Self {
        Self { tx, pending: Vec::with_capacity(CHUNK) }
    }

    fn send_pending(&mut self) -> std::io::Result<()> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let chunk = bytes::Bytes::from(std::mem::replace(&mut self.pending, Vec::with_capacity(CHUNK)));
        self.tx
            .blocking_send(Ok(chunk))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "the client went away"))
    }
}

impl std::io::Write for ChannelSink {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.pending.extend_from_slice(bytes);
        if self.pending.len() >= CHUNK {
            self.send_pending()?;
        }
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.send_pending()
    }
}
