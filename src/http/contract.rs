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
    validators: std::collections::HashMap<String, (jsonschema::Validator, Value)>,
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
                (name.to_string(), (validator, schema))
            })
            .collect();
        Self { validators }
    }

    /// Every place where `body` breaks the schema `component`, with its pointer.
    pub fn check(&self, component: &str, body: &Value) -> Result<(), Vec<Problem>> {
        let Some((validator, root)) = self.validators.get(component) else { return Ok(()) };
        let mut problems = Vec::new();
        for error in validator.iter_errors(body).take(50) {
            Errors { root }.problems_of(&error, &mut problems);
        }
        if problems.is_empty() { Ok(()) } else { Err(problems) }
    }
}

/// A validator's errors as problems, with the schema they were found against (to name the
/// forms a union accepts).
struct Errors<'a> {
    root: &'a Value,
}

type Branch<'e> = Vec<jsonschema::ValidationError<'e>>;

impl Errors<'_> {
    /// The error as problems: a union that no branch matches is reported by the errors of the
    /// one branch that applies (the one with the value's tag, of the value's type, or the
    /// non-null one of an optional field), so that a wrong field inside a controller, a
    /// disturbance or an optional object is named, not the whole object; a union no branch
    /// of which applies says which forms it accepts, and for a wrong tag the nearest one.
    fn problems_of(&self, error: &jsonschema::ValidationError, out: &mut Vec<Problem>) {
        use jsonschema::error::ValidationErrorKind as Kind;
        if let Kind::OneOfNotValid { context } = error.kind() {
            let applying = applying_branches(error, context);
            if let [branch] = applying.as_slice() {
                branch.iter().for_each(|e| self.problems_of(e, out));
                return;
            }
            if let Some(union) = self.schema_at(&error.schema_path().to_string()) {
                let at = error.instance_path().to_string();
                let (within, message) =
                    forms_message(self.root, union, error.instance(), applying.is_empty());
                out.push(Problem::new(at + &within, message));
                return;
            }
        }
        let why = error.masked_with("the value").to_string();
        out.push(Problem::new(
            error.instance_path().to_string(),
            format!("does not match the API's schema: {why}"),
        ));
    }

    /// The schema at a validator's schema path (its keyword location, `$ref`s followed).
    fn schema_at(&self, path: &str) -> Option<&Value> {
        let mut node = self.root;
        for token in path.split('/').skip(1) {
            let token = token.replace("~1", "/").replace("~0", "~");
            node = match (token.as_str(), node) {
                ("$ref", Value::Object(map)) => resolve_ref(self.root, map.get("$ref")?.as_str()?)?,
                (_, Value::Object(map)) => map.get(&token)?,
                (_, Value::Array(items)) => items.get(token.parse::<usize>().ok()?)?,
                _ => return None,
            };
        }
        Some(node)
    }
}

/// The schema a local `$ref` (`#/components/schemas/Name`) names.
fn resolve_ref<'a>(root: &'a Value, reference: &str) -> Option<&'a Value> {
    root.pointer(reference.strip_prefix('#')?)
}

/// The branches of a union that apply to the value: none that wants another type of value,
/// another tag at a property of it, or is itself a union none of whose branches applies.
fn applying_branches<'c, 'e>(
    error: &jsonschema::ValidationError,
    context: &'c [Branch<'e>],
) -> Vec<&'c Branch<'e>> {
    use jsonschema::error::ValidationErrorKind as Kind;
    let at = error.instance_path().to_string();
    let not_this_branch = |e: &jsonschema::ValidationError| {
        let path = e.instance_path().to_string();
        let tag = matches!(e.kind(), Kind::Enum { .. } | Kind::Constant { .. })
            && e.instance().is_string()
            && path.strip_prefix(at.as_str()).is_some_and(|rest| rest.matches('/').count() == 1);
        let union_of_none = match e.kind() {
            Kind::OneOfNotValid { context } => path == at && applying_branches(e, context).is_empty(),
            _ => false,
        };
        tag || union_of_none || (matches!(e.kind(), Kind::Type { .. }) && path == at)
    };
    context.iter().filter(|branch| !branch.iter().any(not_this_branch)).collect()
}

/// One form a union accepts: a tagged object (its tag property and value, its required
/// members), or a value of a type.
enum Form {
    Tagged { property: String, tag: String, required: Vec<String> },
    Typed(String),
}

impl Form {
    fn describe(&self) -> String {
        match self {
            Form::Tagged { property, tag, required } if required.is_empty() => {
                format!("{{{property:?}: {tag:?}}}")
            }
            Form::Tagged { property, tag, required } => {
                format!("{{{property:?}: {tag:?}, {}}}", required.join(", "))
            }
            Form::Typed(what) => what.clone(),
        }
    }
}

