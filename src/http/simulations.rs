//! `POST /v1/simulations`: one run, answered when it finishes.

use axum::extract::State;
use axum::response::Response;

use super::answer::{ColumnarFile, run_now};
use super::error::{ApiError, AuthErrors, BodyErrors, ProblemDetails};
use super::extract::{JsonBody, Representation};
use super::state::AppState;
use crate::sim::SimulationResult;
use crate::spec::SimulationSpec;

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
    run_now(&state, &spec, representation).await
}
