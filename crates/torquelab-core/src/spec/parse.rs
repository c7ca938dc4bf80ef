//! From JSON text to a [`SimulationSpec`], with every problem named by a JSON Pointer.

use serde::Serialize;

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

/// A JSON document that could not be read as the expected type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonError {
    /// Where and what.
    pub problem: Problem,
    /// True when the text is not JSON at all (syntax or early end), false when
    /// it is JSON of the wrong shape (unknown field, wrong type, bad value).
    pub syntax: bool,
}

/// Most problems one parse reports.
const MAX_PARSE_PROBLEMS: usize = 50;

/// Parses any request type from JSON bytes. On failure, every unknown field
/// (each with the nearest valid name suggested), then the first other problem
/// of shape or type; a syntax error alone. Never empty on failure.
pub fn parse_json_all<T: serde::de::DeserializeOwned>(json: &[u8]) -> Result<T, Vec<JsonError>> {
    let de = &mut serde_json::Deserializer::from_slice(json);
    let first = match serde_path_to_error::deserialize(de) {
        Ok(value) => return Ok(value),
        Err(err) => err,
    };
    let (mut error, unknown) = describe(first.path(), first.inner());
    let enum_as_number = first.inner().to_string().starts_with("expected value");
    if error.syntax && enum_as_number && serde_json::from_slice::<serde_json::Value>(json).is_ok() {
        // serde_json calls some shape errors syntax (an enum given as a number:
        // "expected value"); the text is JSON, so the problem is its shape.
        error.syntax = false;
        error.problem.message = "has the wrong type: expected one of its names, as a string".into();
    }
    if error.syntax || unknown.is_none() {
        return Err(vec![error]);
    }
    // Unknown fields: remove each from the document and read it again, so that
    // the next unknown field (or the first other problem) is found too.
    // The reader stops at the first unknown field; the rest of the text may still not be JSON.
    let mut document: serde_json::Value = match serde_json::from_slice(json) {
        Ok(document) => document,
        Err(e) => {
            let problem = Problem::new("", e.to_string());
            return Err(vec![JsonError { problem, syntax: e.is_syntax() || e.is_eof() }]);
        }
    };
    let mut errors = vec![error];
    let mut unknown = unknown;
    while let Some(pointer) = unknown.take() {
        if errors.len() >= MAX_PARSE_PROBLEMS || !remove_at(&mut document, &pointer) {
            break;
        }
        match serde_path_to_error::deserialize::<_, T>(&document) {
            Ok(_) => break,
            Err(err) => {
                let (error, next) = describe(err.path(), err.inner());
                errors.push(error);
                unknown = next;
            }
        }
    }
    Err(errors)
}

/// The error as a problem, and, for an unknown field, the pointer to remove.
fn describe(path: &serde_path_to_error::Path, inner: &serde_json::Error) -> (JsonError, Option<String>) {
    let mut pointer = path_to_pointer(path);
    let message = inner.to_string();
    let syntax = inner.is_syntax() || inner.is_eof();
    let mut unknown = None;
    let message = match unknown_field_name(&message) {
        Some(field) => {
            // The path ends at the unknown key itself, except inside buffered
            // (internally tagged) content, where it ends at the parent.
            let token = format!("/{}", escape_token(field));
            if !pointer.ends_with(&token) {
                pointer.push_str(&token);
            }
            unknown = Some(pointer.clone());
            let message = strip_position(&message);
            match nearest(field, &expected_names(&message)) {
                Some(name) => format!("{message} (did you mean `{name}`?)"),
                None => message,
            }
        }
        None if syntax => message,
        None => {
            let message = strip_position(&message);
            match message.strip_prefix("unknown variant `").and_then(|rest| rest.split('`').next()) {
                Some(variant) => match nearest(variant, &expected_names(&message)) {
                    Some(name) => format!("{message} (did you mean `{name}`?)"),
                    None => message,
                },
                None => message,
            }
        }
    };
    (JsonError { problem: Problem::new(pointer, message), syntax }, unknown)
}

/// Removes the member at `pointer`; false when there is none.
fn remove_at(document: &mut serde_json::Value, pointer: &str) -> bool {
    let Some((parent, key)) = pointer.rsplit_once('/') else { return false };
    let key = key.replace("~1", "/").replace("~0", "~");
    document.pointer_mut(parent).and_then(|p| p.as_object_mut()).is_some_and(|o| o.remove(&key).is_some())
}

/// The names serde lists after "expected one of" (or "expected").
fn expected_names(message: &str) -> Vec<String> {
    let Some((_, list)) = message.split_once("expected") else { return Vec::new() };
    list.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

/// The valid name nearest to `given`, when it is near enough to be a typo.
pub fn nearest<S: AsRef<str>>(given: &str, valid: &[S]) -> Option<String> {
    valid
        .iter()
        .map(|v| (strsim::levenshtein(given, v.as_ref()), v.as_ref()))
        .filter(|(d, v)| *d > 0 && *d <= 2.max(v.len() / 3))
        .min_by_key(|(d, _)| *d)
        .map(|(_, v)| v.to_string())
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
