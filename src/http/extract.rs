//! Request extractors whose rejections are problem documents.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::{HeaderMap, StatusCode, header, request::Parts};
use serde::de::DeserializeOwned;

use super::error::ApiError;
use crate::columnar::Columnar;
use crate::document::parse_json_all;
use crate::spec::Problem;

/// A JSON body: 415 without a JSON content type, 413 over the body limit,
/// 400 for text that is not JSON, 422 (with the field's pointer) for JSON of the wrong shape.
pub struct JsonBody<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + utoipa::ToSchema> FromRequest<S> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let schemas = req.extensions().get::<std::sync::Arc<super::contract::BodySchemas>>().cloned();
        let json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split(';').next())
            .map(|m| {
                let m = m.trim().to_ascii_lowercase();
                m == "application/json" || (m.starts_with("application/") && m.ends_with("+json"))
            })
            .unwrap_or(false);
        if !json {
            return Err(ApiError::UnsupportedMediaType(
                "send the body as Content-Type: application/json".into(),
            ));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|rejection| {
            if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::TooLarge(rejection.body_text())
            } else {
                ApiError::Malformed(crate::spec::Problem::new("", rejection.body_text()))
            }
        })?;
        read_body(schemas.as_deref(), &T::name(), &bytes).map(JsonBody).map_err(|refusal| match refusal {
            Refusal::Malformed(problem) => ApiError::Malformed(problem),
            Refusal::Invalid(problems) => ApiError::Invalid(problems),
        })
    }
}

/// Why a body was not read.
pub enum Refusal {
    /// It is not JSON (400).
    Malformed(Problem),
    /// It is JSON of the wrong shape, or breaks the document's schema (422): every problem.
    Invalid(Vec<Problem>),
}

/// Reads a JSON body as the schema `component` of the API: references resolved, integral
/// floats read as integers, serde's problems and the schema's (`schemas`), each named at the
/// most specific pointer. The one reader of request bodies: the server's extractor and the
/// CLI's job and spec files ([`super::read_request`]).
pub fn read_body<T: DeserializeOwned>(
    schemas: Option<&super::contract::BodySchemas>,
    component: &str,
    bytes: &[u8],
) -> Result<T, Refusal> {
    // A JSON number is a number: 486.0 where an integer is wanted is 486, as the schema says.
    let document: Option<serde_json::Value> = serde_json::from_slice(bytes).ok();
    let normalised = document.map(|mut d| (integral_floats_as_integers(&mut d), d));
    let rewritten;
    let bytes = match &normalised {
        Some((true, d)) => {
            rewritten = serde_json::to_vec(d).expect("a document serialises");
            &rewritten[..]
        }
        _ => bytes,
    };
    let body = match parse_json_all(bytes) {
        Ok(v) => v,
        Err(mut errors) if errors[0].syntax => return Err(Refusal::Malformed(errors.remove(0).problem)),
        Err(errors) => {
            let mut problems: Vec<_> = errors.into_iter().map(|e| e.problem).collect();
            // serde loses the path inside an internally tagged enum (a wrong
            // `seed` of a disturbance is reported at the disturbance); the
            // schema check names the field itself.
            if let (Some(schemas), Some((_, document))) = (schemas, &normalised)
                && let Err(found) = schemas.check(component, document)
            {
                problems = most_specific(problems, found);
            }
            return Err(Refusal::Invalid(problems));
        }
    };
    if let (Some(schemas), Some((_, document))) = (schemas, &normalised) {
        schemas.check(component, document).map_err(Refusal::Invalid)?;
    }
    Ok(body)
}

/// The problems of `first` (serde's) and `second` (the schema's), each kept only
/// when no other one points inside what it points at; at one pointer, `first`'s, but for
/// a tag serde does not know, where the schema's names every form (references included).
fn most_specific(first: Vec<Problem>, second: Vec<Problem>) -> Vec<Problem> {
    let inside = |outer: &str, inner: &str| {
        inner.len() > outer.len() && inner.starts_with(outer) && inner.as_bytes()[outer.len()] == b'/'
    };
    let unknown_tag = |p: &Problem| p.message.starts_with("unknown variant");
    let first: Vec<Problem> = first
        .into_iter()
        .filter(|f| !(unknown_tag(f) && second.iter().any(|s| s.pointer == f.pointer)))
        .collect();
    let all: Vec<Problem> = first
        .iter()
        .cloned()
        .chain(second.iter().filter(|p| !first.iter().any(|f| f.pointer == p.pointer)).cloned())
        .collect();
    all.iter().filter(|p| !all.iter().any(|q| inside(&p.pointer, &q.pointer))).cloned().collect()
}

