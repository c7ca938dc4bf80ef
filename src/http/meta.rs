//! Presets, health, readiness and metrics.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use std::time::Duration;

use super::error::{ApiError, AuthErrors, BodyErrors, ProblemDetails};
use super::state::AppState;
use crate::jobs::Jobs;
use crate::library::{self, LibraryModel};
use crate::presets;
use crate::spec::SimulationSpec;

/// A preset in the list.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PresetBrief {
    /// Name, for `/v1/presets/{name}` and `torquelab run --preset`.
    pub name: String,
    /// What it is.
    pub description: String,
}

/// A preset with its full spec.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PresetView {
    /// Name.
    pub name: String,
    /// What it is.
    pub description: String,
    /// The spec, ready to POST to /v1/simulations.
    pub spec: SimulationSpec,
}

/// The ready-made specs (the paper's cases).
#[utoipa::path(get, path = "/v1/presets", tag = "presets",
    responses((status = 200, description = "Every preset", body = Vec<PresetBrief>),
        AuthErrors),
    security((), ("bearer" = [])))]
pub async fn list_presets() -> Json<Vec<PresetBrief>> {
    Json(
        presets::all()
            .into_iter()
            .map(|p| PresetBrief { name: p.name.into(), description: p.description.into() })
            .collect(),
    )
}

/// The model library: published arms with their sources.
#[utoipa::path(get, path = "/v1/models", tag = "presets",
    responses((status = 200, description = "Every model of the library", body = Vec<LibraryModel>),
        AuthErrors),
    security((), ("bearer" = [])))]
pub async fn list_models() -> Json<Vec<LibraryModel>> {
    Json(library::all())
}

/// One library model, with its arm ready for `robot.nominal` or `robot.actual`.
#[utoipa::path(get, path = "/v1/models/{name}", tag = "presets",
    params(("name" = String, Path, description = "Model name, e.g. puma560")),
    responses((status = 200, description = "The model, its source and notes", body = LibraryModel),
        AuthErrors,
        (status = 404, description = "No such model", body = ProblemDetails, content_type = "application/problem+json")),
    security((), ("bearer" = [])))]
pub async fn get_model(Path(name): Path<String>) -> Result<Json<LibraryModel>, ApiError> {
    library::find(&name).map(Json).ok_or_else(|| {
        let names: Vec<&str> = library::all().iter().map(|m| m.name).collect();
        ApiError::NotFound(format!("no model {name:?}; models are {}", names.join(", ")))
    })
}

/// One preset's spec.
#[utoipa::path(get, path = "/v1/presets/{name}", tag = "presets",
    params(("name" = String, Path, description = "Preset name, e.g. paper-case-3")),
    responses((status = 200, description = "The preset and its full spec", body = PresetView),
        AuthErrors,
        (status = 404, description = "No such preset", body = ProblemDetails, content_type = "application/problem+json")),
    security((), ("bearer" = [])))]
pub async fn get_preset(Path(name): Path<String>) -> Result<Json<PresetView>, ApiError> {
    let p = presets::find(&name).ok_or_else(|| {
        let names: Vec<&str> = presets::all().iter().map(|p| p.name).collect();
        ApiError::NotFound(format!("no preset {name:?}; presets are {}", names.join(", ")))
    })?;
    Ok(Json(PresetView { name: p.name.into(), description: p.description.into(), spec: p.spec }))
}

/// The arm a list of controllers is sized for.
#[derive(Debug, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct Joints {
    /// Joints of the arm, from 1 to the server's `--max-joints` (422 otherwise). Default 2 (the
    /// paper's elbow).
    pub joints: Option<usize>,
}

/// One controller of every type, sized for an arm.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ControllerTemplates {
    /// The joints they are sized for.
    pub joints: usize,
    /// One controller of each type, in the order of `ControllerSpec`'s branches.
    pub controllers: Vec<crate::spec::ControllerSpec>,
}

/// A controller of every type to start from, sized for an arm of `joints` joints: the paper's
/// gains on the elbow, critically damped CTC gains (Kp = 25, Kv = 10) on any other arm. What the
/// dashboard's controller picker puts into the spec, and where a spec's missing per-joint members
/// come from (torque-level gains and inertias, given here for a joint of unit inertia, scaled by
/// the joint's M0_ii(q(0)) there).
#[utoipa::path(get, path = "/v1/controllers", operation_id = "list_controllers", tag = "presets",
    params(Joints),
    responses((status = 200, description = "One controller of each type", body = ControllerTemplates),
        (status = 400, description = "A query parameter that does not parse (`joints=abc`)", body = ProblemDetails, content_type = "application/problem+json"),
        (status = 422, description = "No joints, or more than the server's limit", body = ProblemDetails, content_type = "application/problem+json"),
        AuthErrors),
    security((), ("bearer" = [])))]
