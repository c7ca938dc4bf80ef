//! Service configuration: flags, each with a `TORQUELAB_*` environment variable and a default.

use std::net::SocketAddr;

/// `torquelab serve` settings.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeConfig {
    /// Address to listen on.
    #[arg(long, env = "TORQUELAB_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Worker threads for simulations (default: the number of cores).
    #[arg(long, env = "TORQUELAB_WORKERS")]
    pub workers: Option<usize>,
    /// Largest request body, bytes.
    #[arg(long, env = "TORQUELAB_MAX_BODY_BYTES", default_value_t = 8 * 1024 * 1024)]
    pub max_body_bytes: usize,
    /// Most integration steps of any one run.
    #[arg(long, env = "TORQUELAB_MAX_STEPS", default_value_t = 5_000_000)]
    pub max_steps: u64,
    /// Most steps of a run answered synchronously by POST /v1/simulations; larger runs go to /v1/jobs.
    #[arg(long, env = "TORQUELAB_MAX_SYNC_STEPS", default_value_t = 1_000_000)]
    pub max_sync_steps: u64,
    /// Most predicted CPU-seconds of any one run (the cost model of docs/deploy.md: joints,
    /// controller, integrator, steps, recorded samples); a run beyond it is refused with 422.
    #[arg(long, env = "TORQUELAB_MAX_RUN_COST", default_value_t = 600.0)]
    pub max_run_cost: f64,
    /// Most predicted CPU-seconds of a run answered synchronously by POST /v1/simulations;
    /// costlier runs go to /v1/jobs.
    #[arg(long, env = "TORQUELAB_MAX_SYNC_COST", default_value_t = 30.0)]
    pub max_sync_cost: f64,
    /// Most predicted CPU-seconds of all the runs of one job (a tune or league: every run it
    /// plans); the estimate is in POST /v1/jobs's answer.
    #[arg(long, env = "TORQUELAB_MAX_JOB_COST", default_value_t = 36_000.0)]
    pub max_job_cost: f64,
    /// Most numbers in one answer: a run's recorded values (samples x columns, checked before it
    /// runs) or an inspection's (n^2 + 4 n + 2); 422 beyond, saying how to ask for less.
    #[arg(long, env = "TORQUELAB_MAX_RESPONSE_VALUES", default_value_t = 4_000_000)]
    pub max_response_values: u64,
    /// Longest URDF in a request, bytes (422 beyond, before it is parsed).
    #[arg(long, env = "TORQUELAB_MAX_URDF_BYTES", default_value_t = 1 << 20)]
    pub max_urdf_bytes: usize,
    /// Most `<link>` elements in a URDF (fixed links count too: merging them costs work).
    #[arg(long, env = "TORQUELAB_MAX_URDF_LINKS", default_value_t = 512)]
    pub max_urdf_links: usize,
    /// Most recorded samples per run.
    #[arg(long, env = "TORQUELAB_MAX_RECORDED_SAMPLES", default_value_t = 1_000_000)]
    pub max_recorded_samples: u64,
    /// Most joints of an arm in a run or an inspection (422 beyond): a step costs n^2 to n^3 and an
    /// inspection's answer grows with n^3.
    #[arg(long, env = "TORQUELAB_MAX_JOINTS", default_value_t = 64)]
    pub max_joints: usize,
    /// Seconds a client has to send a request's headers; an idle keep-alive connection is also
    /// closed after this long without a new request (event streams are not affected: they are
    /// answers being written). Slow or stalled clients cannot hold connections open.
    #[arg(long, env = "TORQUELAB_HEADER_READ_TIMEOUT_S", default_value_t = 10.0)]
    pub header_read_timeout_s: f64,
    /// Most open connections; a connection past the cap is closed at once (the client may retry).
    #[arg(long, env = "TORQUELAB_MAX_CONNECTIONS", default_value_t = 1024)]
    pub max_connections: usize,
    /// Most runs in one job planned run by run (each with its spec, its row and its full
    /// result). A job of more runs than --study-above-runs is a study instead.
    #[arg(long, env = "TORQUELAB_MAX_RUNS_PER_JOB", default_value_t = 20_000)]
    pub max_runs_per_job: usize,
    /// Sweeps, Monte Carlo studies, tunes and leagues of more runs than this are studies: their
    /// runs are planned, claimed and run in shards, their table kept as Parquet objects in the
    /// results store, their summary from merged sketches (docs/scale.md; a tune's or league's
    /// shards are appended a generation at a time). At or below it they run run by run.
    #[arg(long, env = "TORQUELAB_STUDY_ABOVE_RUNS", default_value_t = 20_000)]
    pub study_above_runs: usize,
    /// Most runs of one study (its predicted cost is held to --max-job-cost as well).
    #[arg(long, env = "TORQUELAB_MAX_STUDY_RUNS", default_value_t = 10_000_000)]
    pub max_study_runs: usize,
    /// Most recorded values a study's kept series may hold (the runs named by its
    /// `keep_series` times a run's recorded values; 10^8 values are 0.8 GB before compression).
    #[arg(long, env = "TORQUELAB_MAX_KEPT_SERIES_VALUES", default_value_t = 1e8)]
    pub max_kept_series_values: f64,
    /// Where studies' tables are kept: `s3://BUCKET/PREFIX` (S3-compatible object storage;
    /// endpoint, region and credentials from the `AWS_*` environment variables), `file:///DIR`,
    /// or by default `DATA_DIR/results` (in memory with --in-memory).
    #[arg(long, env = "TORQUELAB_RESULTS_URL")]
    pub results_url: Option<String>,
    /// Most job runs waiting in the queue (over all jobs); beyond it submissions get 503.
    #[arg(long, env = "TORQUELAB_MAX_QUEUED_RUNS", default_value_t = 100_000)]
    pub max_queued_runs: usize,
    /// Most synchronous runs waiting for a worker; beyond it requests get 503.
    #[arg(long, env = "TORQUELAB_MAX_QUEUED_SYNC", default_value_t = 64)]
    pub max_queued_sync: usize,
    /// Time limit of a synchronous run, seconds (503 after it, with the run stopped).
    #[arg(long, env = "TORQUELAB_SYNC_TIMEOUT_S", default_value_t = 60.0)]
    pub sync_timeout_s: f64,
    /// On SIGTERM, how long running work may continue before it is cancelled, seconds.
    #[arg(long, env = "TORQUELAB_GRACE_PERIOD_S", default_value_t = 30.0)]
    pub grace_period_s: f64,
    /// Allowed CORS origins, comma-separated ("*" for any). Default: CORS off.
    #[arg(long, env = "TORQUELAB_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Directory of the job database (SQLite, `torquelab.db`, WAL mode): jobs and their
    /// results survive restarts and crashes.
    #[arg(long, env = "TORQUELAB_DATA_DIR", default_value = "torquelab-data")]
    pub data_dir: std::path::PathBuf,
    /// Keep jobs in memory only (lost on restart); for tests and throwaway use.
    #[arg(long, env = "TORQUELAB_IN_MEMORY")]
    pub in_memory: bool,
    /// Time to live of a finished job and its results, seconds; afterwards the job
    /// answers 410 Gone. Default: kept until the database is removed.
    #[arg(long, env = "TORQUELAB_RESULT_TTL_S")]
    pub result_ttl_s: Option<f64>,
    /// PostgreSQL URL of a job queue shared with other nodes (`postgres://user@host/db`):
    /// jobs live there instead of the data dir, and any number of API nodes and
    /// `torquelab worker` processes share them.
    #[arg(long, env = "TORQUELAB_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<String>,
    /// With --database-url: only serve the API; leave job runs to the workers.
    #[arg(long, env = "TORQUELAB_API_ONLY", requires = "database_url")]
    pub api_only: bool,
    /// With --database-url: how shared runs are claimed and held.
    #[command(flatten)]
    pub claims: ClaimArgs,
    /// Bearer token required on every /v1 endpoint (health, metrics and docs stay open).
    #[arg(long, env = "TORQUELAB_API_TOKEN", hide_env_values = true)]
    pub api_token: Option<String>,
    /// A JSON file of named tokens with quotas (requests per second, active jobs, queued
    /// CPU-seconds; docs/deploy.md), each accepted on /v1 beside --api-token.
    #[arg(long, env = "TORQUELAB_TOKENS_FILE")]
    pub tokens_file: Option<std::path::PathBuf>,
    /// The tokens read from `tokens_file` (filled in by `serve`).
    #[arg(skip)]
    pub tokens: Vec<super::quota::TokenSpec>,
}

