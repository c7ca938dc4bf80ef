//! Reading a request document: the names below resolved in the JSON, then the document parsed
//! ([`parse_json_all`], the one entry point of the server, the CLI and the tools).
//!
//! Names for what would otherwise be pasted in full:
//!
//! - a library arm, anywhere an arm is: `{"model": "library", "name": "puma560"}`;
//! - the actual arm as the nominal with changes: `"actual": {"model": "nominal", "scale":
//!   {"/links/*/mass_scale": 1.2}}`;
//! - a preset as the start of a spec (a run, or a job's `base`): `{"preset": "puma560-ctc",
//!   "duration": 2}`, the members given merged into the preset's.
//!
//! An arm reference takes `set` (pointer to value) and `scale` (pointer to factor), pointers
//! relative to the arm, `*` standing for every index of an array (`/links/*/mass`); `set` is
//! applied first, then `scale`. A spec read back (a job's stored base, a run's `spec`) shows the
//! resolved arm in full, so a stored job never depends on what a name meant when it was read.

use std::collections::BTreeMap;

use serde::Deserialize;
use serde_json::Value;

use crate::spec::{JsonError, Problem, escape_token, nearest};

/// A library arm by name, with changes.
#[derive(Debug, Clone, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct LibraryArm {
    /// The library model's name (`GET /v1/models` lists them), e.g. `puma560`.
    pub name: String,
    /// Values to set, by JSON Pointer relative to the arm (`/links/2/mass_scale`), `*` for
    /// every index of an array. Applied before `scale`. Default: none.
    #[serde(default)]
    pub set: BTreeMap<String, Value>,
    /// Factors to multiply numbers by, by JSON Pointer relative to the arm
    /// (`/links/*/viscous_friction`), `*` for every index of an array. Default: none.
    #[serde(default)]
    pub scale: BTreeMap<String, f64>,
}

/// The actual arm as the nominal arm with changes (only at `robot.actual`).
#[derive(Debug, Clone, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct NominalArm {
    /// Values to set, by JSON Pointer relative to the arm, `*` for every index of an array.
    /// Applied before `scale`. Default: none.
    #[serde(default)]
    pub set: BTreeMap<String, Value>,
    /// Factors to multiply numbers by, by JSON Pointer relative to the arm
    /// (`/links/*/mass_scale`), `*` for every index of an array. Default: none.
    #[serde(default)]
    pub scale: BTreeMap<String, f64>,
}

/// Parses any request type from JSON bytes after resolving its references ([`resolve`]):
/// every reference problem at once, else what [`crate::spec::parse::parse_json_all`] finds.
pub fn parse_json_all<T: serde::de::DeserializeOwned>(json: &[u8]) -> Result<T, Vec<JsonError>> {
    let resolved;
    let json = match serde_json::from_slice::<Value>(json) {
        Ok(mut document) => match resolve(&mut document) {
            Ok(false) => json,
            Ok(true) => {
                resolved = serde_json::to_vec(&document).expect("a document serialises");
                &resolved[..]
            }
            Err(problems) => {
                return Err(problems
                    .into_iter()
                    .map(|problem| JsonError { problem, syntax: false })
                    .collect());
            }
        },
        Err(_) => json,
    };
    crate::spec::parse::parse_json_all(json)
}

/// [`parse_json_all`]'s first problem.
pub fn parse_json<T: serde::de::DeserializeOwned>(json: &[u8]) -> Result<T, JsonError> {
    parse_json_all(json).map_err(|mut errors| errors.remove(0))
}

/// A spec from JSON text, references resolved; not validated (call
/// [`SimulationSpec::validate`](crate::spec::SimulationSpec::validate) next).
pub fn parse_spec(json: &str) -> Result<crate::spec::SimulationSpec, Problem> {
    parse_json(json.as_bytes()).map_err(|e| e.problem)
}

/// Resolves every reference in `document` in place; true when there was one. Every problem is
/// named with its pointer into the document as written.
pub fn resolve(document: &mut Value) -> Result<bool, Vec<Problem>> {
    let mut walk = Walk { problems: Vec::new(), changed: false };
    walk.value(document, &mut String::new());
    if walk.problems.is_empty() { Ok(walk.changed) } else { Err(walk.problems) }
}

