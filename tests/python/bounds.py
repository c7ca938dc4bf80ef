"""Every numeric bound the OpenAPI document states for a simulation spec is the
server's: a value past the bound is refused with a problem at its pointer, and
a value on an inclusive bound is not refused there.

Usage: python bounds.py BASE_URL COMMITTED_OPENAPI_JSON EXAMPLES_DIR

The instances are specs that between them use every part of the schema (each
controller, disturbance, trajectory and arm model, a payload, parameter
variations, the optional settings), sent once (0.01 s long) and walked as the
server resolves them (`resolved.spec`, every default filled in; what is changed
and sent again), with the schema beside them
(oneOf branches chosen by their discriminator). Every bounded place of the
document reachable from SimulationSpec must be met by some instance, so a bound
added to the document without an instance that reaches it fails here too.
Prints "every bound holds" at the end; any failure raises.
"""

import copy
import json
import sys
import urllib.error
import urllib.request
from pathlib import Path

BASE, DOCUMENT, EXAMPLES = sys.argv[1], json.loads(Path(sys.argv[2]).read_text()), Path(sys.argv[3])
SCHEMAS = DOCUMENT["components"]["schemas"]
BOUNDS = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")
SHORT = {"simulation": {"t_end": 0.01}, "record": {"every": 5}}


