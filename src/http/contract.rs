//! The finishing pass over the generated OpenAPI document, so that what
//! validators and generators accept is what the server accepts.
//!
//! utoipa writes an internally tagged enum whose variants wrap a struct as a
//! `oneOf` of `allOf: [the struct, {the tag}]`; with the struct's
//! `additionalProperties: false`, no value satisfies any branch (the tag is an
//! additional property of the struct, the struct's fields of the tag object).
//! Here every such union becomes a `oneOf` of flat objects, one component per
//! variant (`Union_tag`), each carrying its tag as a required single-value
//! property, with a `discriminator` mapping the tag's values to them. Unions
//! whose variants are written inline get the same components and discriminator,
//! closed to unknown fields (every tagged enum of the API denies them).

use serde_json::{Map, Value, json};

use crate::spec::Problem;

/// Validators of request bodies against the finished document's schemas: a body
/// that serde would read but the document refuses (an enum given by its index,
/// a number past its bounds) is refused too, so that the server accepts exactly
/// what the document says.
pub struct BodySchemas {
    validators: std::collections::HashMap<String, jsonschema::Validator>,
}

impl BodySchemas {
    /// Validators for the `components` named, from the finished document `doc`.
    pub fn new(doc: &Value, components: &[&str]) -> Self {
        let mut checked = doc["components"].clone();
        without_number_bounds(&mut checked);
        let validators = components
            .iter()
            .map(|name| {
                let schema = json!({
                    "$schema": "https://json-schema.org/draft/2020-12/schema",
                    "$ref": format!("#/components/schemas/{name}"),
                    "components": checked,
                });
                let validator = jsonschema::options()
                    .should_validate_formats(false)
                    .build(&schema)
                    .unwrap_or_else(|e| panic!("the document's schema {name} does not compile: {e}"));
                (name.to_string(), validator)
            })
            .collect();
        Self { validators }
    }

    /// Every place where `body` breaks the schema `component`, with its pointer.
    pub fn check(&self, component: &str, body: &Value) -> Result<(), Vec<Problem>> {
        let Some(validator) = self.validators.get(component) else { return Ok(()) };
        let mut problems = Vec::new();
        for error in validator.iter_errors(body).take(50) {
            tagged_branch_errors(&error, &mut problems);
        }
        if problems.is_empty() { Ok(()) } else { Err(problems) }
    }
}

/// The error as problems: a union that no branch matches is reported by the
/// errors of the one branch that applies (the one with the value's tag, or the
/// non-null one of an optional field), so that a wrong field inside a controller,
/// a disturbance or an optional object is named, not the whole object.
fn tagged_branch_errors(error: &jsonschema::ValidationError, out: &mut Vec<Problem>) {
    use jsonschema::error::ValidationErrorKind as Kind;
    if let Kind::OneOfNotValid { context } = error.kind() {
        let at = error.instance_path().to_string();
        // A branch that does not apply: another tag at a property of the value,
        // or another type for the value itself (the null of an optional field).
        let not_this_branch = |e: &jsonschema::ValidationError| {
            let path = e.instance_path().to_string();
            let tag = matches!(e.kind(), Kind::Enum { .. })
                && e.instance().is_string()
                && path.strip_prefix(at.as_str()).is_some_and(|rest| rest.matches('/').count() == 1);
            tag || (matches!(e.kind(), Kind::Type { .. }) && path == at)
        };
        let matching: Vec<_> = context.iter().filter(|branch| !branch.iter().any(not_this_branch)).collect();
        if let [branch] = matching.as_slice() {
            branch.iter().for_each(|e| tagged_branch_errors(e, out));
            return;
        }
    }
    let why = error.masked_with("the value").to_string();
    out.push(Problem::new(
        error.instance_path().to_string(),
        format!("does not match the API's schema: {why}"),
    ));
}

/// The schemas without the bounds the spec's and jobs' validators enforce (every
/// bound of a number, and an integer's own minimum such as `record.every >= 1`):
/// those validators name what the value is ("Kp ... must be positive, got -1") and
/// report every problem at once, where this check would stop at the first layer;
/// tests/python/bounds.py walks every bound and checks that it holds. An integer's
/// type bounds (unsigned, the end of int64) stay here: serde and this check are
/// what enforce those.
fn without_number_bounds(node: &mut Value) {
    match node {
        Value::Object(map) => {
            let has_type = |name: &str| match map.get("type") {
                Some(Value::String(t)) => t == name,
                Some(Value::Array(types)) => types.iter().any(|t| t == name),
                _ => false,
            };
            let (number, integer) = (has_type("number"), has_type("integer"));
            // An integer's type bounds (unsigned, and the end of its format) are
            // the body check's own: nothing else enforces i64::MAX on a u64.
            let type_bound = |keyword: &str, v: &Value| match keyword {
                "minimum" => *v == json!(0),
                "maximum" => [json!(i64::MAX), json!(i32::MAX), json!(u64::MAX)].contains(v),
                _ => false,
            };
            if number || integer {
                for keyword in ["minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"] {
                    if map.get(keyword).is_some_and(|v| number || !type_bound(keyword, v)) {
                        map.remove(keyword);
                    }
                }
            }
            map.values_mut().for_each(without_number_bounds);
        }
        Value::Array(items) => items.iter_mut().for_each(without_number_bounds),
        _ => {}
    }
}

