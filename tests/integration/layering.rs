//! The layering the compiler keeps: the science crate (`torquelab-core`)
//! depends on no async runtime, web framework, database or HTTP client, with
//! or without its `openapi` feature. Read from `cargo tree`, so a dependency
//! that enters through another crate is caught too.

use std::process::Command;

/// Crates that belong to the service, never to the science.
const SERVICE_CRATES: &[&str] = &[
    "tokio",
    "axum",
    "hyper",
    "tower",
    "tower-http",
    "sqlx",
    "rusqlite",
    "reqwest",
    "utoipa-axum",
    "utoipa-swagger-ui",
    "mio",
];

fn core_tree(features: &[&str]) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut command = Command::new(cargo);
    command.current_dir(env!("CARGO_MANIFEST_DIR")).args([
        "tree",
        "--offline",
        "--locked",
        "-p",
        "torquelab-core",
        "-e",
        "normal,build",
        "--prefix",
        "none",
        "--format",
        "{p}",
    ]);
    if !features.is_empty() {
        command.args(["--features", &features.join(",")]);
    }
    let out = command.output().expect("cargo tree runs");
    assert!(out.status.success(), "cargo tree failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

#[test]
fn the_core_crate_has_no_service_dependency() {
    for features in [&[][..], &["openapi"][..]] {
        let tree = core_tree(features);
        assert!(tree.iter().any(|c| c == "nalgebra"), "the tree was read: {tree:?}");
        let service: Vec<&String> = tree.iter().filter(|c| SERVICE_CRATES.contains(&c.as_str())).collect();
        assert!(service.is_empty(), "torquelab-core (features {features:?}) depends on {service:?}");
    }
    let tree = core_tree(&[]);
    assert!(!tree.iter().any(|c| c == "utoipa"), "utoipa is behind the openapi feature");
}

/// The Dockerfile's dependency layer stubs every bench target of Cargo.toml
/// (cargo refuses a manifest whose bench file is missing), so a new bench
/// cannot break the image build unnoticed.
#[test]
fn the_dockerfile_stubs_every_bench_target() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let dockerfile = std::fs::read_to_string(root.join("Dockerfile")).unwrap();
    let stubs = dockerfile
        .lines()
        .find_map(|l| l.split("for b in ").nth(1).and_then(|rest| rest.split("; do").next()))
        .expect("the Dockerfile stubs the benches in a `for b in ...; do` loop");
    let stubbed: Vec<&str> = stubs.split_whitespace().collect();
    let mut benches: Vec<&str> = manifest
        .split("[[bench]]")
        .skip(1)
        .filter_map(|section| section.lines().find_map(|l| l.strip_prefix("name = ")))
        .map(|name| name.trim_matches('"'))
        .collect();
    benches.sort_unstable();
    let mut sorted = stubbed.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, benches, "Dockerfile stubs {stubbed:?}, Cargo.toml has benches {benches:?}");
    // Every member of the workspace has its manifest in the image (cargo reads them all).
    let members = manifest.lines().find(|l| l.starts_with("members = ")).expect("a workspace");
    for member in members.split('"').skip(1).step_by(2) {
        assert!(
            dockerfile.contains(&format!("COPY {member}/Cargo.toml {member}/")),
            "the Dockerfile misses {member}'s manifest"
        );
    }
}

/// The documentation generators and their plotting are not in the shipped binary: plotters is
/// no dependency of the `torquelab` package, and the binary has no documentation subcommands.
#[test]
fn the_shipped_binary_carries_no_documentation_generator() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "tree",
            "--offline",
            "--locked",
            "-p",
            "torquelab",
            "-e",
            "normal",
            "--prefix",
            "none",
            "--format",
            "{p}",
        ])
        .output()
        .expect("cargo tree runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let tree = String::from_utf8(out.stdout).unwrap();
    assert!(tree.lines().any(|l| l.starts_with("axum ")), "the tree was read");
    assert!(!tree.lines().any(|l| l.starts_with("plotters")), "plotters is in the shipped binary's tree");
    let help = Command::new(env!("CARGO_BIN_EXE_torquelab")).arg("--help").output().unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    for gone in ["reproduce", "document-tuning", "document-league"] {
        assert!(!help.contains(gone), "`torquelab {gone}` is still in the binary:\n{help}");
    }
    assert!(help.contains("serve"), "{help}");
}

