//! What the handlers share to answer: a result encoded in the negotiated
//! representation, the columnar file type of the document, and looking a job up
//! by the id in a path. No handler imports another; they import this.

use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use uuid::Uuid;

use super::error::ApiError;
use super::extract::Representation;
use super::state::AppState;
use crate::columnar;
use crate::jobs::{JobInfo, Lookup};
use crate::output;
use crate::sim::SimulationResult;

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