/// Rewrites every float with no fractional part that fits an i64 or u64 as that
/// integer; true when anything changed.
fn integral_floats_as_integers(value: &mut serde_json::Value) -> bool {
    use serde_json::Value;
    match value {
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().expect("a float");
            // -0.0 stays a float: as an integer it would lose its sign.
            let integer = if x.fract() != 0.0 || !x.is_finite() || x.is_sign_negative() && x == 0.0 {
                None
            } else if (0.0..18446744073709551616.0).contains(&x) {
                Some(serde_json::Number::from(x as u64))
            } else if x >= i64::MIN as f64 && x < 0.0 {
                Some(serde_json::Number::from(x as i64))
            } else {
                None
            };
            integer.map(|i| *n = i).is_some()
        }
        Value::Array(items) => {
            items.iter_mut().fold(false, |changed, v| integral_floats_as_integers(v) | changed)
        }
        Value::Object(fields) => {
            fields.values_mut().fold(false, |changed, v| integral_floats_as_integers(v) | changed)
        }
        _ => false,
    }
}

/// The representation a client asked for with `Accept`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Representation {
    /// application/json (also for a missing Accept or */*).
    Json,
    /// text/csv.
    Csv,
    /// Arrow IPC stream or Parquet.
    Columnar(crate::columnar::Columnar),
}

impl Representation {
    /// Every representation a result has, by media type, JSON first (the default).
    pub const RESULT: [(&'static str, Representation); 4] = [
        ("application/json", Representation::Json),
        ("text/csv", Representation::Csv),
        (crate::columnar::ARROW_STREAM, Representation::Columnar(Columnar::Arrow)),
        (crate::columnar::PARQUET, Representation::Columnar(Columnar::Parquet)),
    ];
}

/// The first of `offered` (media type, value) that `Accept` admits, in the
/// client's order; a missing Accept, `*/*` or `application/*` get the first offered.
pub fn negotiate<T: Copy>(headers: &HeaderMap, offered: &[(&str, T)]) -> Result<T, ApiError> {
    let Some(accept) = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()) else {
        return Ok(offered[0].1);
    };
    for range in accept.split(',') {
        let mut pieces = range.split(';');
        let media = pieces.next().unwrap_or("").trim().to_ascii_lowercase();
        // q=0 refuses a range.
        let refused = pieces
            .any(|p| matches!(p.trim().strip_prefix("q="), Some(q) if q.trim().parse::<f64>() == Ok(0.0)));
        if refused {
            continue;
        }
        if media == "*/*" || media == "application/*" {
            return Ok(offered[0].1);
        }
        if let Some((_, found)) = offered.iter().find(|(m, _)| *m == media) {
            return Ok(*found);
        }
    }
    let names: Vec<&str> = offered.iter().map(|(m, _)| *m).collect();
    Err(ApiError::NotAcceptable(format!("cannot produce {accept:?}; ask for one of {}", names.join(", "))))
}

/// A result's representation (JSON, CSV, Arrow or Parquet) from `Accept`.
impl<S: Send + Sync> FromRequestParts<S> for Representation {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        negotiate(&parts.headers, &Representation::RESULT)
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    #[test]
    fn integral_floats_become_integers_and_nothing_else_changes() {
        let mut v = json!({"seed": 486.0, "a": [1.5, -3.0, 1e300, 2, -0.0], "b": {"c": 0.0, "d": "7.0"}});
        assert!(super::integral_floats_as_integers(&mut v));
        assert_eq!(v, json!({"seed": 486, "a": [1.5, -3, 1e300, 2, -0.0], "b": {"c": 0, "d": "7.0"}}));
        assert!(v["a"][4].as_f64().unwrap().is_sign_negative());
        assert!(v["seed"].is_u64() && v["a"][1].is_i64() && v["a"][2].is_f64());
        let mut untouched = json!({"x": [1, 2.5], "y": "z"});
        assert!(!super::integral_floats_as_integers(&mut untouched));
    }
}