struct Walk {
    problems: Vec<Problem>,
    changed: bool,
}

impl Walk {
    fn value(&mut self, value: &mut Value, at: &mut String) {
        match value {
            Value::Array(items) => {
                for (i, item) in items.iter_mut().enumerate() {
                    self.within(at, &i.to_string(), |walk, at| walk.value(item, at));
                }
            }
            Value::Object(_) => self.object(value, at),
            _ => {}
        }
    }

    fn object(&mut self, value: &mut Value, at: &mut String) {
        if value.get("preset").is_some() {
            self.preset(value, at);
        }
        if value.get("actual").and_then(|a| a.get("model")).and_then(Value::as_str) == Some("nominal") {
            self.actual_from_nominal(value, at);
        }
        match value.get("model").and_then(Value::as_str) {
            Some("library") => self.library_arm(value, at),
            Some("nominal") => self.problems.push(Problem::new(
                format!("{at}/model"),
                "`\"model\": \"nominal\"` (the nominal arm with changes) is only valid as `robot.actual`",
            )),
            _ => {}
        }
        if let Value::Object(members) = value {
            // Labels are the user's words (`{"preset": "fast"}` is a label, not a preset).
            for (key, member) in members.iter_mut().filter(|(key, _)| key.as_str() != "labels") {
                self.within(at, &escape_token(key), |walk, at| walk.value(member, at));
            }
        }
    }

    /// Runs `f` with `at` extended by one token.
    fn within(&mut self, at: &mut String, token: &str, f: impl FnOnce(&mut Self, &mut String)) {
        let len = at.len();
        at.push('/');
        at.push_str(token);
        f(self, at);
        at.truncate(len);
    }

    /// `{"preset": NAME, ...}`: the preset's spec with the other members merged in.
    fn preset(&mut self, value: &mut Value, at: &str) {
        let members = value.as_object_mut().expect("called on an object");
        let name = members.remove("preset").expect("checked by the caller");
        let Some(name) = name.as_str() else {
            self.problems.push(Problem::new(format!("{at}/preset"), "must be a preset's name, as a string"));
            return;
        };
        let Some(preset) = crate::presets::find(name) else {
            let names: Vec<&str> = crate::presets::all().iter().map(|p| p.name).collect();
            self.problems.push(Problem::new(format!("{at}/preset"), unknown("preset", name, &names)));
            return;
        };
        let mut spec = serde_json::to_value(&preset.spec).expect("a spec serialises");
        merge(&mut spec, value.take(), at, &mut self.problems);
        *value = spec;
        self.changed = true;
    }

    /// `"actual": {"model": "nominal", ...}` in a robot: the nominal arm (resolved) with changes.
    fn actual_from_nominal(&mut self, robot: &mut Value, at: &mut String) {
        let here = format!("{at}/actual");
        let Some(nominal) = robot.get_mut("nominal") else {
            // Not the elbow's default: in a scenario's patch that would silently be the wrong arm.
            let message = "the nominal with changes needs `nominal` beside it (say `{\"model\": \"library\", \
                           \"name\": \"paper-elbow\"}` for the default)";
            return self.problems.push(Problem::new(format!("{here}/model"), message));
        };
        self.within(at, "nominal", |walk, at| walk.value(nominal, at));
        let nominal = robot["nominal"].clone();
        let mut reference = robot["actual"].clone();
        reference.as_object_mut().expect("has a model").remove("model");
        let changes = match read::<NominalArm>(reference, &here) {
            Ok(r) => Changes { set: r.set, scale: r.scale },
            Err(problem) => return self.problems.push(problem),
        };
        robot["actual"] = changes.apply(nominal, &here, "the nominal arm", &mut self.problems);
        self.changed = true;
    }

