//! Runs a preset (or a spec file, `*.json`) with the core alone and writes its result as JSON:
//! the quick loop for work on the engine, with no service crate to rebuild. `cargo run --release
//! -p torquelab-core --example preset_run -- paper-case-3 out.json [repeats]` (with repeats, it
//! prints the best wall time).

use torquelab_core::presets;
use torquelab_core::spec::Limits;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (name, out) = (&args[1], &args[2]);
    let repeats: usize = args.get(3).map_or(1, |r| r.parse().expect("repeats"));
    let spec = if name.ends_with(".json") {
        let text = std::fs::read_to_string(name).expect("a readable spec file");
        serde_json::from_str(&text).expect("a spec")
    } else {
        presets::find(name).expect("a preset's name").spec
    };
    let mut best = f64::INFINITY;
    let mut result = None;
    for _ in 0..repeats {
        let started = std::time::Instant::now();
        let r = torquelab_core::sim::simulate(&spec, &Limits::default()).expect("a valid preset");
        best = best.min(started.elapsed().as_secs_f64());
        result = Some(r);
    }
    std::fs::write(out, serde_json::to_vec(&result).expect("serialisable")).expect("writable");
    if repeats > 1 {
        println!("{name}: best of {repeats}: {:.2} ms", best * 1e3);
    }
}
