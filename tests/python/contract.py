"""The OpenAPI document as a contract, checked against the live server.

Usage: python contract.py BASE_URL COMMITTED_OPENAPI_JSON EXAMPLES_DIR

- the served document is the committed one, and valid OpenAPI 3.1
  (openapi-spec-validator);
- what the server sends and accepts validates against the document's schemas
  (JSON Schema 2020-12, the dialect of OpenAPI 3.1): every preset, library
  model, example job file, a simulation's result, a job and its run table;
- what the server refuses for a wrong tag or an unknown field, the schema
  refuses too.
Prints "all checks passed" at the end; any failure raises.
"""

import json
import sys
import urllib.error
import urllib.request
from pathlib import Path

from jsonschema import Draft202012Validator
from openapi_spec_validator import validate
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

BASE, COMMITTED, EXAMPLES = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])


def call(method, path, body=None):
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(BASE + path, data=data, method=method)
    request.add_header("content-type", "application/json")
    try:
        with urllib.request.urlopen(request, timeout=120) as answer:
            return answer.status, json.loads(answer.read() or b"null")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")


status, served = call("GET", "/openapi.json")
assert status == 200
assert served == json.loads(COMMITTED.read_text()), "the served document is not the committed one"
validate(served)

registry = Registry().with_resource("urn:torquelab", Resource(contents=served, specification=DRAFT202012))


def validator(component):
    return Draft202012Validator(
        {"$ref": f"urn:torquelab#/components/schemas/{component}"}, registry=registry
    )


def errors(component, value):
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator(component).iter_errors(value)]


def valid(component, value, what):
    found = errors(component, value)
    assert not found, f"{what} does not validate as {component}: {found[:5]}"


checked = 0
status, presets = call("GET", "/v1/presets")
assert status == 200 and presets
for brief in presets:
    status, preset = call("GET", f"/v1/presets/{brief['name']}")
    assert status == 200
    valid("PresetView", preset, f"preset {brief['name']}")
    valid("SimulationSpec", preset["spec"], f"preset {brief['name']}'s spec")
    checked += 1
status, models = call("GET", "/v1/models")
assert status == 200 and models
for model in models:
    valid("LibraryModel", model, f"model {model['name']}")
    status, one = call("GET", f"/v1/models/{model['name']}")
    assert status == 200 and one == model
    checked += 1
# Every example is a job, but for the worked identification loop's arms and trajectory.
NOT_JOBS = {"truth.json": "ArmSpec", "identified.json": "ArmSpec", "excite.json": "TrajectorySpec"}
for path in sorted(EXAMPLES.rglob("*.json")):
    component = NOT_JOBS.get(path.name, "JobRequest") if path.parent.name == "identify" else "JobRequest"
    valid(component, json.loads(path.read_text()), str(path))
    checked += 1

# A run's answer and a job's view validate against their schemas.
status, result = call("POST", "/v1/simulations", {"simulation": {"t_end": 0.5}})
assert status == 200, result
valid("SimulationResult", result, "a simulation's result")
status, brief = call("POST", "/v1/jobs", {"kind": "batch", "specs": [{"simulation": {"t_end": 0.2}}]})
assert status == 202, brief
valid("JobBrief", brief, "a job's brief")
for _ in range(600):
    status, job = call("GET", f"/v1/jobs/{brief['id']}")
    if job["progress"]["done"] == job["progress"]["total"]:
        break
valid("JobView", job, "a job's view")
status, run = call("GET", f"/v1/jobs/{brief['id']}/runs/0")
assert status == 200
valid("SimulationResult", run, "a job's run")

# What the server refuses for its shape, the schema refuses too.
elbow = {"model": "two_link_planar", "m1": 1, "m2": 1, "l1": 1, "l2": 1, "i1": 0.1, "i2": 0.1}
refusals = [
    ("an unknown arm field", {"robot": {"nominal": {**elbow, "mass": 3}, "actual": elbow}}),
    ("an unknown arm model", {"robot": {"nominal": {**elbow, "model": "three_link"}, "actual": elbow}}),
    ("an arm without its tag", {"robot": {"nominal": {k: v for k, v in elbow.items() if k != "model"}, "actual": elbow}}),
    ("an unknown controller", {"controller": {"type": "lqr", "kp": [1, 1]}}),
    ("an unknown top-level field", {"simulations": {}}),
]
refusals += [
    ("an integrator given by its index", {"simulation": {"integrator": 0}}),
    ("a trajectory's type given by its index", {"trajectory": {"type": 0}}),
    ("a disturbance with an unknown field", {"disturbances": [{"type": "step", "magnitude": [1, 1], "at": 0, "when": 1}]}),
    ("a trajectory with an unknown field", {"trajectory": {"type": "constant", "position": [0, 0], "speed": 1}}),
]
for what, spec in refusals:
    assert errors("SimulationSpec", spec), f"the schema accepts {what}"
    status, problem = call("POST", "/v1/simulations", spec)
    assert status in (400, 422), f"the server accepts {what}: {status}"
for what, job in [
    ("an empty batch", {"kind": "batch", "specs": []}),
    ("a batch with an unknown field", {"kind": "batch", "specs": [{}], "priority": 1}),
    ("an unknown kind of job", {"kind": "grid", "specs": [{}]}),
]:
    assert errors("JobRequest", job), f"the schema accepts {what}"
    status, problem = call("POST", "/v1/jobs", job)
    assert status in (400, 422), f"the server accepts {what}: {status}"
# A JSON number is a number: 7.0 where an integer is wanted is 7, for the schema and the server.
noisy = {
    "disturbances": [{"type": "measurement_noise", "q_std": [0.001, 0.001], "qdot_std": [0, 0],
                      "sample_period": 0.001, "seed": 7.0}],
    "simulation": {"t_end": 0.1},
}
valid("SimulationSpec", noisy, "an integral float for an integer")
status, _ = call("POST", "/v1/simulations", noisy)
assert status == 200, status
accepted = {"robot": {"nominal": elbow, "actual": elbow}, "simulation": {"t_end": 0.1}}
valid("SimulationSpec", accepted, "the elbow given in full")
status, _ = call("POST", "/v1/simulations", accepted)
assert status == 200

print(f"{checked} documents and every answer validate; all checks passed")
