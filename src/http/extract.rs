//! Request extractors whose rejections are problem documents.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::{StatusCode, header, request::Parts};
use serde::de::DeserializeOwned;

use super::error::ApiError;
use crate::spec::parse_json_all;

/// A JSON body: 415 without a JSON content type, 413 over the body limit,
/// 400 for text that is not JSON, 422 (with the field's pointer) for JSON of the wrong shape.
pub struct JsonBody<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split(';').next())
            .map(|m| {
                let m = m.trim().to_ascii_lowercase();
                m == "application/json" || (m.starts_with("application/") && m.ends_with("+json"))
            })
            .unwrap_or(false);
        if !json {
            return Err(ApiError::UnsupportedMediaType(
                "send the body as Content-Type: application/json".into(),
            ));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|rejection| {
            if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::TooLarge(rejection.body_text())
            } else {
                ApiError::Malformed(crate::spec::Problem::new("", rejection.body_text()))
            }
        })?;
        match parse_json_all(&bytes) {
            Ok(v) => Ok(JsonBody(v)),
            Err(mut errors) if errors[0].syntax => Err(ApiError::Malformed(errors.remove(0).problem)),
            Err(errors) => Err(ApiError::Invalid(errors.into_iter().map(|e| e.problem).collect())),
        }
    }
}

/// The representation a client asked for with `Accept`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Representation {
    /// application/json (also for a missing Accept or */*).
    Json,
    /// text/csv.
    Csv,
}

impl<S: Send + Sync> FromRequestParts<S> for Representation {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        let Some(accept) = parts.headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()) else {
            return Ok(Representation::Json);
        };
        // First acceptable media range in the client's order (q-values of 0 refuse).
        for range in accept.split(',') {
            let mut pieces = range.split(';');
            let media = pieces.next().unwrap_or("").trim().to_ascii_lowercase();
            let refused = pieces.any(
                |p| matches!(p.trim().strip_prefix("q="), Some(q) if q.trim().parse::<f64>() == Ok(0.0)),
            );
            if refused {
                continue;
            }
            match media.as_str() {
                "text/csv" => return Ok(Representation::Csv),
                "application/json" | "application/*" | "*/*" => return Ok(Representation::Json),
                _ => {}
            }
        }
        Err(ApiError::NotAcceptable(format!(
            "cannot produce {accept:?}; ask for application/json or text/csv"
        )))
    }
}