// ---------------------------------------------------------------------------
// The module graph, read from the source: which module names which.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The modules of a directory of Rust source and the modules each one names, as a graph:
/// `prefix` is how a file names a sibling (`crate::` at a crate's root, `super::` inside a
/// module directory). Comments and `#[cfg(test)]` code (a trailing `mod tests` block, and
/// whole files declared `#[cfg(test)] mod x;`) are left out: tests may reach anywhere.
fn module_graph(dir: &Path, prefixes: &[&str]) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut test_only = BTreeSet::new();
    let mut files = Vec::new();
    collect_rust_files(dir, &mut files);
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let lines: Vec<&str> = text.lines().map(str::trim).collect();
        for pair in lines.windows(2) {
            if pair[0] == "#[cfg(test)]"
                && let Some(name) = pair[1].strip_prefix("mod ").and_then(|m| m.strip_suffix(';'))
            {
                let parent = file.parent().unwrap();
                test_only.insert(parent.join(format!("{name}.rs")));
                test_only.insert(parent.join(name).join("mod.rs"));
            }
        }
    }
    for file in files.iter().filter(|f| !test_only.contains(*f)) {
        let relative = file.strip_prefix(dir).unwrap();
        let top = relative.components().next().unwrap().as_os_str().to_string_lossy();
        let top = top.trim_end_matches(".rs").to_string();
        if ["lib", "main", "mod"].contains(&top.as_str()) {
            continue;
        }
        // `super::` names a sibling only from the module's own file (a.rs or a/mod.rs).
        let depth = relative.components().count();
        let own_file = depth == 1 || (depth == 2 && relative.ends_with("mod.rs"));
        let usable: Vec<&str> = prefixes.iter().copied().filter(|p| *p != "super::" || own_file).collect();
        let names = graph.entry(top.clone()).or_default();
        for name in named_modules(&std::fs::read_to_string(file).unwrap(), &usable) {
            if name != top {
                names.insert(name);
            }
        }
    }
    let modules: BTreeSet<String> = graph.keys().cloned().collect();
    for names in graph.values_mut() {
        names.retain(|n| modules.contains(n));
    }
    graph
}

fn collect_rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            collect_rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The first path segment after each of `prefixes` in `source`'s code (not its comments, not
/// its trailing test modules, from the first `#[cfg(test)] mod`), with `prefix{a, b::c}` giving a
/// and b.
fn named_modules(source: &str, prefixes: &[&str]) -> BTreeSet<String> {
    let code: String = source
        .split("#[cfg(test)]\nmod ")
        .next()
        .unwrap()
        .lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n");
    let mut names = BTreeSet::new();
    for prefix in prefixes {
        for (at, _) in code.match_indices(prefix) {
            // `crate::` inside another path (`torquelab::crate_x`) is no reference.
            if code[..at].ends_with(|c: char| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let rest = &code[at + prefix.len()..];
            if let Some(group) = rest.strip_prefix('{') {
                let (mut depth, mut item) = (0usize, String::new());
                for c in group.chars() {
                    match c {
                        '{' => depth += 1,
                        '}' if depth == 0 => break,
                        '}' => depth -= 1,
                        ',' if depth == 0 => {
                            names.insert(first_segment(&item));
                            item.clear();
                        }
                        _ if depth == 0 => item.push(c),
                        _ => {}
                    }
                }
                names.insert(first_segment(&item));
            } else {
                names.insert(first_segment(rest));
            }
        }
    }
    names.remove("");
    names.remove("self");
    names
}

fn first_segment(path: &str) -> String {
    path.trim().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect()
}

/// Every pair of modules that reach each other (a circle passes through both), in words.
fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let reach = |from: &str| {
        let (mut seen, mut stack) = (BTreeSet::new(), vec![from.to_string()]);
        while let Some(m) = stack.pop() {
            for n in graph.get(&m).into_iter().flatten() {
                if seen.insert(n.clone()) {
                    stack.push(n.clone());
                }
            }
        }
        seen
    };
    let mut found = Vec::new();
    for (module, names) in graph {
        for name in names {
            if reach(name).contains(module) {
                found.push(format!("{module} names {name}, and {name} leads back to {module}"));
            }
        }
    }
    found
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn the_cores_modules_import_each_other_in_no_circle() {
    let graph = module_graph(&root().join("crates/torquelab-core/src"), &["crate::"]);
    assert!(graph["sim"].contains("model") && graph["job"].contains("tune"), "the graph was read: {graph:?}");
    assert_eq!(circles(&graph), Vec::<String>::new(), "graph: {graph:#?}");
    // The layers ARCHITECTURE.md states: the model knows no request, the spec no simulation,
    // and job requests sit above the kinds they hold.
    for (lower, upper) in
        [("model", "spec"), ("spec", "sim"), ("sweep", "tune"), ("tune", "league"), ("league", "job")]
    {
        assert!(!graph[lower].contains(upper), "{lower} imports {upper}");
    }
}

#[test]
fn the_services_modules_import_each_other_in_no_circle_and_jobs_knows_no_store() {
    let graph = module_graph(&root().join("src"), &["crate::", "torquelab::"]);
    assert!(graph["http"].contains("node"), "the graph was read: {graph:?}");
    assert_eq!(circles(&graph), Vec::<String>::new(), "graph: {graph:#?}");
    for outer in ["store", "cluster", "http", "node", "cli"] {
        assert!(!graph["jobs"].contains(outer), "jobs imports {outer}: it must know stores only as JobStore");
    }
    for outer in ["http", "cli"] {
        assert!(!graph["node"].contains(outer), "node imports {outer}: a node has no face of its own");
    }
}

#[test]
fn no_http_handler_imports_another_and_http_has_no_circle() {
    let graph = module_graph(&root().join("src/http"), &["super::", "crate::http::"]);
    assert!(graph["jobs"].contains("answer"), "the graph was read: {graph:?}");
    assert_eq!(circles(&graph), Vec::<String>::new(), "graph: {graph:#?}");
    let handlers = ["simulations", "jobs", "series", "meta"];
    for handler in handlers {
        let others: Vec<&String> = graph[handler].iter().filter(|n| handlers.contains(&n.as_str())).collect();
        assert!(
            others.is_empty(),
            "the handler {handler} imports the handlers {others:?}: share through answer.rs"
        );
    }
}
