//! The routes, the OpenAPI document generated from them, and the whole
//! application with its middleware.

use std::sync::Arc;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::HeaderName;
use axum::middleware;
use tower_http::compression::CompressionLayer;
use tower_http::decompression::RequestDecompressionLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa::openapi::OpenApi as OpenApiDoc;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use utoipa_swagger_ui::SwaggerUi;

use super::config::ServeConfig;
use super::error::{self, ApiError};
use super::state::AppState;
use super::{contract, dashboard, jobs, meta, middleware as layers, series, simulations};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "torquelab",
        description = "Simulation of robot manipulators under model-based tracking control: computed torque control \
                       with an adaptive fuzzy compensator, and its baselines. Every error is application/problem+json \
                       (RFC 9457) with JSON Pointers to the offending fields."
    ),
    tags(
        (name = "simulations", description = "One run, answered synchronously"),
        (name = "jobs", description = "Batches, sweeps, Monte Carlo studies, tunes and leagues on the worker pool"),
        (name = "presets", description = "Ready-to-run specs (the paper's cases, the library arms), the model library, and controllers to start from"),
        (name = "models", description = "Evaluating a robot model at a state"),
        (name = "operations", description = "Health, readiness, metrics")
    )
)]
struct ApiDoc;

/// The routes and the OpenAPI document generated from them.
fn routes(state: &AppState) -> (Router<AppState>, OpenApiDoc) {
    let v1 = OpenApiRouter::new()
        .routes(routes!(simulations::create))
        .routes(routes!(jobs::create, jobs::list))
        .routes(routes!(jobs::get, jobs::cancel))
        .routes(routes!(jobs::run_result))
        .routes(routes!(series::series))
        .routes(routes!(jobs::best))
        .routes(routes!(jobs::events))
        .routes(routes!(meta::list_presets))
        .routes(routes!(meta::get_preset))
        .routes(routes!(meta::list_models))
        .routes(routes!(meta::get_model))
        .routes(routes!(meta::list_controllers))
        .routes(routes!(meta::inspect))
        .routes(routes!(meta::identify))
        .route_layer(middleware::from_fn_with_state(state.clone(), layers::require_token));
    let open = OpenApiRouter::new()
        .routes(routes!(meta::healthz))
        .routes(routes!(meta::readyz))
        .routes(routes!(meta::metrics));
    let (router, mut api) =
        OpenApiRouter::with_openapi(ApiDoc::openapi()).merge(v1).merge(open).split_for_parts();
    decorate(&mut api);
    (router, api)
}

/// The bearer scheme and the preset request examples.
fn decorate(api: &mut OpenApiDoc) {
    let components = api.components.get_or_insert_with(Default::default);
    components.add_security_scheme(
        "bearer",
        SecurityScheme::Http(
            HttpBuilder::new()
                .scheme(HttpAuthScheme::Bearer)
                .description(Some(
                    "Required on /v1 when the server runs with --api-token (TORQUELAB_API_TOKEN)",
                ))
                .build(),
        ),
    );
    let examples: Vec<(String, utoipa::openapi::example::Example)> = crate::presets::all()
        .into_iter()
        .map(|p| {
            let example = utoipa::openapi::example::ExampleBuilder::new()
                .summary(p.description)
                .value(Some(serde_json::to_value(&p.spec).expect("presets serialise")))
                .build();
            (p.name.to_string(), example)
        })
        .collect();
    if let Some(post) = api.paths.paths.get_mut("/v1/simulations").and_then(|item| item.post.as_mut())
        && let Some(utoipa::openapi::RefOr::T(body)) = post.request_body.as_mut()
        && let Some(utoipa::openapi::RefOr::T(content)) = body.content.get_mut("application/json")
    {
        content.examples.extend(examples.into_iter().map(|(k, v)| (k, utoipa::openapi::RefOr::T(v))));
    }
}

/// The request bodies checked against the document's schemas.
pub(super) const BODIES: [&str; 3] = ["SimulationSpec", "JobRequest", "InspectRequest"];

/// The OpenAPI document of the service (as served at /openapi.json).
pub fn openapi() -> serde_json::Value {
    let state = AppState::new(ServeConfig { workers: Some(1), in_memory: true, ..ServeConfig::default() });
    finished(routes(&state).1)
}

/// utoipa's document with [`contract::finish`] applied.
fn finished(api: OpenApiDoc) -> serde_json::Value {
    contract::finish(serde_json::to_value(&api).expect("the document serialises"))
}

/// The whole application: routes, docs, middleware.
pub fn app(state: AppState) -> Router {
    let (router, api) = routes(&state);
    let document = finished(api);
    let schemas =
        state.body_schemas.get_or_init(|| Arc::new(contract::BodySchemas::new(&document, &BODIES))).clone();
    let request_id = HeaderName::from_static("x-request-id");
    let mut app = router
        .fallback(|| async { ApiError::NotFound("no such endpoint; see /docs".into()) })
        .layer(middleware::from_fn_with_state(state.clone(), layers::track))
        .layer(DefaultBodyLimit::max(state.config.max_body_bytes))
        .layer(axum::Extension(schemas))
        .with_state(state.clone())
        .merge(SwaggerUi::new("/docs").external_url_unchecked("/openapi.json", document))
        .merge(dashboard::router())
        // Request bodies in gzip or zstd are decoded (the body limit holds for what they decode
        // to); any other Content-Encoding is answered 415 with the Accept-Encoding it takes.
        .layer(RequestDecompressionLayer::new().gzip(true).zstd(true))
        .layer(middleware::map_response(error::problem_for_plain_errors))
        .layer(middleware::from_fn(error::internal_errors))
        .layer(CompressionLayer::new().gzip(true).zstd(true))
        .layer(TraceLayer::new_for_http())
        .layer(PropagateRequestIdLayer::new(request_id.clone()))
        .layer(SetRequestIdLayer::new(request_id, MakeRequestUuid));
    if let Some(cors) = layers::cors(&state.config.cors_origins) {
        app = app.layer(cors);
    }
    app
}
