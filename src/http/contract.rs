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

/// The document, finished.
pub fn finish(mut doc: Value) -> Value {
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
    doc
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
