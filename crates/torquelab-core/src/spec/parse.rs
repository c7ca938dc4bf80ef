//! From JSON text to a [`SimulationSpec`], with every problem named by a JSON Pointer.

use serde::Serialize;

use super::SimulationSpec;

/// One thing wrong with a request: where (an RFC 6901 JSON Pointer into the
/// request body, "" for the whole document) and what, in a plain sentence.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Problem {
    /// JSON Pointer to the offending field.
    pub pointer: String,
    /// What is wrong, in words.
    pub message: String,
}

impl Problem {
    /// A problem at `pointer`.
    pub fn new(pointer: impl Into<String>, message: impl Into<String>) -> Self {
        Self { pointer: pointer.into(), message: message.into() }
    }
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let at = if self.pointer.is_empty() { "(document)" } else { &self.pointer };
        write!(f, "{at}: {}", self.message)
    }
}

/// Parses a spec from JSON. Syntax errors, unknown fields and wrong types are
/// reported with the pointer of the field involved. The spec is not validated
/// semantically here; call [`SimulationSpec::validate`] next.
pub fn parse_spec(json: &str) -> Result<SimulationSpec, Problem> {
    parse_json(json.as_bytes()).map_err(|e| e.problem)
}

/// A JSON document that could not be read as the expected type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonError {
    /// Where and what.
    pub problem: Problem,
    /// True when the text is not JSON at all (syntax or early end), false when
    /// it is JSON of the wrong shape (unknown field, wrong type, bad value).
    pub syntax: bool,
}

/// Parses any request type from JSON bytes, naming the offending field.
pub fn parse_json<T: serde::de::DeserializeOwned>(json: &[u8]) -> Result<T, JsonError> {
    let de = &mut serde_json::Deserializer::from_slice(json);
    let value = serde_path_to_error::deserialize(de).map_err(|err| {
        let mut pointer = path_to_pointer(err.path());
        let message = err.inner().to_string();
        if let Some(field) = unknown_field_name(&message) {
            // The path ends at the unknown key itself, except inside buffered
            // (internally tagged) content, where it ends at the parent.
            let token = format!("/{}", escape_token(field));
            if !pointer.ends_with(&token) {
                pointer.push_str(&token);
            }
        }
        let syntax = err.inner().is_syntax() || err.inner().is_eof();
        let message = if syntax { message } else { strip_position(&message) };
        JsonError { problem: Problem::new(pointer, message), syntax }
    })?;
    Ok(value)
}

/// Converts serde_path_to_error's path to an RFC 6901 pointer.
pub fn path_to_pointer(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut pointer = String::new();
    for segment in path.iter() {
        match segment {
            Segment::Seq { index } => pointer.push_str(&format!("/{index}")),
            Segment::Map { key } => pointer.push_str(&format!("/{}", escape_token(key))),
            Segment::Enum { .. } | Segment::Unknown => {}
        }
    }
    pointer
}

/// RFC 6901 escaping of one reference token.
pub fn escape_token(token: &str) -> String {
    token.replace('~', "~0").replace('/', "~1")
}

fn unknown_field_name(message: &str) -> Option<&str> {
    let rest = message.strip_prefix("unknown field `")?;
    rest.split('`').next()
}

fn strip_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(i) if message[i..].contains(" column ") => message[..i].to_string(),
        _ => message.to_string(),
    }
}
