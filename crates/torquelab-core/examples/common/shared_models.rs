//! The robot files of `../shared/models` (beside the workspace) that the benches, the core's
//! example `preset_run`, the core's unit tests and the integration tests use: the one way to
//! find them, and the Panda's locked fingers.

use std::collections::BTreeMap;
use std::path::Path;

/// The text of `file` in the shared models: from `TORQUELAB_SHARED_MODELS` when it is set, else
/// from `shared/models` beside the workspace (the directory that holds `Cargo.lock`), else from
/// this machine's shared folder, `/work/shared/models` (where a clean clone elsewhere finds them).
pub fn shared_model(file: &str) -> String {
    let beside_workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .find(|d| d.join("Cargo.lock").exists())
        .map(|root| root.join("../shared/models"));
    let dirs: Vec<std::path::PathBuf> = std::env::var_os("TORQUELAB_SHARED_MODELS")
        .map(Into::into)
        .into_iter()
        .chain(beside_workspace)
        .chain(std::iter::once("/work/shared/models".into()))
        .collect();
    dirs.iter()
        .find_map(|d| std::fs::read_to_string(d.join(file)).ok())
        .unwrap_or_else(|| panic!("{file} not found in {dirs:?}; set TORQUELAB_SHARED_MODELS"))
}

/// The Panda's two finger joints, locked half open (0.02 m): the 7-joint arm of the benches.
pub fn panda_fingers_locked() -> BTreeMap<String, f64> {
    [("panda_finger_joint1".to_string(), 0.02), ("panda_finger_joint2".to_string(), 0.02)].into()
}
