//! JSON Pointers into a spec as JSON: wildcards, and what a value is, in words.

use super::Problem;

/// The pointers `pointer` stands for in `spec` (a spec as JSON): itself, or, where a segment is
/// `*`, one pointer per index of the array there (`/controller/kp/*` is every joint's Kp, tied),
/// in index order; several `*` expand in turn. `at` is where the pointer was written, for the
/// problem when a `*` stands at no array.
pub fn expand_wildcards(spec: &serde_json::Value, at: &str, pointer: &str) -> Result<Vec<String>, Problem> {
    let Some(star) = pointer.split('/').position(|segment| segment == "*") else {
        return Ok(vec![pointer.to_string()]);
    };
    let segments: Vec<&str> = pointer.split('/').collect();
    let prefix = segments[..star].join("/");
    let rest = segments[star + 1..].iter().map(|s| format!("/{s}")).collect::<String>();
    let count = match spec.pointer(&prefix) {
        Some(serde_json::Value::Array(items)) if !items.is_empty() => items.len(),
        other => {
            let found = other.map_or("nothing", kind_of);
            return Err(Problem::new(
                at,
                format!(
                    "{pointer:?}: `*` stands for every index of an array, and {prefix:?} addresses {found} in the \
                     spec (defaults included)"
                ),
            ));
        }
    };
    let mut out = Vec::new();
    for k in 0..count {
        out.extend(expand_wildcards(spec, at, &format!("{prefix}/{k}{rest}"))?);
    }
    Ok(out)
}

pub fn kind_of(v: &serde_json::Value) -> &'static str {
    match v {
        serde_json::Value::Null => "null",
        serde_json::Value::Bool(_) => "a boolean",
        serde_json::Value::Number(_) => "a number",
        serde_json::Value::String(_) => "a string",
        serde_json::Value::Array(_) => "an array",
        serde_json::Value::Object(_) => "an object",
    }
}
