//! The committed OpenAPI document is the one the code generates.
//! `TORQUELAB_UPDATE_OPENAPI=1 cargo test openapi` rewrites it.

use serde_json::Value;

const PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json");

fn generated() -> String {
    serde_json::to_string_pretty(&torquelab::http::openapi()).expect("serialises") + "\n"
}

#[test]
fn committed_openapi_matches_the_code() {
    let fresh = generated();
    if std::env::var_os("TORQUELAB_UPDATE_OPENAPI").is_some() {
        std::fs::create_dir_all(std::path::Path::new(PATH).parent().unwrap()).unwrap();
        std::fs::write(PATH, &fresh).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(PATH).unwrap_or_default();
    assert!(
        committed == fresh,
        "openapi/openapi.json is out of date: run `TORQUELAB_UPDATE_OPENAPI=1 cargo test openapi` and commit it"
    );
}

#[test]
fn every_endpoint_documents_its_errors_and_the_presets_are_examples() {
    let doc: Value = serde_json::from_str(&generated()).unwrap();
    let paths = doc["paths"].as_object().unwrap();
    for route in [
        "/v1/simulations",
        "/v1/jobs",
        "/v1/jobs/{id}",
        "/v1/jobs/{id}/runs/{index}",
        "/v1/jobs/{id}/events",
        "/v1/presets",
        "/v1/presets/{name}",
        "/healthz",
        "/readyz",
        "/metrics",
    ] {
        let item = paths.get(route).unwrap_or_else(|| panic!("{route} is not documented"));
        for (method, op) in item.as_object().unwrap() {
            let responses = op["responses"].as_object().unwrap();
            assert!(!responses.is_empty(), "{method} {route}");
            if route.starts_with("/v1/") {
                assert!(responses.contains_key("401"), "{method} {route} must document 401");
                for (code, r) in responses.iter().filter(|(c, _)| c.starts_with('4') || c.starts_with('5')) {
                    assert!(
                        r["content"]["application/problem+json"].is_object(),
                        "{method} {route} {code} is a problem document"
                    );
                }
            }
        }
    }
    let examples =
        doc["paths"]["/v1/simulations"]["post"]["requestBody"]["content"]["application/json"]["examples"]
            .as_object()
            .unwrap();
    assert!(examples.contains_key("paper-case-3") && examples.contains_key("paper-case-3-reproduced"));
    assert!(doc["components"]["schemas"]["SimulationSpec"].is_object());
    assert!(doc["components"]["securitySchemes"]["bearer"].is_object());
}

#[test]
fn every_response_has_the_description_openapi_requires() {
    let doc: Value = serde_json::from_str(&generated()).unwrap();
    let mut missing = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, operation) in item.as_object().unwrap() {
            for (status, response) in operation["responses"].as_object().into_iter().flatten() {
                if response["description"].as_str().is_none_or(str::is_empty) {
                    missing.push(format!("{} {path} {status}", method.to_uppercase()));
                }
            }
        }
    }
    assert!(missing.is_empty(), "responses without a description: {missing:?}");
}

/// Every series and metric states its unit (`x-unit`, `x-unit-prismatic`), the
/// one its own description gives where it gives one, and the kinematic series
/// are in metres whatever the joint.
#[test]
fn every_series_and_metric_states_its_unit() {
    let doc: serde_json::Value = serde_json::from_str(&generated()).unwrap();
    let schemas = &doc["components"]["schemas"];
    for schema in ["Series", "Metrics", "CartesianMetrics"] {
        let properties = schemas[schema]["properties"].as_object().unwrap();
        assert!(properties.len() >= 5, "{schema}: {} properties", properties.len());
        for (key, p) in properties {
            let (unit, prismatic) = (p["x-unit"].as_str(), p["x-unit-prismatic"].as_str());
            assert!(unit.is_some() && prismatic.is_some(), "{schema}.{key} states no unit: {p}");
            if let (Some(description), Some(unit)) = (p["description"].as_str(), unit)
                && !unit.is_empty()
            {
                assert!(
                    description.contains(unit),
                    "{schema}.{key}: '{unit}' is not the unit its description gives: {description}"
                );
            }
        }
    }
    let series = &schemas["Series"]["properties"];
    assert_eq!(
        (series["q"]["x-unit"].as_str(), series["q"]["x-unit-prismatic"].as_str()),
        (Some("rad"), Some("m"))
    );
    assert_eq!(series["tau"]["x-unit-prismatic"].as_str(), Some("N"));
    for key in ["frames", "frames_desired", "ee_error", "t"] {
        assert_ne!(series[key]["x-unit"].as_str(), Some(""), "{key}");
    }
}