impl Default for ServeConfig {
    fn default() -> Self {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Wrapper {
            #[command(flatten)]
            config: ServeConfig,
        }
        Wrapper::parse_from(["torquelab"]).config
    }
}

impl ServeConfig {
    /// The limits runs are validated and accepted under.
    pub fn limits(&self) -> crate::spec::Limits {
        crate::spec::Limits {
            max_steps: self.max_steps,
            max_recorded_samples: self.max_recorded_samples,
            max_joints: self.max_joints,
            max_run_cost_s: self.max_run_cost,
            max_response_values: self.max_response_values,
            max_urdf_bytes: self.max_urdf_bytes,
            max_urdf_links: self.max_urdf_links,
            ..crate::spec::Limits::default()
        }
    }

    /// The node this configuration starts: its pool, limits, retention, queue bound, and a
    /// worker unless `--api-only`; every node with an API drives tunes.
    pub fn node(&self) -> crate::node::NodeConfig {
        crate::node::NodeConfig {
            threads: self.worker_count(),
            max_queued_sync: self.max_queued_sync,
            limits: self.limits(),
            result_ttl_s: self.result_ttl_s,
            max_queued_runs: self.max_queued_runs,
            job_limits: crate::jobs::JobLimits {
                max_runs: self.max_runs_per_job,
                max_study_runs: self.max_study_runs,
                max_kept_series_values: self.max_kept_series_values,
                max_cost_s: self.max_job_cost,
            },
            worker: (!self.api_only).then(|| self.claims.worker(Some(self.grace_period_s))),
            drive_tunes: true,
            name: crate::jobs::worker::worker_name(),
            studies: None,
        }
    }

