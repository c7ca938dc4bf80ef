//! The HTTP service: axum router, handlers, problem+json errors, OpenAPI,
//! metrics. Handlers are thin: parse, validate, hand to `jobs`/`sim`, map the
//! result. Nothing here simulates.

pub mod config;
mod contract;
mod dashboard;
pub mod error;
mod extract;
mod jobs;
mod meta;
mod metrics;
pub mod quota;
mod series;
mod simulations;
pub mod worker;

use std::future::Future;
use std::ops::Deref;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{HeaderName, HeaderValue, Method, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use tokio::sync::watch;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;
use utoipa::openapi::OpenApi as OpenApiDoc;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
use utoipa_swagger_ui::SwaggerUi;

pub use config::ServeConfig;
use error::ApiError;
use metrics::HttpMetrics;

use crate::cluster::Cluster;
use crate::jobs::store::JobStore;
use crate::jobs::worker::WorkerStats;
use crate::jobs::{Executor, Jobs};
use crate::spec::Limits;
use crate::store::SqliteStore;

/// Shared state of one service instance.
pub struct Inner {
    /// The configuration it was started with.
    pub config: ServeConfig,
    /// The worker pool (synchronous runs, and the job runs this node's worker claims).
    pub executor: Arc<Executor>,
    /// The jobs, on this node's store or the shared PostgreSQL queue.
    pub jobs: Jobs,
    /// Validation limits derived from the configuration.
    pub limits: Limits,
    metrics: HttpMetrics,
    /// What this node's worker has done (none with `--api-only`).
    worker_stats: Arc<WorkerStats>,
    /// This node's worker, while it runs.
    worker: std::sync::Mutex<Option<tokio::task::JoinHandle<()>>>,
    draining: AtomicBool,
    shutdown: watch::Sender<bool>,
    /// The accepted bearer tokens and their quotas; None: the API is open.
    tokens: Option<quota::Tokens>,
    /// Request bodies' schemas from the finished document (built with the first router).
    body_schemas: std::sync::OnceLock<Arc<contract::BodySchemas>>,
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
    /// Builds the pool and the registries for `config`; panics when the job
    /// database cannot be opened (see [`AppState::open`]).
    pub fn new(config: ServeConfig) -> Self {
        Self::open(config).unwrap_or_else(|e| panic!("{e}"))
    }

    /// Builds the pool and the registries for `config`, opening (and
    /// recovering from) the job database, or one in memory with `in_memory`.
    /// Within a Tokio runtime it starts the node's worker on it.
    pub fn open(config: ServeConfig) -> Result<Self, crate::store::StoreError> {
        let limits = Self::limits(&config);
        let max_runs = config.max_runs_per_job;
        let store = if config.in_memory {
            SqliteStore::in_memory()?
        } else {
            let replan = |request: &str| -> Option<Vec<String>> {
                let request: crate::sweep::JobRequest = serde_json::from_str(request).ok()?;
                let runs = crate::sweep::expand(&request, &limits, max_runs).ok()?;
                Some(runs.iter().map(|r| serde_json::to_string(&r.spec).expect("specs serialise")).collect())
            };
            SqliteStore::open(&config.data_dir.join("torquelab.db"), &replan)?
        };
        Ok(Self::assemble(config, Arc::new(store)))
    }

    /// Builds the pool and the registries for `config`, with jobs in the shared
    /// queue of `cluster`; within a Tokio runtime, and unless `--api-only`, it
    /// starts the node's worker on it.
    pub fn shared(config: ServeConfig, cluster: Cluster) -> Self {
        Self::assemble(config, Arc::new(cluster))
    }

    fn limits(config: &ServeConfig) -> Limits {
        Limits {
            max_steps: config.max_steps,
            max_recorded_samples: config.max_recorded_samples,
            max_joints: config.max_joints,
            max_run_cost_s: config.max_run_cost,
            max_response_values: config.max_response_values,
            max_urdf_bytes: config.max_urdf_bytes,
            max_urdf_links: config.max_urdf_links,
            ..Limits::default()
        }
    }

    fn assemble(config: ServeConfig, store: Arc<dyn JobStore>) -> Self {
        let executor = Arc::new(Executor::new(config.worker_count(), config.max_queued_sync));
        let limits = Self::limits(&config);
        let jobs = Jobs::new(store, limits, config.result_ttl_s, config.max_queued_runs);
        let config_tokens = (config.api_token.clone(), config.tokens.clone());
        let mut metrics = HttpMetrics::new(Arc::clone(&executor));
        let worker_stats = Arc::<WorkerStats>::default();
        if !config.api_only {
            metrics.count_worker(Arc::clone(&worker_stats));
        }
        let (shutdown, _) = watch::channel(false);
        let state = Self(Arc::new(Inner {
            config,
            executor,
            jobs,
            limits,
            metrics,
            worker_stats,
            worker: std::sync::Mutex::new(None),
            draining: AtomicBool::new(false),
            shutdown,
            tokens: quota::Tokens::new(config_tokens.0.as_deref(), &config_tokens.1),
            body_schemas: std::sync::OnceLock::new(),
        }));
        if tokio::runtime::Handle::try_current().is_ok() {
            // Tunes are driven on every node of their store (drivers agree; see jobs::tuning).
            state.jobs.drive_tunes(state.shutdown_signal());
            if !state.config.api_only {
                state.start_worker();
            }
        }
        state
    }

    /// Starts the node's worker on its store; it stops claiming when shutdown begins.
    fn start_worker(&self) {
        // On a store in memory the worker never releases runs (there is no next
        // start): `serve_on` cancels the unfinished jobs when the grace period ends.
        let grace = (!self.jobs.store().is_ephemeral()).then_some(self.config.grace_period_s);
        let config = self.config.claims.worker(grace);
        let (store, executor, stop) =
            (Arc::clone(self.jobs.store()), Arc::clone(&self.executor), self.shutdown_signal());
        let (me, stats) = (crate::jobs::worker::worker_name(), Arc::clone(&self.worker_stats));
        let worker = tokio::spawn(async move {
            crate::jobs::worker::work(store, executor, &me, config, stats, stop).await
        });
        *self.worker.lock().expect("worker lock") = Some(worker);
    }

    /// True once shutdown has begun.
    pub fn is_draining(&self) -> bool {
        self.draining.load(Ordering::Acquire)
    }

    fn refuse_when_draining(&self) -> Result<(), ApiError> {
        if self.is_draining() {
            return Err(ApiError::Unavailable {
                detail: "the server is shutting down".into(),
                retry_after: Some(5),
            });
        }
        Ok(())
    }

    /// Marks the service as draining and ends event streams.
    pub fn begin_shutdown(&self) {
        self.draining.store(true, Ordering::Release);
        self.shutdown.send_replace(true);
    }

    /// Resolves when shutdown begins.
    fn shutdown_signal(&self) -> impl Future<Output = ()> + Send + 'static + use<> {
        let mut rx = self.shutdown.subscribe();
        async move {
            let _ = rx.wait_for(|stopping| *stopping).await;
        }
    }
}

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
        (name = "jobs", description = "Batches, sweeps and Monte Carlo studies on the worker pool"),
        (name = "presets", description = "Ready-to-run specs (the paper's cases, the library arms) and the model library"),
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
        .routes(routes!(meta::inspect))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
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
    let schemas = state
        .body_schemas
        .get_or_init(|| {
            let bodies = ["SimulationSpec", "JobRequest", "InspectRequest"];
            Arc::new(contract::BodySchemas::new(&document, &bodies))
        })
        .clone();
    let request_id = HeaderName::from_static("x-request-id");
    let mut app = router
        .fallback(|| async { ApiError::NotFound("no such endpoint; see /docs".into()) })
        .layer(middleware::from_fn_with_state(state.clone(), metrics::track))
        .layer(DefaultBodyLimit::max(state.config.max_body_bytes))
        .layer(axum::Extension(schemas))
        .with_state(state.clone())
        .merge(SwaggerUi::new("/docs").external_url_unchecked("/openapi.json", document))
        .merge(dashboard::router())
        .layer(middleware::map_response(error::problem_for_plain_errors))
        .layer(middleware::from_fn(error::internal_errors))
        .layer(CompressionLayer::new().gzip(true).zstd(true))
        .layer(TraceLayer::new_for_http())
        .layer(PropagateRequestIdLayer::new(request_id.clone()))
        .layer(SetRequestIdLayer::new(request_id, MakeRequestUuid));
    if let Some(cors) = cors(&state.config.cors_origins) {
        app = app.layer(cors);
    }
    app
}

