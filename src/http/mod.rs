//! The HTTP service: axum router, handlers, problem+json errors, OpenAPI,
//! metrics. Handlers are thin: parse, validate, hand to `jobs`/`sim`, map the
//! result. Nothing here simulates, and nothing here starts a node (that is
//! [`crate::node`]).
//!
//! - [`state`]: what every handler shares ([`AppState`]);
//! - [`routes`]: the routes, the OpenAPI document, the application with its layers;
//! - [`middleware`]: CORS and the bearer-token check;
//! - [`server`]: the connection loop, serving and draining;
//! - the handlers: `simulations`, `jobs`, `series`, `meta`; what they share to answer
//!   in a negotiated format is `answer`;
//! - [`operator`]: the health and metrics face of a node without an API.

mod answer;
pub mod config;
mod contract;
mod dashboard;
pub mod error;
mod extract;
mod jobs;
mod meta;
pub mod metrics;
mod middleware;
pub mod operator;
pub mod quota;
mod routes;
mod series;
mod server;
mod simulations;
mod state;

pub use config::ServeConfig;
pub use routes::{app, openapi};
pub use server::{serve, serve_on, termination};
pub use state::{AppState, Inner};

/// Reads a request (a spec, a job file) from JSON exactly as the server reads its body
/// ([`extract::read_body`]): the same problems, at the same pointers, for the CLI's files.
pub fn read_request<T: serde::de::DeserializeOwned + utoipa::ToSchema>(
    json: &[u8],
) -> Result<T, Vec<crate::spec::Problem>> {
    static SCHEMAS: std::sync::OnceLock<contract::BodySchemas> = std::sync::OnceLock::new();
    let schemas = SCHEMAS.get_or_init(|| contract::BodySchemas::new(&openapi(), &routes::BODIES));
    extract::read_body(Some(schemas), &T::name(), json).map_err(|refusal| match refusal {
        extract::Refusal::Malformed(problem) => vec![problem],
        extract::Refusal::Invalid(problems) => problems,
    })
}
