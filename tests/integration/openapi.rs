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