    /// Where this node keeps studies' tables: --results-url, else `DATA_DIR/results` (in
    /// memory with --in-memory).
    pub fn results_store(&self) -> Result<crate::results::ResultsStore, crate::results::ResultsError> {
        match (&self.results_url, self.in_memory) {
            (Some(url), _) => crate::results::ResultsStore::from_url(url),
            (None, true) => Ok(crate::results::ResultsStore::in_memory()),
            (None, false) => crate::results::ResultsStore::local(&self.data_dir.join("results")),
        }
    }

    /// The worker count actually used.
    pub fn worker_count(&self) -> usize {
        self.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get())).max(1)
    }
}

/// How a node claims runs from the shared queue (`serve --database-url`, `worker`).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct ClaimArgs {
    /// Lease on claimed runs, seconds: a crashed worker's runs are claimed again this long after its last renewal.
    #[arg(long, env = "TORQUELAB_LEASE_S", default_value_t = 30.0)]
    pub lease_s: f64,
    /// Runs claimed ahead of the worker threads (claimed together, in one chunk).
    #[arg(long, env = "TORQUELAB_CLAIM_CHUNK", default_value_t = 4)]
    pub claim_chunk: usize,
    /// How often an idle worker looks for runs, seconds.
    #[arg(long, env = "TORQUELAB_POLL_S", default_value_t = 0.25)]
    pub poll_s: f64,
}

impl ClaimArgs {
    /// The worker settings, with this grace period.
    pub fn worker(&self, grace_period_s: Option<f64>) -> crate::jobs::worker::WorkerConfig {
        crate::jobs::worker::WorkerConfig {
            lease_s: self.lease_s,
            chunk: self.claim_chunk,
            poll_s: self.poll_s,
            grace_period_s,
        }
    }
}
