//! Every error the service returns, as RFC 9457 `application/problem+json`.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::spec::Problem;

/// The media type of error bodies.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// One offending field of a request.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct FieldError {
    /// JSON Pointer (RFC 6901) into the request body.
    pub pointer: String,
    /// What is wrong with it.
    pub detail: String,
}

/// An RFC 9457 problem document.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ProblemDetails {
    /// A URI naming the kind of problem.
    #[serde(rename = "type")]
    pub kind: String,
    /// Short summary of the kind of problem.
    pub title: String,
    /// HTTP status code.
    pub status: u16,
    /// What went wrong this time.
    pub detail: String,
    /// The offending fields, when the request body is at fault.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<FieldError>,
    /// The request's id (its `x-request-id`), on internal errors: quote it when
    /// reporting one; the server's log has what went wrong under this id.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
}

/// A failed request.
#[derive(Debug)]
pub enum ApiError {
    /// 400: the body is not JSON.
    Malformed(Problem),
    /// 422: well-formed but invalid; every problem found.
    Invalid(Vec<Problem>),
    /// 404.
    NotFound(String),
    /// 410: it existed and was removed (a job past its time to live).
    Gone(String),
    /// 409: the resource is not in a state that allows this.
    Conflict(String),
    /// 413.
    TooLarge(String),
    /// 415.
    UnsupportedMediaType(String),
    /// 406.
    NotAcceptable(String),
    /// 401.
    Unauthorized,
    /// 503 with Retry-After (seconds).
    Unavailable { detail: String, retry_after: Option<u64> },
    /// 429 with Retry-After (seconds): over a token's quota.
    TooMany { detail: String, retry_after: u64 },
    /// 500: what went wrong, for the log only; the client is told no more than
    /// "internal error" and the request's id.
    Internal(String),
}

impl From<crate::store::StoreError> for ApiError {
    /// An unreachable database is a 503 to retry; anything else a store says is internal.
    fn from(e: crate::store::StoreError) -> Self {
        if e.unreachable { database_silent() } else { ApiError::Internal(e.to_string()) }
    }
}

impl From<crate::jobs::Refused> for ApiError {
    fn from(refused: crate::jobs::Refused) -> Self {
        use crate::jobs::Refused;
        match refused {
            Refused::QueueFull => ApiError::Unavailable {
                detail: "the job queue cannot take this many runs now; retry later or submit fewer".into(),
                retry_after: Some(5),
            },
            Refused::KeyReused(id) => ApiError::Invalid(vec![Problem::new(
                "",
                format!("this Idempotency-Key was used for job {id} with a different request"),
            )]),
            Refused::Store(e) => ApiError::Internal(format!("the job could not be stored: {e}")),
            Refused::Unreachable(e) => {
                tracing::warn!("the job database does not answer: {e}");
                database_silent()
            }
            Refused::OverQuota(detail) => ApiError::TooMany { detail, retry_after: 10 },
        }
    }
}

impl From<crate::jobs::NotAdmitted> for ApiError {
    fn from(not: crate::jobs::NotAdmitted) -> Self {
        match not {
            crate::jobs::NotAdmitted::Invalid(problems) => ApiError::Invalid(problems),
            crate::jobs::NotAdmitted::Refused(refused) => refused.into(),
        }
    }
}

impl From<tokio::task::JoinError> for ApiError {
    /// A blocking task that panicked or was cancelled.
    fn from(e: tokio::task::JoinError) -> Self {
        ApiError::Internal(format!("a blocking task failed: {e}"))
    }
}

/// 503 with Retry-After: the (shared) job database does not answer.
pub fn database_silent() -> ApiError {
    ApiError::Unavailable {
        detail: "the job database does not answer; retry later".into(),
        retry_after: Some(5),
    }
}

/// What an internal error was, carried from the handler to [`internal_errors`]
/// in the response's extensions (never in its body).
#[derive(Debug, Clone)]
struct InternalDetail(String);