def post(spec):
    request = urllib.request.Request(BASE + "/v1/simulations", data=json.dumps(spec).encode(), method="POST")
    request.add_header("content-type", "application/json")
    try:
        with urllib.request.urlopen(request, timeout=120) as answer:
            return answer.status, json.loads(answer.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")


def merged(base, extra):
    out = copy.deepcopy(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out


URDF = """<robot name="two">
  <link name="base"/>
  <link name="upper"><inertial><origin xyz="0.25 0 0"/><mass value="4"/>
    <inertia ixx="0.01" iyy="0.2" izz="0.2" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="fore"><inertial><origin xyz="0.25 0 0"/><mass value="4"/>
    <inertia ixx="0.01" iyy="0.2" izz="0.2" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="5"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/><origin xyz="0.5 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="5"/></joint>
</robot>"""

two = [1.0, 2.0]
instances = [
    {},
    {"robot": {"payload": {"mass": 1.0, "inertia": 0.01, "attach_at": 0.0, "detach_at": 0.005},
               "actual": {"model": "two_link_planar", "m1": 8, "m2": 8, "l1": 0.5, "l2": 0.5, "i1": 0.4, "i2": 0.4,
                          "lc1": 0.25, "lc2": 0.25, "g": 10},
               "variations": [{"type": "step", "parameter": "m2", "at": 0.001, "value": 9.0},
                              {"type": "sinusoid", "parameter": "i2", "amplitude": 0.1, "frequency": 1.0, "phase": 0.0}]},
     "simulation": {"torque_limit": [100.0, 100.0], "control_period": 0.002}, "record": {"period": 0.002}},
    {"disturbances": [
        {"type": "paper"},
        {"type": "sinusoid", "amplitude": two, "omega": two, "phase": two},
        {"type": "step", "magnitude": two, "at": 0.001},
        {"type": "viscous", "coefficient": two},
        {"type": "coulomb", "level": two, "sharpness": 100.0},
        {"type": "stribeck", "coulomb": two, "stiction": [2.0, 3.0], "stribeck_velocity": [0.1, 0.1], "viscous": two,
         "sharpness": 100.0},
        {"type": "torque_noise", "std": two, "sample_period": 0.001, "seed": 1},
        {"type": "measurement_noise", "q_std": [0.001, 0.001], "qdot_std": [0.01, 0.01], "sample_period": 0.001, "seed": 2},
    ]},
    {"trajectory": {"type": "quintic", "start": [0, 0], "goal": two, "duration": 1.0, "t0": 0.0}},
    {"trajectory": {"type": "spline", "times": [0.0, 1.0, 2.0], "points": [[0, 0], [1, 1], [0, 0]]}},
    {"trajectory": {"type": "fourier", "period": 5.0, "joints": [{"offset": 0.1, "a": [0.2, 0.1], "b": [0.0, 0.1]},
                                                              {"a": [0.1], "b": [0.3]}]}},
    {"simulation": {"integrator": "dormand_prince45", "max_step": 0.001}},
    {"record": {"spectrum_segment": 8}},
    {"controller": {"type": "pd", "kp": [50.0, 50.0], "kv": [10.0, 10.0]}},
    {"controller": {"type": "pid", "kp": [50.0, 50.0], "ki": [1.0, 1.0], "kv": [10.0, 10.0], "integral_limit": 1.0}},
    {"controller": {"type": "ctc_fuzzy", "projection_radius": 100.0, "sigma": 0.01}},
    {"robot": {"nominal": {"model": "urdf", "urdf": URDF, "gravity": [0, 0, -9.81]},
               "actual": {"model": "urdf", "urdf": URDF, "gravity": [0, 0, -9.81]}},
     "trajectory": {"type": "constant", "position": [0.1, 0.2]}},
]
# Every controller the league compares, on the elbow.
league = json.loads((EXAMPLES / "league/comparators.json").read_text())
for entrant in league["controllers"]:
    spec = {"controller": entrant["controller"]}
    if entrant["controller"]["type"] == "tde":
        spec["simulation"] = {"control_period": 0.001}
    instances.append(spec)
# A serial (DH) arm, every link's parameters: the PUMA 560 preset.
with urllib.request.urlopen(BASE + "/v1/presets/puma560-ctc", timeout=60) as answer:
    instances.append(json.loads(answer.read())["spec"])

resolved = []
for spec in instances:
    status, answer = post(merged(spec, SHORT))
    assert status == 200, f"a base instance is refused: {json.dumps(answer)[:600]}"
    resolved.append(answer["resolved"]["spec"])


def resolve(schema):
    """The schema behind $refs, and the component name it came from (if any)."""
    name = None
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        schema = SCHEMAS[name]
    return schema, name


def branch(schema, value):
    """The oneOf branch that `value` takes (by discriminator, or the non-null one)."""
    options = schema["oneOf"]
    if "discriminator" in schema and isinstance(value, dict):
        tag = value[schema["discriminator"]["propertyName"]]
        return {"$ref": schema["discriminator"]["mapping"][tag]}
    if value is None:
        return None
    others = [o for o in options if resolve(o)[0].get("type") != "null"]
    # A form of another JSON type (a plain array beside tagged objects) is not the value's.
    json_type = {dict: "object", list: "array"}.get(type(value))
    others = [o for o in others if resolve(o)[0].get("type") in (None, json_type)] if json_type else others
    if isinstance(value, dict) and len(others) > 1:
        # An externally tagged union: the branch whose required keys the value has.
        others = [o for o in others if set(resolve(o)[0].get("required", [])) <= set(value)]
    assert len(others) == 1, f"cannot choose a branch of {schema} for {value!r}"
    return others[0]


def walk(value, schema, pointer, place, found):
    """Collects (pointer, place, bounded schema) of every bounded number in `value`."""
    if value is None or isinstance(value, (str, bool)):
        return
    schema, name = resolve(schema)
    if "oneOf" in schema:
        chosen = branch(schema, value)
        if chosen is not None:
            walk(value, chosen, pointer, place, found)
        return
    if isinstance(value, dict):
        for key, item in value.items():
            # A free-form object (a scenario's patch) or a map is not walked for bounds.
            if key in schema.get("properties", {}):
                walk(item, schema["properties"][key], f"{pointer}/{key}", (name or place[0], key), found)
    elif isinstance(value, list):
        for k, item in enumerate(value):
            items = schema.get("items") or (schema.get("prefixItems") or [])[k]
            walk(item, items, f"{pointer}/{k}", place, found)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        if any(b in schema for b in BOUNDS):
            found.append((pointer, place, schema))


def reachable_bounded_places(root="SimulationSpec"):
    """Every (component, property) whose value, or whose items, carry a bound,
    in the components `root` reaches."""
    seen, places, todo = set(), set(), [root]

    def bounded(schema, depth=0):
        schema, _ = resolve(schema)
        if any(b in schema for b in BOUNDS):
            return True
        parts = schema.get("oneOf", []) + ([schema["items"]] if "items" in schema else [])
        return depth < 3 and any(bounded(p, depth + 1) for p in parts)

    def refs(node):
        if isinstance(node, dict):
            if "$ref" in node:
                yield node["$ref"].rsplit("/", 1)[1]
            for v in node.values():
                yield from refs(v)
        elif isinstance(node, list):
            for v in node:
                yield from refs(v)

    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        schema = SCHEMAS[name]
        for key, prop in schema.get("properties", {}).items():
            if bounded(prop):
                places.add((name, key))
        todo.extend(refs(schema))
    return places


def at(document, pointer, value):
    out = copy.deepcopy(document)
    parts = pointer.strip("/").split("/")
    node = out
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return out


def beyond(keyword, bound, integer):
    step = 1 if integer else max(abs(bound), 1.0) * 1e-3
    return {"minimum": bound - step, "maximum": bound + step, "exclusiveMinimum": bound, "exclusiveMaximum": bound}[keyword]


found = []
for spec in resolved:
    walk(spec, {"$ref": "#/components/schemas/SimulationSpec"}, "", ("SimulationSpec", ""), found)
met = {place for _, place, _ in found}
missing = reachable_bounded_places() - met
assert not missing, f"bounded places no instance reaches (add one): {sorted(missing)}"

tested, per_place = 0, {}
# Another rule may refuse a value on its bound there (waypoint times that do not
# increase); a bound's refusal says so.
ABOUT_BOUNDS = ("positive", "negative", "range", "minimum", "maximum", "at least", "at most")


def check_bounds(document, root, send):
    """Sends `document` with each bounded number past, and on, its bound; the
    places it met. At most two occurrences of a place's bound are tried."""
    global tested
    local = []
    walk(document, {"$ref": f"#/components/schemas/{root}"}, "", (root, ""), local)
    for pointer, place, schema in local:
        for keyword in BOUNDS:
            if keyword not in schema or per_place.get((place, keyword), 0) >= 2:
                continue
            per_place[(place, keyword)] = per_place.get((place, keyword), 0) + 1
            integer = schema.get("type") == "integer" or "integer" in (schema.get("type") or [])
            bound = schema[keyword]
            bad = beyond(keyword, bound, integer)
            status, answer = send(at(document, pointer, bad))
            pointers = [e["pointer"] for e in (answer or {}).get("errors", [])]
            assert status == 422 and pointer in pointers, (
                f"{pointer} ({place[0]}.{place[1]}) = {bad!r} is past its documented {keyword} {bound} "
                f"but not refused there: {status} {json.dumps(answer)[:400]}")
            if keyword in ("minimum", "maximum"):
                status, answer = send(at(document, pointer, bound))
                pointers = [e["pointer"] for e in (answer or {}).get("errors", [])
                            if any(w in e["detail"] for w in ABOUT_BOUNDS)]
                assert pointer not in pointers, (
                    f"{pointer} ({place[0]}.{place[1]}) = {bound!r} is on its documented {keyword} "
                    f"but refused there: {json.dumps(answer)[:400]}")
            tested += 1
    return {place for _, place, _ in local}


for spec in resolved:
    check_bounds(spec, "SimulationSpec", post)

# Job requests: their own bounds (the specs inside them are those above).
def submit(job):
    request = urllib.request.Request(BASE + "/v1/jobs", data=json.dumps(job).encode(), method="POST")
    request.add_header("content-type", "application/json")
    try:
        with urllib.request.urlopen(request, timeout=120) as answer:
            brief = json.loads(answer.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")
    # Accepted: it is not what is being tested, so it is cancelled at once (409: it has already ended).
    try:
        urllib.request.urlopen(urllib.request.Request(BASE + f"/v1/jobs/{brief['id']}", method="DELETE"), timeout=60)
    except urllib.error.HTTPError as e:
        assert e.code == 409, e
    return answer.status, brief


short_base = {"simulation": {"t_end": 0.01}, "record": {"every": 5}}
league = json.loads((EXAMPLES / "league/elbow-small.json").read_text())
first = league["controllers"][0]
first["for_arms"] = [{"joints": 3, "controller": {"type": "ctc", "kp": [8, 8, 8], "kv": [5, 5, 5]},
                      "parameters": first["parameters"]}]
tune = json.loads((EXAMPLES / "tuning/elbow-gains.json").read_text())
tune["base"] = short_base
tune["optimiser"]["initial_step"] = 0.3
tune["uncertainty"]["monte_carlo"]["parameters"].append(
    {"pointer": "/robot/actual/i2", "distribution": {"type": "log_uniform", "low": 0.3, "high": 0.5}})
tune["validation"]["shifted"] = {"name": "heavier forearm", "samples": 2, "parameters": [
    {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 14, "high": 16}}]}
league["seeds"] = 2
jobs = [
    {"kind": "sweep", "base": short_base, "parameters": [
        {"pointer": "/controller/gamma/0", "values": {"type": "logspace", "start": 1, "stop": 27, "num": 2}},
        {"pointer": "/controller/gamma/1", "values": {"type": "linspace", "start": 1, "stop": 27, "num": 2}}]},
    {"kind": "monte_carlo", "base": short_base, "samples": 2, "seed": 1,
     "keep_series": {"worst": {"metric": "rms_error", "count": 1}, "sample": 1, "indices": [0]}, "parameters": [
        {"pointer": "/controller/gamma/0", "distribution": {"type": "normal", "mean": 9, "std": 1}},
        {"pointer": "/controller/gamma/1", "distribution": {"type": "log_uniform", "low": 1, "high": 10}}]},
    tune,
    dict(tune, optimiser={"population": 4, "budget": {"evaluations": 8}, "seed": 3}),
    league,
]
for job in jobs:
    status, answer = submit(job)
    assert status == 202, f"a base job is refused: {json.dumps(answer)[:600]}"


job_places = set()
for job in jobs:
    job_places |= check_bounds(job, "JobRequest", submit)
missing = reachable_bounded_places("JobRequest") - reachable_bounded_places("SimulationSpec") - job_places
assert not missing, f"bounded places of job requests no job reaches (add one): {sorted(missing)}"

print(f"{tested} bounds at {len(met | job_places)} places, every bound holds")