fn cors(origins: &[String]) -> Option<CorsLayer> {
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
async fn require_token(State(state): State<AppState>, mut request: Request, next: Next) -> Response {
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

/// Serves on `listener` until `stop` resolves, then drains: no new
/// connections, event streams closed, in-flight requests answered, running
/// work given the grace period before it is cancelled.
pub async fn serve_on(
    listener: tokio::net::TcpListener,
    state: AppState,
    stop: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    if state.config.result_ttl_s.is_some() {
        // Reads answer expired jobs as expired; this removes them (never a GET).
        state.jobs.purge_periodically(PURGE_EVERY);
    }
    accept(listener, &state, stop).await?;
    // The worker stops claiming; on a durable store it finishes or releases
    // the runs it holds within the grace period (unstarted runs stay queued
    // for the next start). A store in memory has no next start: once the
    // grace period is over its unfinished jobs are cancelled.
    let worker = state.worker.lock().expect("worker lock").take();
    if let Some(mut worker) = worker {
        if state.jobs.store().is_ephemeral() {
            let grace = Duration::from_secs_f64(state.config.grace_period_s);
            let ended = tokio::time::timeout(grace, &mut worker).await.is_ok();
            if let Err(e) = state.jobs.cancel_all().await {
                tracing::error!("cancelling jobs at shutdown: {e}");
            }
            if !ended {
                tracing::warn!("grace period over: the jobs still running were cancelled");
                let _ = worker.await;
            }
        } else {
            let _ = worker.await;
        }
    }
    Ok(())
}

/// Accepts connections until `stop` resolves, then drains: no new connections,
/// event streams closed, in-flight requests answered. Each connection has the
/// header-read timeout (which also closes idle keep-alive connections), and
/// connections past `--max-connections` are closed at once.
async fn accept(
    listener: tokio::net::TcpListener,
    state: &AppState,
    stop: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
    let app = app(state.clone());
    let permits = Arc::new(tokio::sync::Semaphore::new(state.config.max_connections.max(1)));
    let mut builder = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(Duration::from_secs_f64(state.config.header_read_timeout_s.max(0.001)));
    builder.http2().timer(TokioTimer::new());
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    tokio::pin!(stop);
    loop {
        let (stream, _) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(accepted) => accepted,
                Err(e) => {
                    // Out of descriptors, say: wait a moment instead of spinning.
                    tracing::warn!("accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut stop => break,
        };
        let Ok(permit) = Arc::clone(&permits).try_acquire_owned() else {
            state.metrics.count_refused_connection();
            drop(stream);
            continue;
        };
        let service = hyper_util::service::TowerToHyperService::new(app.clone());
        let connection = builder.serve_connection_with_upgrades(TokioIo::new(stream), service).into_owned();
        let connection = graceful.watch(connection);
        tokio::spawn(async move {
            let _ = connection.await;
            drop(permit);
        });
    }
    drop(listener);
    tracing::info!("shutting down: draining");
    state.begin_shutdown();
    graceful.shutdown().await;
    Ok(())
}

/// How often a node with a result time to live removes expired jobs.
const PURGE_EVERY: Duration = Duration::from_secs(1);

/// `torquelab serve`: binds, serves, and shuts down cleanly on SIGTERM or Ctrl-C.
pub async fn serve(mut config: ServeConfig) -> std::io::Result<()> {
    if let Some(path) = &config.tokens_file {
        config.tokens = quota::Tokens::read_file(path).map_err(std::io::Error::other)?;
        tracing::info!(tokens = config.tokens.len(), "tokens read from {}", path.display());
    }
    let listener = tokio::net::TcpListener::bind(config.listen).await?;
    tracing::info!(address = %listener.local_addr()?, workers = config.worker_count(), "torquelab listening");
    let state = match &config.database_url {
        Some(url) => {
            let connections = config.worker_count() as u32 + 8;
            let name = format!("torquelab serve {}", std::process::id());
            let cluster = Cluster::connect(url, connections, &name).await.map_err(std::io::Error::other)?;
            AppState::shared(config, cluster)
        }
        None => AppState::open(config).map_err(std::io::Error::other)?,
    };
    serve_on(listener, state, termination()).await
}

/// Resolves on SIGTERM or Ctrl-C.
pub async fn termination() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
}