/// The document, finished.
pub fn finish(mut doc: Value) -> Value {
    bound_integers(&mut doc["components"]);
    bound_integers(&mut doc["paths"]);
    link_jobs(&mut doc);
    state_units(&mut doc["components"]["schemas"]);
    let schemas = doc["components"]["schemas"].as_object().cloned().unwrap_or_default();
    let mut added = Map::new();
    let mut replaced = Map::new();
    for (name, schema) in &schemas {
        if let Some((union, variants)) = tagged_union(name, schema, &schemas) {
            replaced.insert(name.clone(), union);
            added.extend(variants);
        }
    }
    let out = doc["components"]["schemas"].as_object_mut().expect("the document has schemas");
    out.extend(replaced);
    out.extend(added);
    references(out);
    doc
}

/// The names [`document`](crate::document) resolves before a body is read: a
/// library arm wherever an arm is (`ArmSpec_library`), the actual arm as the nominal with
/// changes (`ActualArmSpec_nominal`, only at `robot.actual`), a preset as the start of a spec.
fn references(schemas: &mut Map<String, Value>) {
    use crate::document::{LibraryArm, NominalArm};
    use utoipa::PartialSchema;
    let variant = |schema: utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>, tag: &str| {
        let mut schema = serde_json::to_value(schema).expect("a schema serialises");
        schema["properties"]["model"] = json!({"type": "string", "enum": [tag]});
        let required =
            schema.as_object_mut().expect("an object schema").entry("required").or_insert(json!([]));
        required.as_array_mut().expect("a list").insert(0, "model".into());
        schema["additionalProperties"] = false.into();
        schema
    };
    let mut library = variant(LibraryArm::schema(), "library");
    let names: Vec<&str> = crate::library::all().iter().map(|m| m.name).collect();
    library["properties"]["name"]["enum"] = json!(names);
    add_variant(schemas, "ArmSpec", "library", library);
    let mut actual = schemas["ArmSpec"].clone();
    actual["description"] =
        "The actual arm: any arm, or the nominal arm with changes (`\"model\": \"nominal\"`).".into();
    schemas.insert("ActualArmSpec".into(), actual);
    let nominal = variant(NominalArm::schema(), "nominal");
    add_variant(schemas, "ActualArmSpec", "nominal", nominal);
    schemas["RobotSpec"]["properties"]["actual"]["$ref"] = "#/components/schemas/ActualArmSpec".into();
    let presets: Vec<&str> = crate::presets::all().iter().map(|p| p.name).collect();
    schemas["SimulationSpec"]["properties"]["preset"] = json!({
        "type": "string",
        "enum": presets,
        "description": "Start from this preset (`GET /v1/presets` lists them): the other members given are \
                        merged into the preset's spec, an object member by member (null removes a member, so \
                        that it takes its default), a tagged object (`type`, `model`) of another kind replacing \
                        the preset's; a change to a tagged object names its tag."
    });
}

/// Adds `schema` as the variant `tag` of the tagged union `union` (a component `{union}_{tag}`).
fn add_variant(schemas: &mut Map<String, Value>, union: &str, tag: &str, schema: Value) {
    let component = format!("{union}_{tag}");
    let reference = format!("#/components/schemas/{component}");
    schemas.insert(component, schema);
    let union = &mut schemas[union];
    union["oneOf"].as_array_mut().expect("a union").push(json!({"$ref": reference}));
    union["discriminator"]["mapping"][tag] = reference.into();
}

/// Every series and metric (joint and Cartesian) states its unit as `x-unit` (at a revolute joint,
/// or for a quantity not per joint) and `x-unit-prismatic`, from
/// [`SeriesName::unit`](crate::spec::SeriesName::unit) and
/// [`Metrics::unit`](crate::sim::Metrics::unit): clients label axes and tables
/// from the document ("" is a quantity of mixed or no units).
fn state_units(schemas: &mut Value) {
    let mut annotate = |schema: &str, key: &str, unit: crate::spec::Unit| {
        if let Some(property) = schemas[schema]["properties"].get_mut(key).and_then(Value::as_object_mut) {
            property.insert("x-unit".into(), unit.revolute.into());
            property.insert("x-unit-prismatic".into(), unit.prismatic.into());
        }
    };
    for name in crate::spec::SeriesName::ALL {
        annotate("Series", name.key(), name.unit());
    }
    annotate("Series", "t", crate::spec::Unit { revolute: "s", prismatic: "s" });
    for name in crate::sim::Metrics::NAMES {
        annotate("Metrics", name, crate::sim::Metrics::unit(name).expect("every metric has a unit"));
    }
    let metres = crate::spec::Unit { revolute: "m", prismatic: "m" };
    for name in ["rms_error", "rms_error_tail", "max_error", "max_error_tail", "final_error"] {
        annotate("CartesianMetrics", name, metres);
    }
}

