//! The operators' HTTP face of a node without an API (`torquelab worker
//! --listen`): `/healthz` (the process answers), `/readyz` (503 while it shuts
//! down or its database does not answer) and `/metrics` (Prometheus: its pool,
//! its claims and writes, the shared queue). It serves nothing else.

use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::response::Response;
use axum::routing::get;
use tokio::sync::watch;

use super::meta::{DATABASE_PATIENCE, healthz, openmetrics, readiness};
use super::metrics::WorkerMetrics;
use crate::jobs::Jobs;

/// What the endpoints read.
struct Observed {
    jobs: Jobs,
    metrics: WorkerMetrics,
    stopping: watch::Receiver<bool>,
}

/// The endpoints over the node's `jobs`, its `metrics`, and its stop (`stopping`).
pub fn router(jobs: Jobs, metrics: WorkerMetrics, stopping: watch::Receiver<bool>) -> Router {
    let observed = Arc::new(Observed { jobs, metrics, stopping });
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .with_state(observed)
}

async fn readyz(State(observed): State<Arc<Observed>>) -> Response {
    let stopping = *observed.stopping.borrow();
    readiness(stopping, &observed.jobs).await
}

async fn metrics_text(State(observed): State<Arc<Observed>>) -> Response {
    if let Some((queued, running)) = observed.jobs.shared_queue_counts(DATABASE_PATIENCE).await {
        observed.metrics.set_shared_queue(queued, running);
    }
    openmetrics(observed.metrics.render())
}
