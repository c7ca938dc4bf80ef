//! `torquelab worker`, and with `--listen` its small HTTP face for operators:
//! `/healthz` (the process answers), `/readyz` (503 while it shuts down or
//! its database does not answer) and `/metrics` (Prometheus: its pool, its
//! claims and writes, the shared queue). The claiming itself is
//! [`crate::jobs::worker`]; this serves nothing else.

use axum::Router;
use axum::extract::State;
use axum::response::Response;
use axum::routing::get;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::sync::watch;

use super::meta::{healthz, openmetrics, readiness, shared_queue_counts};
use super::metrics::WorkerMetrics;
use crate::cluster::Cluster;
use crate::jobs::Executor;
use crate::jobs::store::JobStore;
use crate::jobs::worker::{self, WorkerConfig, WorkerStats};

/// What the endpoints read.
struct Observed {
    cluster: Cluster,
    metrics: WorkerMetrics,
    stopping: watch::Receiver<bool>,
}

/// Connects to the queue at `url`, serves the endpoints above on `listen` if
/// given, and works the queue with `threads` simulation threads until `stop`
/// resolves (then shuts down as [`worker::work`] describes).
pub async fn run(
    url: &str,
    threads: usize,
    config: WorkerConfig,
    listen: Option<SocketAddr>,
    stop: impl Future<Output = ()>,
) -> std::io::Result<()> {
    let me = worker::worker_name();
    let cluster = Cluster::connect(url, threads as u32 + 2, &format!("torquelab worker {me}"))
        .await
        .map_err(std::io::Error::other)?;
    let executor = Arc::new(Executor::new(threads, 0));
    let stats = Arc::<WorkerStats>::default();
    let (stopping_tx, stopping) = watch::channel(false);
    if let Some(address) = listen {
        let listener = tokio::net::TcpListener::bind(address).await?;
        tracing::info!(address = %listener.local_addr()?, "worker health and metrics listening");
        let metrics = WorkerMetrics::new(Arc::clone(&executor), Arc::clone(&stats));
        let observed = Arc::new(Observed { cluster: cluster.clone(), metrics, stopping });
        // Served until the process exits, so that a draining worker stays observable.
        tokio::spawn(async move {
            if let Err(e) = axum::serve(listener, router(observed)).await {
                tracing::error!("worker health and metrics: {e}");
            }
        });
    }
    let stop = async move {
        stop.await;
        let _ = stopping_tx.send(true);
    };
    let store: Arc<dyn JobStore> = Arc::new(cluster);
    worker::work(store, executor, &me, config, stats, stop).await;
    Ok(())
}

fn router(observed: Arc<Observed>) -> Router {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .with_state(observed)
}

async fn readyz(State(observed): State<Arc<Observed>>) -> Response {
    let stopping = *observed.stopping.borrow();
    readiness(stopping, &observed.cluster as &dyn JobStore).await
}

async fn metrics(State(observed): State<Arc<Observed>>) -> Response {
    if let Some((queued, running)) = shared_queue_counts(&observed.cluster).await {
        observed.metrics.set_shared_queue(queued, running);
    }
    openmetrics(observed.metrics.render())
}
