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
}