/// The forms of the union `schema` (`oneOf`, its branches' `$ref`s followed and their own
/// unions flattened).
fn forms_of(root: &Value, schema: &Value, out: &mut Vec<Form>) {
    let branches = schema["oneOf"].as_array().or_else(|| schema.as_array());
    for branch in branches.into_iter().flatten() {
        let branch = match branch["$ref"].as_str() {
            Some(reference) => resolve_ref(root, reference).unwrap_or(branch),
            None => branch,
        };
        if branch.get("oneOf").is_some() {
            forms_of(root, branch, out);
            continue;
        }
        let required: Vec<String> = branch["required"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|r| r.as_str().map(String::from))
            .collect();
        let tag = branch["properties"].as_object().and_then(|properties| {
            properties.iter().find_map(|(name, p)| {
                let single = p["enum"].as_array().filter(|e| e.len() == 1).map(|e| &e[0]).or(p.get("const"));
                let tag = single?.as_str()?;
                required.contains(name).then(|| (name.clone(), tag.to_string()))
            })
        });
        out.push(match tag {
            Some((property, tag)) => {
                let required = required.iter().filter(|r| **r != property).cloned().collect();
                Form::Tagged { property, tag, required }
            }
            None => Form::Typed(typed_form(branch)),
        });
    }
}

/// "an array of numbers", "a string", "null".
fn typed_form(schema: &Value) -> String {
    match schema["type"].as_str() {
        Some("array") => match schema["items"]["type"].as_str() {
            Some(item) => format!("an array of {item}s"),
            None => "an array".into(),
        },
        Some("null") => "null".into(),
        Some(t @ ("object" | "integer")) => format!("an {t}"),
        Some(t) => format!("a {t}"),
        None => "a value of another shape".into(),
    }
}

/// What a value that fits none of (or several of) a union's forms should have been: every
/// accepted form, and for a tag that is no form's the nearest one (`"type" is "lnspace", not
/// one of "list", "linspace", "logspace": did you mean "linspace"?`, at the tag: the pointer's
/// tail within the value comes first).
fn forms_message(root: &Value, union: &Value, value: &Value, none_applies: bool) -> (String, String) {
    let mut forms = Vec::new();
    forms_of(root, union, &mut forms);
    let tags: Vec<(&str, &str)> = forms
        .iter()
        .filter_map(|f| match f {
            Form::Tagged { property, tag, .. } => Some((property.as_str(), tag.as_str())),
            Form::Typed(_) => None,
        })
        .collect();
    let accepted: Vec<String> = forms.iter().map(Form::describe).collect();
    let accepted = accepted.join("; ");
    if let (Some(object), Some((property, _))) = (value.as_object(), tags.first()) {
        let options: Vec<String> = tags.iter().map(|(_, t)| format!("{t:?}")).collect();
        match object.get(*property) {
            Some(Value::String(given)) if !tags.iter().any(|(_, t)| t == given) => {
                let nearest = tags
                    .iter()
                    .map(|(_, t)| (strsim::normalized_damerau_levenshtein(t, given), *t))
                    .filter(|(score, _)| *score >= 0.5)
                    .max_by(|a, b| a.0.total_cmp(&b.0));
                let hint = nearest.map(|(_, t)| format!("; did you mean {t:?}?")).unwrap_or_default();
                let at_tag = format!("/{}", property.replace('~', "~0").replace('/', "~1"));
                return (at_tag, format!("is {given:?}, not one of {}{hint}", options.join(", ")));
            }
            None => {
                let message = format!(
                    "has no {property:?}: give one of {} (the forms: {accepted})",
                    options.join(", ")
                );
                return (String::new(), message);
            }
            _ => {}
        }
    }
    let fits = if none_applies { "none" } else { "more than one" };
    (String::new(), format!("is {}, which fits {fits} of the accepted forms: {accepted}", typed_value(value)))
}

/// "a number", "an object", "the string \"1,2\"".
fn typed_value(value: &Value) -> String {
    match value {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("the boolean {b}"),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) => format!("the string {s:?}"),
        Value::Array(_) => "an array".into(),
        Value::Object(_) => "an object".into(),
    }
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
    plain_sweep_values(out);
    doc
}

/// A sweep parameter's `values` as serde reads them: a plain array of numbers (a list) or one
/// of the tagged forms.
fn plain_sweep_values(schemas: &mut Map<String, Value>) {
    let values = &mut schemas["SweepParameter"]["properties"]["values"];
    let description = values["description"].clone();
    *values = json!({
        "description": description,
        "oneOf": [
            {"type": "array", "items": {"type": "number"},
             "description": "These values: the same as `{\"type\": \"list\", \"values\": [...]}`."},
            {"$ref": "#/components/schemas/Values"}
        ]
    });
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