    /// `{"model": "library", "name": NAME, ...}`: the library's arm with changes.
    fn library_arm(&mut self, value: &mut Value, at: &str) {
        let mut reference = value.clone();
        reference.as_object_mut().expect("an object").remove("model");
        let reference = match read::<LibraryArm>(reference, at) {
            Ok(r) => r,
            Err(problem) => return self.problems.push(problem),
        };
        let Some(model) = crate::library::find(&reference.name) else {
            let names: Vec<&str> = crate::library::all().iter().map(|m| m.name).collect();
            let message = unknown("library model", &reference.name, &names);
            return self.problems.push(Problem::new(format!("{at}/name"), message));
        };
        let arm = serde_json::to_value(&model.arm).expect("an arm serialises");
        let changes = Changes { set: reference.set, scale: reference.scale };
        *value = changes.apply(arm, at, &format!("the {} arm", model.name), &mut self.problems);
        self.changed = true;
    }
}

/// A reference's own members read as `T`, the problem named at `at` and below.
fn read<T: serde::de::DeserializeOwned>(members: Value, at: &str) -> Result<T, Problem> {
    serde_path_to_error::deserialize(&members).map_err(|e| {
        let inner = crate::spec::parse::path_to_pointer(e.path());
        let message = e.inner().to_string();
        let message = match message.split_once("unknown field `") {
            Some((_, rest)) => {
                let field = rest.split('`').next().unwrap_or_default();
                let valid = ["model", "name", "set", "scale"];
                let hint =
                    nearest(field, &valid).map_or(String::new(), |n| format!(" (did you mean `{n}`?)"));
                format!(
                    "unknown field `{field}` of an arm reference: it takes `name`, `set` and `scale`{hint}"
                )
            }
            None => message,
        };
        Problem::new(format!("{at}{inner}"), message)
    })
}

fn unknown(what: &str, name: &str, names: &[&str]) -> String {
    let hint = nearest(name, names).map_or(String::new(), |n| format!("did you mean {n:?}? "));
    format!("no {what} named {name:?} ({hint}there are: {})", names.join(", "))
}

/// An arm reference's `set` and `scale`.
struct Changes {
    set: BTreeMap<String, Value>,
    scale: BTreeMap<String, f64>,
}

impl Changes {
    /// `arm` with the values set, then the factors applied; problems named at `at` (the
    /// reference), `what` saying which arm the pointers are into.
    fn apply(self, mut arm: Value, at: &str, what: &str, problems: &mut Vec<Problem>) -> Value {
        for (pointer, value) in self.set {
            let here = format!("{at}/set/{}", escape_token(&pointer));
            for target in targets(&arm, &pointer, &here, what, problems) {
                *arm.pointer_mut(&target).expect("expanded from the arm") = value.clone();
            }
        }
        for (pointer, factor) in self.scale {
            let here = format!("{at}/scale/{}", escape_token(&pointer));
            if !factor.is_finite() {
                problems.push(Problem::new(here, "a factor must be a finite number"));
                continue;
            }
            for target in targets(&arm, &pointer, &here, what, problems) {
                let slot = arm.pointer_mut(&target).expect("expanded from the arm");
                match slot.as_f64().map(|x| x * factor).and_then(serde_json::Number::from_f64) {
                    Some(scaled) => *slot = Value::Number(scaled),
                    None => problems.push(Problem::new(
                        &here,
                        format!("{target:?} in {what} is {}, not a number to scale", kind(slot)),
                    )),
                }
            }
        }
        arm
    }
}

/// The pointers `pointer` (wildcards expanded) stands for in `arm`, each addressing something;
/// otherwise a problem at `here` and none.
fn targets(arm: &Value, pointer: &str, here: &str, what: &str, problems: &mut Vec<Problem>) -> Vec<String> {
    if !(pointer.is_empty() || pointer.starts_with('/')) {
        problems.push(Problem::new(here, format!("{pointer:?} is not a JSON Pointer (they start with `/`)")));
        return Vec::new();
    }
    let expanded = match crate::spec::pointer::expand_wildcards(arm, here, pointer) {
        Ok(expanded) => expanded,
        Err(mut problem) => {
            problem.message =
                problem.message.replace("in the spec (defaults included)", &format!("in {what}"));
            problems.push(problem);
            return Vec::new();
        }
    };
    match expanded.iter().find(|p| arm.pointer(p).is_none()) {
        Some(missing) => {
            let members = member_names(arm, missing);
            problems.push(Problem::new(here, format!("{missing:?} addresses nothing in {what}{members}")));
            Vec::new()
        }
        None => expanded,
    }
}

