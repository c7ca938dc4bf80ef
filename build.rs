//! Makes sure the dashboard's front-end packages (uPlot, pinned by
//! web/package-lock.json) are installed before `src/http/dashboard.rs` embeds
//! them: on a fresh clone this runs `npm ci` in web/ once.

use std::path::Path;
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=web/package-lock.json");
    println!("cargo:rerun-if-changed=web/node_modules/uplot/dist/uPlot.esm.js");
    if Path::new("web/node_modules/uplot/dist/uPlot.esm.js").exists() {
        return;
    }
    let status =
        Command::new("npm").args(["ci", "--no-audit", "--no-fund", "--omit=dev"]).current_dir("web").status();
    match status {
        Ok(s) if s.success() => {}
        Ok(s) => {
            panic!("`npm ci` in web/ failed ({s}); the dashboard needs uPlot from web/package-lock.json")
        }
        Err(e) => panic!(
            "could not run npm ({e}); install Node.js and npm (Debian: apt-get install nodejs npm), \
             or run `npm ci` in web/ yourself, so the dashboard can embed uPlot"
        ),
    }
}
