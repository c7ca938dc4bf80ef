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

use super::meta::{healthz, openmetrics, readiness, shared_queue_counts};
use super::metrics::WorkerMetrics;
use crate::jobs::store::JobStore;

/// What the endpoints read.
struct Observed {
    store: Arc<dyn JobStore>,
    metrics: WorkerMetrics,
    stopping: watch::Receiver<bool>,
}

/// The endpoints over `store`, the node's `metrics`, and its stop (`stopping`).
pub fn router(store: Arc<dyn JobStore>, metrics: WorkerMetrics, stopping: watch::Receiver<bool>) -> Router {
    let observed = Arc::new(Observed { store, metrics, stopping });
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .with_state(observed)
}

async fn readyz(State(observed): State<Arc<Observed>>) -> Response {
    let stopping = *observed.stopping.borrow();
    readiness(stopping, observed.store.as_ref()).await
}

async fn metrics_text(State(observed): State<Arc<Observed>>) -> Response {
    if let Some((queued, running)) = shared_queue_counts(observed.store.as_ref()).await {
        observed.metrics.set_shared_queue(queued, running);
    }
    openmetrics(observed.metrics.render())
}
