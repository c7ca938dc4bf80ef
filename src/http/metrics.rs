//! Prometheus metrics (prometheus-client): requests by route and status,
//! latency, queue depth, runs finished and simulation steps; on the shared
//! queue, its depth and what this process's worker did.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeLabelSet, EncodeMetric};
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::{ConstGauge, Gauge};
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

use crate::jobs::Executor;
use crate::jobs::worker::WorkerStats;

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    route: String,
    method: String,
    status: u16,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RouteLabels {
    route: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StateLabels {
    state: &'static str,
}

/// The service's metric registry.
pub struct HttpMetrics {
    registry: Registry,
    requests: Family<RequestLabels, Counter>,
    latency: Family<RouteLabels, Histogram, fn() -> Histogram>,
    shared_runs: SharedQueueGauge,
    refused_connections: Counter,
}

/// The metric registry of a `torquelab worker` process: its pool, its claims
/// and writes, and the shared queue.
pub struct WorkerMetrics {
    registry: Registry,
    shared_runs: SharedQueueGauge,
}

impl WorkerMetrics {
    pub fn new(jobs: Arc<Executor>, stats: Arc<WorkerStats>) -> Self {
        let mut registry = Registry::with_prefix("torquelab");
        registry.register_collector(Box::new(PoolCollector(jobs)));
        registry.register_collector(Box::new(WorkerCollector(stats)));
        let shared_runs = SharedQueueGauge::register(&mut registry);
        Self { registry, shared_runs }
    }

    /// Sets the shared queue's counts of queued and running runs.
    pub fn set_shared_queue(&self, queued: i64, running: i64) {
        self.shared_runs.set(queued, running);
    }

    /// The text exposition.
    pub fn render(&self) -> String {
        render(&self.registry)
    }
}

/// Runs in the shared queue by state, read from the database at each scrape.
struct SharedQueueGauge(Family<StateLabels, Gauge>);

impl SharedQueueGauge {
    fn register(registry: &mut Registry) -> Self {
        let family = Family::<StateLabels, Gauge>::default();
        registry.register(
            "shared_queue_runs",
            "Runs in the shared PostgreSQL queue by state, over all nodes (with --database-url; read at each scrape)",
            family.clone(),
        );
        Self(family)
    }

    fn set(&self, queued: i64, running: i64) {
        self.0.get_or_create(&StateLabels { state: "queued" }).set(queued);
        self.0.get_or_create(&StateLabels { state: "running" }).set(running);
    }
}

fn render(registry: &Registry) -> String {
    let mut out = String::new();
    prometheus_client::encoding::text::encode(&mut out, registry).expect("writing to a String");
    out
}

impl HttpMetrics {
    /// A registry reading pool and run counters from `jobs` at each scrape.
    pub fn new(jobs: Arc<Executor>) -> Self {
        let mut registry = Registry::with_prefix("torquelab");
        let requests = Family::<RequestLabels, Counter>::default();
        registry.register("http_requests", "HTTP requests by route, method and status", requests.clone());
        let latency = Family::<RouteLabels, Histogram, fn() -> Histogram>::new_with_constructor(|| {
            Histogram::new(exponential_buckets(0.0005, 2.0, 18))
        });
        registry.register("http_request_duration_seconds", "HTTP request latency by route", latency.clone());
        registry.register_collector(Box::new(PoolCollector(jobs)));
        let shared_runs = SharedQueueGauge::register(&mut registry);
        let refused_connections = Counter::default();
        registry.register(
            "refused_connections",
            "Connections closed at once because --max-connections were open",
            refused_connections.clone(),
        );
        Self { registry, requests, latency, shared_runs, refused_connections }
    }

    /// Counts a connection closed at once over the connection cap.
    pub fn count_refused_connection(&self) {
        self.refused_connections.inc();
    }

    /// Adds the counters of the worker this node runs on the shared queue.
    pub fn count_worker(&mut self, stats: Arc<WorkerStats>) {
        self.registry.register_collector(Box::new(WorkerCollector(stats)));
    }

    /// Sets the shared queue's counts of queued and running runs.
    pub fn set_shared_queue(&self, queued: i64, running: i64) {
        self.shared_runs.set(queued, running);
    }

    /// The text exposition.
    pub fn render(&self) -> String {
        render(&self.registry)
    }
}

#[derive(Debug)]
struct PoolCollector(Arc<Executor>);

impl Collector for PoolCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let (interactive, batch, running) = self.0.load();
        let stats = &self.0.stats;
        let steps = stats.steps.load(Ordering::Relaxed);
        let busy = stats.busy_micros.load(Ordering::Relaxed) as f64 * 1e-6;
        let gauges: [(&str, &str, f64); 5] = [
            ("queue_depth_sync", "Synchronous runs waiting for a worker", interactive as f64),
            ("queue_depth_jobs", "Job runs waiting for a worker", batch as f64),
            ("runs_in_progress", "Runs on a worker now", running as f64),
            ("workers", "Worker threads", self.0.workers() as f64),
            (
                "simulation_steps_per_second",
                "Integration steps per second of worker time, over all finished runs",
                if busy > 0.0 { steps as f64 / busy } else { 0.0 },
            ),
        ];
        for (name, help, value) in gauges {
            let g = ConstGauge::new(value);
            g.encode(encoder.encode_descriptor(name, help, None, g.metric_type())?)?;
        }
        let counters: [(&str, &str, u64); 3] = [
            ("runs_started", "Runs started on a worker", stats.runs_started.load(Ordering::Relaxed)),
            ("runs_finished", "Runs finished (any status)", stats.runs_finished.load(Ordering::Relaxed)),
            ("simulation_steps", "Integration steps of finished runs", steps),
        ];
        for (name, help, value) in counters {
            let c = ConstCounter::new(value);
            c.encode(encoder.encode_descriptor(name, help, None, c.metric_type())?)?;
        }
        Ok(())
    }
}

