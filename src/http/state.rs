//! The state every handler shares: the configuration, the node (pool, jobs,
//! worker), the limits, the metrics, the tokens, and whether shutdown has begun.

use std::future::Future;
use std::ops::Deref;
use std::sync::Arc;

use super::config::ServeConfig;
use super::contract;
use super::error::ApiError;
use super::metrics::HttpMetrics;
use super::quota;
use crate::cluster::Cluster;
use crate::jobs::Jobs;
use crate::jobs::store::JobStore;
use crate::node::Node;
use crate::spec::Limits;

/// Shared state of one service instance.
pub struct Inner {
    /// The configuration it was started with.
    pub config: ServeConfig,
    /// The node: its pool, its jobs on this node's store or the shared queue, its worker.
    pub node: Node,
    pub(super) metrics: HttpMetrics,
    /// The accepted bearer tokens and their quotas; None: the API is open.
    pub(super) tokens: Option<quota::Tokens>,
    /// Request bodies' schemas from the finished document (built with the first router).
    pub(super) body_schemas: std::sync::OnceLock<Arc<contract::BodySchemas>>,
}

/// Cheap-to-clone handle on [`Inner`].
#[derive(Clone)]
pub struct AppState(Arc<Inner>);

impl Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// Builds the node for `config`; panics when the job database cannot be opened (see
    /// [`AppState::open`]).
    pub fn new(config: ServeConfig) -> Self {
        Self::open(config).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Builds the node for `config`, opening (and recovering from) the job database, or one
    /// in memory with `in_memory`. Within a Tokio runtime the node's worker starts on it.
    pub fn open(config: ServeConfig) -> Result<Self, crate::jobs::StoreError> {
        let path = (!config.in_memory).then(|| config.data_dir.join("torquelab.db"));
        let store = crate::node::open_sqlite(path.as_deref(), config.limits(), config.max_runs_per_job)?;
        let studies =
            Some((config.results_store().map_err(crate::jobs::StoreError::from)?, config.study_above_runs));
        Ok(Self::assemble(config, Arc::new(store), studies))
    }

    /// Builds the node for `config`, with jobs in the shared queue of `cluster`; within a
    /// Tokio runtime, and unless `--api-only`, the node's worker starts on it.
    /// Studies need a results store every node reaches (`--results-url`): without one, sweeps
    /// of any size run run by run on the shared queue.
    pub fn shared(config: ServeConfig, cluster: Cluster) -> Result<Self, crate::jobs::StoreError> {
        let studies = match &config.results_url {
            Some(_) => Some((
                config.results_store().map_err(crate::jobs::StoreError::from)?,
                config.study_above_runs,
            )),
            None => None,
        };
        Ok(Self::assemble(config, Arc::new(cluster), studies))
    }

    fn assemble(
        config: ServeConfig,
        store: Arc<dyn JobStore>,
        studies: Option<(crate::results::ResultsStore, usize)>,
    ) -> Self {
        let node = Node::start(store, crate::node::NodeConfig { studies, ..config.node() });
        let mut metrics = HttpMetrics::new(Arc::clone(&node.executor));
        if !config.api_only {
            metrics.count_worker(Arc::clone(&node.worker_stats));
        }
        let tokens = quota::Tokens::new(config.api_token.as_deref(), &config.tokens);
        Self(Arc::new(Inner { config, node, metrics, tokens, body_schemas: std::sync::OnceLock::new() }))
    }

    /// The job layer of this node.
    pub fn jobs(&self) -> &Jobs {
        &self.node.jobs
    }

    /// The limits runs are validated and accepted under (the node's, from the configuration).
    pub fn limits(&self) -> Limits {
        self.node.jobs.limits()
    }

    /// True once shutdown has begun (the node's stop: nothing else stops it).
    pub fn is_draining(&self) -> bool {
        self.node.is_stopping()
    }

    pub(super) fn refuse_when_draining(&self) -> Result<(), ApiError> {
        if self.is_draining() {
            return Err(ApiError::Unavailable {
                detail: "the server is shutting down".into(),
                retry_after: Some(5),
            });
        }
        Ok(())
    }

    /// Marks the service as draining, ends event streams and stops the node's worker claiming.
    pub fn begin_shutdown(&self) {
        self.node.begin_stop();
    }

    /// Resolves when shutdown begins.
    pub(super) fn shutdown_signal(&self) -> impl Future<Output = ()> + Send + 'static + use<> {
        self.node.stopping()
    }
}
