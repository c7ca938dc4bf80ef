# openapi-python-client's configuration for the client the suite generates
# (tests/integration/python.rs). The generator has no reader for these media
# types; as bytes (application/octet-stream) the client still returns them.
project_name_override: torquelab-client
package_name_override: torquelab_client
content_type_overrides:
  application/vnd.apache.parquet: application/octet-stream
  application/vnd.apache.arrow.stream: application/octet-stream
  "application/openmetrics-text; version=1.0.0; charset=utf-8": text/plain
