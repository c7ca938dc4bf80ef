//! Middleware of the API: CORS, the bearer-token check with its request rate, and
//! the count and latency of every request.

use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderValue, Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tower_http::cors::{AllowOrigin, CorsLayer};

use super::error::ApiError;
use super::quota;
use super::state::AppState;

pub(super) fn cors(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([header::CONTENT_TYPE, header::AUTHORIZATION, header::ACCEPT]),
    )
}

/// Bearer-token check on /v1, in constant time, and the token's request rate;
/// the caller's name goes to the request's extensions and its log span.
pub(super) async fn require_token(
    State(state): State<AppState>,
    mut request: Request,
    next: Next,
) -> Response {
    use tracing::Instrument;
    let Some(tokens) = &state.tokens else { return next.run(request).await };
    let given = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
    match tokens.admit(given) {
        Ok(caller) => {
            let span = tracing::info_span!("caller", token = %caller.name);
            request.extensions_mut().insert(caller);
            next.run(request).instrument(span).await
        }
        Err(quota::Refusal::Unknown) => ApiError::Unauthorized.into_response(),
        Err(quota::Refusal::TooFast(wait)) => ApiError::TooMany {
            detail: "this token's request rate is exceeded; retry after the time in Retry-After".into(),
            retry_after: wait.as_secs_f64().ceil().max(1.0) as u64,
        }
        .into_response(),
    }
}

/// Records every request in the node's metrics (route, method, status, latency).
pub(super) async fn track(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let method = request.method().to_string();
    let started = Instant::now();
    let response = next.run(request).await;
    state.metrics.record(route, method, response.status().as_u16(), started.elapsed());
    response
}