/// OpenAPI links from an accepted job to what can be asked of it (its view, its
/// events, its best spec, its cancellation), for clients and for stateful testing.
fn link_jobs(doc: &mut Value) {
    let id = json!({"id": "$response.body#/id"});
    let links = json!({
        "GetJob": {"operationId": "get_job", "parameters": id, "description": "The job's view"},
        "JobEvents": {"operationId": "job_events", "parameters": id, "description": "Its progress as events"},
        "GetBestSpec": {"operationId": "get_best_spec", "parameters": id, "description": "A tune's best spec"},
        "JobSeries": {"operationId": "get_job_series", "parameters": id, "description": "Every run's series as Parquet"},
        "CancelJob": {"operationId": "cancel_job", "parameters": id, "description": "Cancel it"},
    });
    for status in ["200", "202"] {
        if let Some(response) = doc["paths"]["/v1/jobs"]["post"]["responses"].get_mut(status) {
            response["links"] = links.clone();
        }
    }
}

/// utoipa writes u64 and u32 as `int64` and `int32` with `minimum: 0`; those formats
/// end at i64::MAX and i32::MAX, so that is the documented maximum (and the one
/// the body check enforces), where serde alone would read up to u64::MAX. A usize
/// (no format, `minimum: 0`) gets u64::MAX, where serde stops reading it.
fn bound_integers(node: &mut Value) {
    match node {
        Value::Object(map) => {
            let maximum = match map.get("format").and_then(Value::as_str) {
                Some("int64") => Some(json!(i64::MAX)),
                Some("int32") => Some(json!(i32::MAX)),
                // usize (a count or an index) has no format: it ends at u64::MAX.
                None if map.get("minimum") == Some(&json!(0)) => Some(json!(u64::MAX)),
                _ => None,
            };
            if let Some(maximum) = maximum
                && map.get("type") == Some(&json!("integer"))
            {
                map.entry("maximum").or_insert(maximum);
            }
            map.values_mut().for_each(bound_integers);
        }
        Value::Array(items) => items.iter_mut().for_each(bound_integers),
        _ => {}
    }
}

/// The tag property and its one value in a branch's object schema.
fn tag_of(object: &Value) -> Option<(String, String)> {
    let required: Vec<&str> = object["required"].as_array()?.iter().filter_map(Value::as_str).collect();
    object["properties"].as_object()?.iter().find_map(|(key, p)| match p["enum"].as_array() {
        Some(values) if values.len() == 1 && required.contains(&key.as_str()) && p["type"] == "string" => {
            Some((key.clone(), values[0].as_str()?.to_string()))
        }
        _ => None,
    })
}

/// A branch as one flat object schema: the wrapped struct's properties with the tag.
fn flatten(branch: &Value, schemas: &Map<String, Value>) -> Option<(String, String, Value)> {
    if branch["type"] == "object" {
        let (tag, value) = tag_of(branch)?;
        // Every tagged union of the API is `deny_unknown_fields`, as the server reads it.
        let mut closed = branch.clone();
        closed.as_object_mut()?.entry("additionalProperties").or_insert(json!(false));
        return Some((tag, value, closed));
    }
    let [wrapped, tag_object] = branch["allOf"].as_array()?.as_slice() else { return None };
    let (tag, value) = tag_of(tag_object)?;
    let target = wrapped["$ref"].as_str()?.strip_prefix("#/components/schemas/")?;
    let mut flat = schemas.get(target)?.clone();
    let object = flat.as_object_mut()?;
    if object.get("type")? != "object" {
        return None;
    }
    let properties = object.entry("properties").or_insert_with(|| json!({}));
    properties.as_object_mut()?.insert(tag.clone(), tag_object["properties"][&tag].clone());
    let required = object.entry("required").or_insert_with(|| json!([]));
    required.as_array_mut()?.insert(0, json!(tag));
    if let Some(description) = branch.get("description") {
        object.insert("description".into(), description.clone());
    }
    Some((tag, value, flat))
}

/// A union with a discriminator and its variants' components, when `schema`
/// is a `oneOf` whose every branch carries the same tag property.
fn tagged_union(
    name: &str,
    schema: &Value,
    schemas: &Map<String, Value>,
) -> Option<(Value, Map<String, Value>)> {
    let branches = schema["oneOf"].as_array()?;
    let flat: Vec<(String, String, Value)> =
        branches.iter().map(|b| flatten(b, schemas)).collect::<Option<_>>()?;
    let tag = flat.first()?.0.clone();
    if flat.iter().any(|(t, _, _)| *t != tag) {
        return None;
    }
    let mut variants = Map::new();
    let mut mapping = Map::new();
    let mut refs = Vec::new();
    for (_, value, object) in flat {
        let component = format!("{name}_{value}");
        let reference = format!("#/components/schemas/{component}");
        mapping.insert(value, json!(reference));
        refs.push(json!({"$ref": reference}));
        variants.insert(component, object);
    }
    let mut union = json!({"oneOf": refs, "discriminator": {"propertyName": tag, "mapping": mapping}});
    if let Some(description) = schema.get("description") {
        union["description"] = description.clone();
    }
    Some((union, variants))
}