/// ", whose members are ..." for the deepest object on the way to `missing`.
fn member_names(arm: &Value, missing: &str) -> String {
    let mut parent = missing;
    while let Some((up, _)) = parent.rsplit_once('/') {
        parent = up;
        match arm.pointer(parent) {
            Some(Value::Object(m)) => {
                let names: Vec<&str> = m.keys().map(String::as_str).collect();
                return format!(" ({parent:?} has {})", names.join(", "));
            }
            Some(Value::Array(items)) => return format!(" ({parent:?} has {} items)", items.len()),
            _ => {}
        }
    }
    String::new()
}

fn kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// Merges `patch` into `target` (a preset's spec): an object merges member by member (null
/// removes a member, so that it takes its default), except that a tagged object (`type` or
/// `model`) of another kind than the target's replaces it; anything else replaces. A patch of a
/// tagged object names its tag, as the document says it must.
fn merge(target: &mut Value, patch: Value, at: &str, problems: &mut Vec<Problem>) {
    let Value::Object(patch) = patch else {
        *target = patch;
        return;
    };
    let Some(members) = target.as_object_mut() else {
        *target = Value::Object(patch);
        return;
    };
    for (key, given) in patch {
        let here = format!("{at}/{}", escape_token(&key));
        match (members.get_mut(&key), given) {
            (_, Value::Null) => {
                members.remove(&key);
            }
            (Some(current @ Value::Object(_)), Value::Object(given)) => match tag_of(current) {
                Some((tag, kind)) => match given.get(tag).and_then(Value::as_str) {
                    None => problems.push(Problem::new(
                        here,
                        format!(
                            "name its `{tag}` (the preset's is {kind:?}): a change to it is merged by kind"
                        ),
                    )),
                    Some(other) if other != kind => *current = Value::Object(given),
                    Some(_) => merge(current, Value::Object(given), &here, problems),
                },
                None => merge(current, Value::Object(given), &here, problems),
            },
            (_, given) => {
                members.insert(key, given);
            }
        }
    }
}