impl ApiError {
    fn status(&self) -> StatusCode {
        match self {
            ApiError::Malformed(_) => StatusCode::BAD_REQUEST,
            ApiError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::Gone(_) => StatusCode::GONE,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::TooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::NotAcceptable(_) => StatusCode::NOT_ACCEPTABLE,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Unavailable { .. } => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::TooMany { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn details(&self) -> ProblemDetails {
        let status = self.status();
        let field = |p: &Problem| FieldError { pointer: p.pointer.clone(), detail: p.message.clone() };
        let (kind, detail, errors) = match self {
            ApiError::Malformed(p) => {
                ("malformed-json", format!("the body is not valid JSON: {p}"), vec![field(p)])
            }
            ApiError::Invalid(ps) => {
                let detail = match ps.as_slice() {
                    [one] => one.to_string(),
                    many => format!("{} problems in the request; see errors", many.len()),
                };
                ("invalid-request", detail, ps.iter().map(field).collect())
            }
            ApiError::NotFound(d) => ("not-found", d.clone(), vec![]),
            ApiError::Gone(d) => ("gone", d.clone(), vec![]),
            ApiError::Conflict(d) => ("conflict", d.clone(), vec![]),
            ApiError::TooLarge(d) => ("too-large", d.clone(), vec![]),
            ApiError::UnsupportedMediaType(d) => ("unsupported-media-type", d.clone(), vec![]),
            ApiError::NotAcceptable(d) => ("not-acceptable", d.clone(), vec![]),
            ApiError::Unauthorized => ("unauthorized", "a valid bearer token is required".into(), vec![]),
            ApiError::Unavailable { detail, .. } => ("unavailable", detail.clone(), vec![]),
            ApiError::TooMany { detail, .. } => ("too-many-requests", detail.clone(), vec![]),
            ApiError::Internal(_) => ("internal", "internal error".to_string(), vec![]),
        };
        ProblemDetails {
            kind: format!("urn:torquelab:problem:{kind}"),
            title: status.canonical_reason().unwrap_or("Error").to_string(),
            status: status.as_u16(),
            detail,
            errors,
            request_id: None,
        }
    }
}

/// A problem response with the right content type.
pub fn problem_response(status: StatusCode, details: &ProblemDetails) -> Response {
    let body = serde_json::to_vec(details).expect("problem details serialise");
    let mut response = (status, body).into_response();
    response.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    response
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response = problem_response(self.status(), &self.details());
        if let ApiError::Internal(detail) = &self {
            response.extensions_mut().insert(InternalDetail(detail.clone()));
        }
        match &self {
            ApiError::Unavailable { retry_after: Some(s), .. } | ApiError::TooMany { retry_after: s, .. } => {
                response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(*s));
            }
            ApiError::Unauthorized => {
                response.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            _ => {}
        }
        response
    }
}

/// Turns plain error responses (axum's 405, body-limit 413, ...) into problem
/// documents, keeping their status and headers.
pub async fn problem_for_plain_errors(response: Response) -> Response {
    let status = response.status();
    // Only bodies without a type or in plain text are rewritten; a JSON body (a
    // problem document, or /readyz's 503) is already what the client expects.
    let plain =
        response.headers().get(header::CONTENT_TYPE).is_none_or(|v| v.as_bytes().starts_with(b"text/plain"));
    if !(status.is_client_error() || status.is_server_error()) || !plain {
        return response;
    }
    let (parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 64 * 1024).await.unwrap_or_default();
    let detail = match String::from_utf8_lossy(&text).trim() {
        "" => status.canonical_reason().unwrap_or("error").to_lowercase(),
        t => t.to_string(),
    };
    let details = ProblemDetails {
        kind: "about:blank".into(),
        title: status.canonical_reason().unwrap_or("Error").to_string(),
        status: status.as_u16(),
        detail,
        errors: vec![],
        request_id: None,
    };
    let mut out = problem_response(status, &details);
    for (name, value) in parts.headers.iter() {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            out.headers_mut().insert(name.clone(), value.clone());
        }
    }
    out
}

/// Logs every internal error with its request's id, and answers it as a plain
/// "internal error" problem that carries the id (the error's text stays in the log).
pub async fn internal_errors(request: axum::extract::Request, next: axum::middleware::Next) -> Response {
    let request_id =
        request.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    let response = next.run(request).await;
    let Some(InternalDetail(detail)) = response.extensions().get::<InternalDetail>().cloned() else {
        return response;
    };
    tracing::error!(request_id = %request_id, %detail, "internal error");
    let status = response.status();
    let details = ProblemDetails {
        kind: "urn:torquelab:problem:internal".into(),
        title: status.canonical_reason().unwrap_or("Error").to_string(),
        status: status.as_u16(),
        detail: format!("internal error; the server's log has it under request id {request_id}"),
        errors: vec![],
        request_id: Some(request_id),
    };
    problem_response(status, &details)
}

/// The answers of a /v1 endpoint to a request without the bearer token it requires, or over
/// the token's quotas (documented once, here).
#[derive(utoipa::IntoResponses)]
#[allow(dead_code)] // Documentation: the answers are built by `ApiError`.
pub enum AuthErrors {
    /// Missing or wrong bearer token
    #[response(status = 401, content_type = "application/problem+json")]
    Unauthorized(ProblemDetails),
    /// Over the token's request rate, or (POST /v1/jobs) its active jobs or queued CPU-seconds; see Retry-After
    #[response(status = 429, content_type = "application/problem+json",
        headers(("Retry-After" = u64, description = "Seconds to wait")))]
    TooManyRequests(ProblemDetails),
}

/// The answers to a request body that is not JSON, or too large (documented once, here).
#[derive(utoipa::IntoResponses)]
#[allow(dead_code)] // Documentation: the answers are built by `JsonBody`'s rejections.
pub enum BodyErrors {
    /// The body is not JSON
    #[response(status = 400, content_type = "application/problem+json")]
    Malformed(ProblemDetails),
    /// Body over the size limit
    #[response(status = 413, content_type = "application/problem+json")]
    TooLarge(ProblemDetails),
    /// Body is not application/json
    #[response(status = 415, content_type = "application/problem+json")]
    UnsupportedMediaType(ProblemDetails),
}

/// The answers of an endpoint of one job that is not there, or whose database does not
/// answer (documented once, here).
#[derive(utoipa::IntoResponses)]
#[allow(dead_code)] // Documentation: the answers are built by `ApiError`.
pub enum JobErrors {
    /// No such job (or, for a run, no such run of it)
    #[response(status = 404, content_type = "application/problem+json")]
    NotFound(ProblemDetails),
    /// The job was removed when its time to live ended
    #[response(status = 410, content_type = "application/problem+json")]
    Gone(ProblemDetails),
    /// The shared job database does not answer (see Retry-After)
    #[response(status = 503, content_type = "application/problem+json")]
    Unavailable(ProblemDetails),
}
