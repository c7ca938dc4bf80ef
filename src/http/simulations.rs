//! `POST /v1/simulations`: one run, answered when it finishes.

use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::extract::State;
use axum::response::Response;

use super::answer::{ColumnarFile, encode_now, with_type};
use super::error::{ApiError, AuthErrors, BodyErrors, ProblemDetails};
use super::extract::{JsonBody, Representation};
use super::state::AppState;
use crate::jobs::pool::QueueFull;
use crate::sim::{self, SimulationResult};
use crate::spec::{IntegratorKind, Problem, SimulationSpec};

/// Run one simulation now.
///
/// The run executes on the worker pool with priority over job runs. The result
/// (status, metrics, recorded series, resolved settings) is JSON, or the series
/// as CSV (`Accept: text/csv`), an Arrow IPC stream or Parquet
/// (`application/vnd.apache.arrow.stream`, `application/vnd.apache.parquet`).
/// Choose series and decimation in `record`.
#[utoipa::path(
    post,
    path = "/v1/simulations",
    operation_id = "run_simulation",
    tag = "simulations",
    request_body(content = SimulationSpec, description = "The run; `{}` is the paper's default set-up"),
    responses(
        (status = 200, description = "The finished run (also when it diverged: see `status`), as JSON, or its \
            recorded series as CSV, Arrow or Parquet (one row per sample)",
            content((SimulationResult = "application/json"), (String = "text/csv"),
                (ColumnarFile = "application/vnd.apache.arrow.stream"), (ColumnarFile = "application/vnd.apache.parquet"))),
        BodyErrors,
        AuthErrors,
        (status = 406, description = "Accept names none of JSON, CSV, Arrow or Parquet", body = ProblemDetails, content_type = "application/problem+json"),
        (status = 422, description = "Invalid spec, every problem with a JSON Pointer; also a run too long to answer synchronously", body = ProblemDetails, content_type = "application/problem+json"),
        (status = 503, description = "Queue full (see Retry-After), shutting down, or over the synchronous time limit", body = ProblemDetails, content_type = "application/problem+json"),
    ),
    security((), ("bearer" = []))
)]
pub async fn create(
    State(state): State<AppState>,
    representation: Representation,
    JsonBody(spec): JsonBody<SimulationSpec>,
) -> Result<Response, ApiError> {
    state.refuse_when_draining()?;
    check_sync_size(&spec, state.config.max_sync_steps)?;
    let prepared = sim::prepare(&spec, &state.limits()).map_err(ApiError::Invalid)?;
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