/// The tag member and its value, for an object of a tagged kind.
fn tag_of(value: &Value) -> Option<(&'static str, String)> {
    ["type", "model"]
        .into_iter()
        .find_map(|tag| value.get(tag).and_then(Value::as_str).map(|kind| (tag, kind.to_string())))
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    fn resolved(mut document: Value) -> Value {
        resolve(&mut document).unwrap();
        document
    }

    fn problems(mut document: Value) -> Vec<Problem> {
        resolve(&mut document).unwrap_err()
    }

    #[test]
    fn a_library_arm_is_the_library_model_with_changes() {
        let puma = serde_json::to_value(crate::library::find("puma560").unwrap().arm).unwrap();
        let doc = resolved(json!({"robot": {"nominal": {"model": "library", "name": "puma560"}}}));
        assert_eq!(doc["robot"]["nominal"], puma);
        let doc = resolved(json!({"a": {"model": "library", "name": "puma560",
            "set": {"/links/2/mass_scale": 1.25}, "scale": {"/links/*/viscous_friction": 2.0, "/links/2/mass_scale": 2.0}}}));
        assert_eq!(doc["a"]["links"][2]["mass_scale"], 2.5);
        assert_eq!(doc["a"]["links"][1]["mass_scale"], 1.0);
        for j in 0..6 {
            let b = puma["links"][j]["viscous_friction"].as_f64().unwrap();
            assert_eq!(doc["a"]["links"][j]["viscous_friction"].as_f64().unwrap(), 2.0 * b);
        }
    }

    #[test]
    fn the_actual_arm_can_be_the_nominal_with_changes() {
        let doc = resolved(json!({"robot": {
            "nominal": {"model": "library", "name": "puma560"},
            "actual": {"model": "nominal", "scale": {"/links/*/mass_scale": 1.2}}}}));
        let (nominal, actual) = (&doc["robot"]["nominal"], &doc["robot"]["actual"]);
        assert_eq!(nominal["model"], "serial");
        assert_eq!(actual["links"][5]["mass_scale"], 1.2);
        assert_eq!(actual["links"][5]["mass"], nominal["links"][5]["mass"]);
        let doc = resolved(json!({"robot": {"nominal": {"model": "library", "name": "paper-elbow"},
            "actual": {"model": "nominal", "scale": {"/m2": 2.0}}}}));
        assert_eq!(doc["robot"]["actual"]["m2"], 8.0);
        assert_eq!(doc["robot"]["actual"]["m1"], 4.0);
        // Without a nominal beside it (a scenario's patch, say) it is refused, not the elbow.
        let refused = problems(json!({"patch": {"robot": {"actual": {"model": "nominal"}}}}));
        assert_eq!(refused[0].pointer, "/patch/robot/actual/model");
    }

    #[test]
    fn a_preset_merges_what_is_given() {
        let doc = resolved(json!({"preset": "puma560-ctc", "simulation": {"duration": 1.5},
            "controller": {"type": "ctc", "kp": [1, 1, 1, 1, 1, 1]}, "robot": {"payload": null}}));
        let preset = serde_json::to_value(crate::presets::find("puma560-ctc").unwrap().spec).unwrap();
        assert_eq!(doc["simulation"]["duration"], 1.5);
        assert_eq!(doc["simulation"]["dt"], preset["simulation"]["dt"]);
        assert_eq!(doc["controller"]["kp"], json!([1, 1, 1, 1, 1, 1]));
        assert_eq!(doc["controller"]["kv"], preset["controller"]["kv"]);
        assert!(doc["robot"].get("payload").is_none());
        assert_eq!(doc["robot"]["nominal"], preset["robot"]["nominal"]);
        // Another kind replaces.
        let doc = resolved(json!({"preset": "puma560-ctc", "controller": {"type": "pd", "kp": [1]}}));
        assert_eq!(doc["controller"], json!({"type": "pd", "kp": [1]}));
    }

    #[test]
    fn labels_are_words_not_references() {
        let labels = json!({"preset": "fast", "model": "library"});
        let doc = json!({"kind": "batch", "labels": labels.clone(), "specs": [{"labels": labels.clone()}]});
        assert_eq!(resolved(doc.clone()), doc);
    }

    #[test]
    fn every_wrong_reference_is_named_at_once() {
        let found = problems(json!({
            "preset": "puma560-ct",
            "x": {"model": "library", "name": "puma56"},
            "y": {"model": "library", "name": "puma560", "sett": {}},
            "z": {"model": "library", "name": "puma560", "scale": {"/links/9/mass": 2.0, "links": 1.0,
                  "/links/*/nothing": 2.0, "/convention": 2.0}},
            "w": {"model": "nominal"},
        }));
        let message = |at: &str| {
            let problem = found.iter().find(|p| p.pointer == at);
            problem.unwrap_or_else(|| panic!("nothing at {at}: {found:#?}")).message.clone()
        };
        assert_eq!(found.len(), 8, "{found:#?}");
        assert!(message("/preset").contains("did you mean \"puma560-ctc\""));
        assert!(message("/x/name").contains("did you mean \"puma560\""));
        assert!(message("/y/sett").contains("did you mean `set`"));
        assert!(message("/z/scale/~1convention").contains("a string, not a number"));
        assert!(message("/z/scale/~1links~1*~1nothing").contains("addresses nothing"));
        assert!(message("/z/scale/~1links~19~1mass").contains("\"/links\" has 6 items"));
        assert!(message("/z/scale/links").contains("not a JSON Pointer"));
        assert!(message("/w/model").contains("only valid as `robot.actual`"));
        let untagged = problems(json!({"preset": "puma560-ctc", "controller": {"kp": [1, 2]}}));
        assert_eq!(untagged[0].pointer, "/controller");
        assert!(untagged[0].message.contains("\"ctc\""), "{}", untagged[0].message);
    }
}
