//! Makes sure the dashboard's front-end packages (uPlot and three.js, pinned by
//! web/package-lock.json) are installed before `src/http/dashboard.rs` embeds
//! them: on a fresh clone this runs `npm ci` in web/ once.

use std::path::Path;
use std::process::Command;

fn main() {
    // The files src/http/dashboard.rs embeds from each package.
    const EMBEDDED: [&str; 2] =
        ["web/node_modules/uplot/dist/uPlot.esm.js", "web/node_modules/three/build/three.module.js"];
    println!("cargo:rerun-if-changed=web/package-lock.json");
    for file in EMBEDDED {
        println!("cargo:rerun-if-changed={file}");
    }
    if EMBEDDED.iter().all(|file| Path::new(file).exists()) {
        return;
    }
    let status =
        Command::new("npm").args(["ci", "--no-audit", "--no-fund", "--omit=dev"]).current_dir("web").status();
    match status {
        Ok(s) if s.success() => {}
        Ok(s) => {
            panic!(
                "`npm ci` in web/ failed ({s}); the dashboard needs uPlot and three.js from web/package-lock.json"
            )
        }
        Err(e) => panic!(
            "could not run npm ({e}); install Node.js and npm (Debian: apt-get install nodejs npm), \
             or run `npm ci` in web/ yourself, so the dashboard can embed uPlot and three.js"
        ),
    }
}
