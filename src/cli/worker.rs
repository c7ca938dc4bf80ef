//! `torquelab worker`: a node ([`torquelab::node`]) on the shared PostgreSQL
//! queue with no API. With `--listen` it has a small HTTP face for operators
//! ([`torquelab::http::operator`]: `/healthz`, `/readyz`, `/metrics`). It claims
//! runs until its stop, then shuts down as [`Node::finish`] describes.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use torquelab::cluster::Cluster;
use torquelab::http::metrics::WorkerMetrics;
use torquelab::jobs::executor::Executor;
use torquelab::jobs::store::JobStore;
use torquelab::jobs::worker::{WorkerConfig, worker_name};
use torquelab::node::{Node, NodeConfig};
use torquelab::spec::Limits;

/// When a worker stops: at `signal`, or once it has been idle for `idle`.
pub struct Stop<F> {
    /// Resolves at SIGTERM (or Ctrl-C).
    pub signal: F,
    /// How long nothing may wait or run on the worker before it stops; None: never.
    pub idle: Option<Duration>,
}

/// How often an idle worker looks at its executor.
const IDLE_LOOK: Duration = Duration::from_millis(100);

/// Resolves once nothing has waited or run on `executor` for `idle`: its pool empty at every
/// look and no run finished in between.
async fn idle_for(executor: Arc<Executor>, idle: Option<Duration>) {
    let Some(idle) = idle else { return std::future::pending().await };
    let finished = || executor.stats.runs_finished.load(Ordering::Relaxed);
    let (mut since, mut seen) = (Instant::now(), finished());
    loop {
        tokio::time::sleep(IDLE_LOOK).await;
        let now = finished();
        if executor.load() != (0, 0, 0) || now != seen {
            (since, seen) = (Instant::now(), now);
        } else if since.elapsed() >= idle {
            return;
        }
    }
}

/// Connects to the queue at `url`, serves the operators' endpoints on `listen` if given, and
/// works the queue with `threads` simulation threads until it is told to stop.
pub async fn run(
    url: &str,
    threads: usize,
    claims: WorkerConfig,
    listen: Option<SocketAddr>,
    results: Option<torquelab::results::ResultsStore>,
    stop: Stop<impl Future<Output = ()>>,
) -> std::io::Result<()> {
    let name = worker_name();
    let cluster = Cluster::connect(url, threads as u32 + 2, &format!("torquelab worker {name}"))
        .await
        .map_err(std::io::Error::other)?;
    let store: Arc<dyn JobStore> = Arc::new(cluster);
    let config = NodeConfig {
        threads,
        max_queued_sync: 0,
        // Runs are claimed with the limits they were accepted under; these bound nothing here.
        limits: Limits::default(),
        result_ttl_s: None,
        max_queued_runs: usize::MAX,
        job_limits: torquelab::jobs::JobLimits::default(),
        worker: Some(claims),
        drive_tunes: false,
        name,
        // A worker admits nothing: the threshold is the API nodes'.
        studies: results.map(|r| (r, usize::MAX)),
    };
    let node = Node::start(store, config);
    if let Some(address) = listen {
        let listener = tokio::net::TcpListener::bind(address).await?;
        tracing::info!(address = %listener.local_addr()?, "worker health and metrics listening");
        let metrics = WorkerMetrics::new(Arc::clone(&node.executor), Arc::clone(&node.worker_stats));
        let router = torquelab::http::operator::router(node.jobs.clone(), metrics, node.watch_stop());
        // Served until the process exits, so that a draining worker stays observable.
        tokio::spawn(async move {
            if let Err(e) = axum::serve(listener, router).await {
                tracing::error!("worker health and metrics: {e}");
            }
        });
    }
    tokio::select! {
        () = stop.signal => {}
        () = idle_for(Arc::clone(&node.executor), stop.idle) => {
            tracing::info!("nothing to run for {:?}: stopping", stop.idle.unwrap_or_default());
        }
    }
    node.begin_stop();
    node.finish().await;
    Ok(())
}