#[derive(Debug)]
struct WorkerCollector(Arc<WorkerStats>);

impl Collector for WorkerCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let s = &self.0;
        let held = ConstGauge::new(s.held.load(Ordering::Relaxed) as f64);
        let help = "Shared-queue runs this worker holds: running, or finished and not yet written";
        held.encode(encoder.encode_descriptor("worker_runs_held", help, None, held.metric_type())?)?;
        let counters: [(&str, &str, &std::sync::atomic::AtomicU64); 9] = [
            (
                "worker_runs_claimed",
                "Runs claimed from the shared queue (a run claimed again counts again)",
                &s.claimed,
            ),
            ("worker_claim_errors", "Claims that failed (the database did not answer)", &s.claim_errors),
            ("worker_results_written", "Results this worker wrote", &s.written),
            (
                "worker_results_refused",
                "Results not written: the run was already finished by another worker, or cancelled",
                &s.refused,
            ),
            (
                "worker_result_write_retries",
                "Writes of a result tried again after an error",
                &s.write_retries,
            ),
            (
                "worker_results_abandoned",
                "Results given up after every retry (the run is claimed again when its lease runs out)",
                &s.abandoned,
            ),
            ("worker_runs_lost", "Runs stopped because their lease went to another worker", &s.lost),
            ("worker_runs_cancelled", "Runs stopped because their job was cancelled", &s.cancelled),
            ("worker_runs_released", "Runs put back in the queue on shutdown", &s.released),
        ];
        for (name, help, value) in counters {
            let c = ConstCounter::new(value.load(Ordering::Relaxed));
            c.encode(encoder.encode_descriptor(name, help, None, c.metric_type())?)?;
        }
        Ok(())
    }
}

impl HttpMetrics {
    /// Counts one answered request of `route` and `method`, with its status and how long it took.
    pub fn record(&self, route: String, method: String, status: u16, elapsed: std::time::Duration) {
        self.requests.get_or_create(&RequestLabels { route: route.clone(), method, status }).inc();
        self.latency.get_or_create(&RouteLabels { route }).observe(elapsed.as_secs_f64());
    }
}
