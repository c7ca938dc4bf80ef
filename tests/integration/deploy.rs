//! The deployment examples (`deploy/compose.yaml`, `deploy/kubernetes/*.yaml`) run commands and
//! settings the binary has: every torquelab container's arguments parse (`torquelab ARGS --help`),
//! and every `TORQUELAB_*` variable a file sets (in a container, a shared block, a ConfigMap or
//! a Secret) is read by one of the commands that file runs. The YAML is read with
//! PyYAML from the suite's venv. No cluster runs here: what Kubernetes and Docker do with the
//! files is not tested.

use std::path::Path;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");

/// Every torquelab container of a YAML file: its arguments and the names of the variables it sets.
fn containers(file: &Path) -> Vec<(Vec<String>, Vec<String>)> {
    let script = r#"
import json, sys, yaml
found = []
def walk(node, env_names):
    if isinstance(node, dict):
        image = str(node.get("image", ""))
        if image.startswith("torquelab") or "build" in node:
            args = node.get("args") or node.get("command") or ["serve"]
            names = [e["name"] for e in node.get("env", []) if isinstance(e, dict)]
            env = node.get("environment", {})
            names += list(env) if isinstance(env, dict) else []
            found.append({"args": args, "env": names})
        for value in node.values():
            walk(value, env_names)
    elif isinstance(node, list):
        for value in node:
            walk(value, env_names)
shared = []
for document in yaml.safe_load_all(open(sys.argv[1])):
    walk(document, [])
    if isinstance(document, dict) and document.get("kind") in ("ConfigMap", "Secret"):
        shared += list(document.get("data", {})) + list(document.get("stringData", {}))
found.append({"args": [], "env": shared})
print(json.dumps(found))
"#;
    let out = Command::new(crate::python::python()).args(["-c", script]).arg(file).output().unwrap();
    assert!(out.status.success(), "{}: {}", file.display(), String::from_utf8_lossy(&out.stderr));
    let found: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    found
        .iter()
        .map(|c| {
            let strings = |v: &serde_json::Value| -> Vec<String> {
                v.as_array().unwrap().iter().map(|s| s.as_str().unwrap().to_string()).collect()
            };
            (strings(&c["args"]), strings(&c["env"]))
        })
        .collect()
}

#[test]
fn every_deployment_example_runs_commands_and_settings_the_binary_has() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("deploy/compose.yaml")];
    files.extend(std::fs::read_dir(root.join("deploy/kubernetes")).unwrap().map(|e| e.unwrap().path()));
    let mut checked = 0;
    for file in &files {
        let (mut helps, mut names) = (String::new(), Vec::new());
        for (args, env) in containers(file) {
            names.extend(env);
            if args.is_empty() {
                continue;
            }
            let help = Command::new(BIN).args(&args).arg("--help").output().unwrap();
            assert!(
                help.status.success(),
                "{}: torquelab {args:?} --help: {}",
                file.display(),
                String::from_utf8_lossy(&help.stderr)
            );
            helps.push_str(&String::from_utf8_lossy(&help.stdout));
            checked += 1;
        }
        // The log filter is read by every command, not by a flag.
        for name in names.iter().filter(|n| n.starts_with("TORQUELAB_") && *n != "TORQUELAB_LOG") {
            assert!(
                helps.contains(&format!("env: {name}")),
                "{}: no command it runs reads {name}",
                file.display()
            );
        }
    }
    assert!(checked >= 5, "only {checked} torquelab containers found");
}
