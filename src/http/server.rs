//! The connection loop and the service's lifetime: binding, serving, draining.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use super::config::ServeConfig;
use super::quota;
use super::routes::app;
use super::state::AppState;
use crate::cluster::Cluster;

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
        state.jobs().purge_periodically(PURGE_EVERY);
    }
    accept(listener, &state, stop).await?;
    // The worker stops claiming and its runs get the grace period (see `Node::finish`).
    state.node.finish().await;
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
            AppState::shared(config, cluster).map_err(std::io::Error::other)?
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
