//! The browser dashboard: the files under web/ and uPlot (installed from npm by
//! build.rs, pinned by web/package-lock.json), embedded into the binary at
//! build time so that `torquelab serve` needs nothing else at run time.

use axum::Router;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

/// One embedded file.
struct Asset {
    path: &'static str,
    content_type: &'static str,
    body: &'static [u8],
}

macro_rules! web {
    ($path:literal, $file:literal, $type:literal) => {
        Asset {
            path: $path,
            content_type: $type,
            body: include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/web/", $file)),
        }
    };
}

const ASSETS: &[Asset] = &[
    web!("/", "index.html", "text/html; charset=utf-8"),
    web!("/app.js", "app.js", "text/javascript; charset=utf-8"),
    web!("/charts.js", "charts.js", "text/javascript; charset=utf-8"),
    web!("/form.js", "form.js", "text/javascript; charset=utf-8"),
    web!("/style.css", "style.css", "text/css; charset=utf-8"),
    web!("/vendor/uPlot.esm.js", "node_modules/uplot/dist/uPlot.esm.js", "text/javascript; charset=utf-8"),
    web!("/vendor/uPlot.min.css", "node_modules/uplot/dist/uPlot.min.css", "text/css; charset=utf-8"),
];

fn serve(asset: &'static Asset) -> Response {
    (
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(asset.content_type)),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        ],
        asset.body,
    )
        .into_response()
}

/// GET routes for every dashboard file (no authentication: the page holds no
/// data; its API calls carry the token the user enters).
pub fn router<S: Clone + Send + Sync + 'static>() -> Router<S> {
    ASSETS
        .iter()
        .fold(Router::new(), |r, asset| r.route(asset.path, get(move || async move { serve(asset) })))
}
