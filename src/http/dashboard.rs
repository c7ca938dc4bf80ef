//! The browser dashboard: every file at the top of web/, and the files it
//! imports from uPlot and three.js (installed from npm by build.rs, pinned by
//! web/package-lock.json) under /vendor/, embedded into the binary at build time by rust-embed, so
//! that `torquelab serve` needs nothing else at run time and a new file under
//! web/ is served without any list to edit.

use axum::Router;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use rust_embed::Embed;

/// The dashboard's own files (not its tests, benchmarks or npm packages).
#[derive(Embed)]
#[folder = "web/"]
#[exclude = "node_modules/*"]
#[exclude = "tests/*"]
#[exclude = "bench/*"]
#[exclude = "package.json"]
#[exclude = "package-lock.json"]
struct Page;

/// The front-end libraries the page imports, from npm.
#[derive(Embed)]
#[folder = "web/node_modules/uplot/dist/"]
#[include = "uPlot.esm.js"]
#[include = "uPlot.min.css"]
struct Vendor;

/// three.js (the 3-D arm view), its core and the orbit controls, at
/// /vendor/three/ under their paths in the package (the page's import map
/// resolves `three` to build/three.module.js).
#[derive(Embed)]
#[folder = "web/node_modules/three/"]
#[include = "build/three.module.js"]
#[include = "build/three.core.js"]
#[include = "examples/jsm/controls/OrbitControls.js"]
#[include = "LICENSE"]
struct Three;

fn serve(file: rust_embed::EmbeddedFile) -> Response {
    let mime = file.metadata.mimetype();
    let content_type =
        if mime.starts_with("text/") { format!("{mime}; charset=utf-8") } else { mime.to_string() };
    (
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_str(&content_type).expect("a MIME type is a header value"),
            ),
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        ],
        file.data,
    )
        .into_response()
}

/// The route of each embedded file (`index.html` also at `/`, `favicon.svg` also at
/// `/favicon.ico`) and the file.
fn files() -> impl Iterator<Item = (String, rust_embed::EmbeddedFile)> {
    let page = Page::iter().filter_map(|name| Some((format!("/{name}"), Page::get(&name)?)));
    let vendor = Vendor::iter()
        .filter_map(|name| Some((format!("/vendor/{name}"), Vendor::get(&name)?)))
        .chain(Three::iter().filter_map(|name| Some((format!("/vendor/three/{name}"), Three::get(&name)?))));
    let index = Page::get("index.html").map(|file| ("/".to_string(), file));
    // Browsers ask for /favicon.ico whatever the page links; it is the page's SVG icon.
    let icon = Page::get("favicon.svg").map(|file| ("/favicon.ico".to_string(), file));
    page.chain(vendor).chain(index).chain(icon)
}

/// GET routes for every dashboard file (no authentication: the page holds no
/// data; its API calls carry the token the user enters).
pub fn router<S: Clone + Send + Sync + 'static>() -> Router<S> {
    files().fold(Router::new(), |router, (path, file)| {
        router.route(&path, get(move || std::future::ready(serve(file.clone()))))
    })
}