pub async fn list_controllers(
    State(state): State<AppState>,
    axum::extract::Query(query): axum::extract::Query<Joints>,
) -> Result<Json<ControllerTemplates>, ApiError> {
    let joints = query.joints.unwrap_or(2);
    let most = state.limits().max_joints;
    if joints == 0 || joints > most {
        return Err(ApiError::Invalid(vec![crate::spec::Problem::new(
            "",
            format!("joints must be from 1 to {most} (the server's --max-joints), got {joints}"),
        )]));
    }
    Ok(Json(ControllerTemplates { joints, controllers: crate::spec::controller_templates(joints) }))
}

/// Health and readiness answers.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Health {
    /// "ok"; "draining" while shutting down; "database unreachable" when the shared job database does not answer.
    pub status: String,
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", tag = "operations", responses((status = 200, description = "The process answers", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health { status: "ok".into() })
}

/// Readiness: 503 while draining for shutdown, or when the shared job database does not answer.
#[utoipa::path(get, path = "/readyz", tag = "operations",
    responses((status = 200, description = "Ready for requests", body = Health),
        (status = 503, description = "Draining, or the shared job database does not answer", body = Health)))]
pub async fn readyz(State(state): State<AppState>) -> Response {
    readiness(state.is_draining(), state.jobs()).await
}

/// The readiness answer of a node or worker: draining, or its database (if any) silent, is 503.
pub(super) async fn readiness(draining: bool, jobs: &Jobs) -> Response {
    let unready = |status: &str| (StatusCode::SERVICE_UNAVAILABLE, Json(Health { status: status.into() }));
    if draining {
        return unready("draining").into_response();
    }
    if !jobs.store_answers_within(DATABASE_PATIENCE).await {
        return unready("database unreachable").into_response();
    }
    Json(Health { status: "ok".into() }).into_response()
}

/// How long a health or metrics request waits for the shared database.
pub(super) const DATABASE_PATIENCE: Duration = Duration::from_secs(2);

/// Prometheus text exposition.
#[utoipa::path(get, path = "/metrics", tag = "operations",
    responses((status = 200, description = "Metrics in the OpenMetrics text format", body = String,
        content_type = "application/openmetrics-text; version=1.0.0; charset=utf-8")))]
pub async fn metrics(State(state): State<AppState>) -> Response {
    if let Some((queued, running)) = state.jobs().shared_queue_counts(DATABASE_PATIENCE).await {
        state.metrics.set_shared_queue(queued, running);
    }
    openmetrics(state.metrics.render())
}

/// A metrics exposition with its content type.
pub(super) fn openmetrics(text: String) -> Response {
    let mut response = text.into_response();
    response.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/openmetrics-text; version=1.0.0; charset=utf-8"),
    );
    response
}

/// M(q), C(q, qdot) qdot and G(q) of a model (two-link, DH or URDF) at one state.
#[utoipa::path(post, path = "/v1/inspect", tag = "models", operation_id = "inspect_model",
    request_body = crate::inspect::InspectRequest,
    responses((status = 200, description = "M(q), C(q, qdot) qdot, G(q), friction and energy at the state", body = crate::inspect::Inspection),
        BodyErrors,
        AuthErrors,
        (status = 422, description = "Invalid model or state", body = ProblemDetails, content_type = "application/problem+json")),
    security((), ("bearer" = [])))]
pub async fn inspect(
    State(state): State<AppState>,
    super::extract::JsonBody(request): super::extract::JsonBody<crate::inspect::InspectRequest>,
) -> Result<Json<crate::inspect::Inspection>, ApiError> {
    let limits = state.limits();
    let result = tokio::task::spawn_blocking(move || crate::inspect::inspect(&request, &limits)).await?;
    result.map(Json).map_err(ApiError::Invalid)
}

/// Identifies an arm's base parameters and joint friction from a log (columns of numbers),
/// by weighted least squares with their covariance. Answered in the request: the cost is a
/// few passes over the log, which the body limit bounds.
#[utoipa::path(post, path = "/v1/identify", tag = "models", operation_id = "identify_arm",
    request_body = crate::identify::IdentifyRequest,
    responses((status = 200, description = "The base parameters with their covariance, the identified arm, and the fit's figures", body = crate::identify::Identification),
        BodyErrors,
        AuthErrors,
        (status = 422, description = "An arm that is not a serial chain, a missing, misnamed or non-finite column, time that does not increase, or a log that does not excite every base parameter (named)", body = ProblemDetails, content_type = "application/problem+json")),
    security((), ("bearer" = [])))]
pub async fn identify(
    State(state): State<AppState>,
    super::extract::JsonBody(request): super::extract::JsonBody<crate::identify::IdentifyRequest>,
) -> Result<Json<crate::identify::Identification>, ApiError> {
    let limits = state.limits();
    let result =
        tokio::task::spawn_blocking(move || crate::identify::identify_request(&request, &limits)).await?;
    result.map(Json).map_err(ApiError::Invalid)
}
