"""Arrow IPC and Parquet out of the live server and the CLI, read with pyarrow
and pandas and compared with the JSON of the same thing.

Usage: python columnar.py BASE_URL TORQUELAB_BINARY WORK_DIR

- POST /v1/simulations and GET /v1/jobs/{id}/runs/{i}: the series, one row per sample;
- GET /v1/jobs/{id}: the run table, one row per run and joint;
- GET /v1/jobs/{id}/series: every run's series, long format, one row group per run;
- `torquelab run --format parquet|arrow` and `torquelab sweep --parquet FILE`.
Prints "columnar round-trips hold" at the end; any failure raises.
"""

import io
import json
import math
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

BASE, BINARY, WORK = sys.argv[1], sys.argv[2], Path(sys.argv[3])
ARROW, PARQUET = "application/vnd.apache.arrow.stream", "application/vnd.apache.parquet"


def call(method, path, body=None, accept="application/json"):
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(BASE + path, data=data, method=method)
    request.add_header("content-type", "application/json")
    request.add_header("accept", accept)
    with urllib.request.urlopen(request, timeout=120) as answer:
        return answer.headers.get("content-type"), answer.read()


def table(media, data) -> pa.Table:
    if media == PARQUET:
        return pq.read_table(io.BytesIO(data))
    return ipc.open_stream(data).read_all()


def same(a, b, what):
    """Equal, NaN and None both standing for a missing value."""
    def norm(v):
        return None if v is None or (isinstance(v, float) and math.isnan(v)) else v
    assert [norm(x) for x in a] == [norm(x) for x in b], f"{what}: {list(a)[:5]} != {list(b)[:5]}"


def check_series(frame: pd.DataFrame, result, what):
    series = result["series"]
    same(frame["t"], series["t"], f"{what} t")
    expected_columns = ["t"]
    for name, value in series.items():
        if name == "t":
            continue
        if isinstance(value[0], list):
            for j, column in enumerate(value):
                expected_columns.append(f"{name}_{j + 1}")
                same(frame[f"{name}_{j + 1}"], column, f"{what} {name}_{j + 1}")
        else:
            expected_columns.append(name)
            same(frame[name], value, f"{what} {name}")
    assert list(frame.columns) == expected_columns, (what, list(frame.columns))


# One run, both formats, against its JSON.
spec = {"simulation": {"t_end": 2.0}, "record": {"every": 10}}
_, body = call("POST", "/v1/simulations", spec)
expected = json.loads(body)
for media in (ARROW, PARQUET):
    served, data = call("POST", "/v1/simulations", spec, accept=media)
    assert served == media, served
    frame = table(media, data).to_pandas()
    check_series(frame, expected, f"POST /v1/simulations as {media}")
    assert len(frame) == 201

# A sweep: its run table and every run's series.
job_file = {
    "kind": "sweep",
    "base": {"simulation": {"t_end": 1.0}, "record": {"every": 25, "series": ["q", "tau", "w_hat_norm"]}},
    "parameters": [
        {"pointer": "/controller/gamma/0", "values": {"type": "list", "values": [1, 9]}},
        {"pointer": "/controller/gamma/1", "values": {"type": "list", "values": [3, 27]}},
    ],
}
_, body = call("POST", "/v1/jobs", job_file)
job = json.loads(body)
deadline = time.monotonic() + 120
while True:
    _, body = call("GET", f"/v1/jobs/{job['id']}")
    view = json.loads(body)
    if view["progress"]["state"] in ("completed", "failed", "cancelled"):
        break
    assert time.monotonic() < deadline
    time.sleep(0.1)
assert view["progress"]["state"] == "completed", view["progress"]
runs = view["runs"]
results = [json.loads(call("GET", f"/v1/jobs/{job['id']}/runs/{r['index']}")[1]) for r in runs]


def check_run_table(t: pa.Table, what):
    frame = t.to_pandas()
    assert t.schema.field("run").type == pa.uint64() and t.schema.field("joint").type == pa.uint32(), t.schema
    assert len(frame) == 2 * len(runs), (what, len(frame))
    records = frame.to_dict(orient="records")
    for record in records:
        source = runs[int(record["run"])]
        j = int(record["joint"]) - 1
        assert record["state"] == source["state"] and record["message"] == source["message"], what
        for p in source["parameters"]:
            assert record[p["pointer"]] == p["value"], (what, p)
        for metric, values in source["metrics"].items():
            got = record[metric]
            if values[j] is None:
                assert got is None or math.isnan(got), (what, metric, got)
            else:
                assert got == values[j], (what, metric, got, values[j])


for media in (ARROW, PARQUET):
    served, data = call("GET", f"/v1/jobs/{job['id']}", accept=media)
    assert served == media, served
    check_run_table(table(media, data), f"run table as {media}")
    served, data = call("GET", f"/v1/jobs/{job['id']}/runs/3", accept=media)
    check_series(table(media, data).to_pandas(), results[3], f"run 3 as {media}")

for media in (PARQUET, ARROW):
    served, data = call("GET", f"/v1/jobs/{job['id']}/series", accept=media)
    assert served == media, served
    t = table(media, data)
    assert t.schema.names == ["run", "series", "index", "t", "value"], t.schema
    if media == PARQUET:
        assert pq.ParquetFile(io.BytesIO(data)).num_row_groups == len(runs)
    frame = t.to_pandas()
    samples = len(results[0]["series"]["t"])
    assert len(frame) == len(runs) * (2 + 2 + 1) * samples, len(frame)
    for run, result in enumerate(results):
        mine = frame[frame["run"] == run]
        for name, value in result["series"].items():
            if name == "t":
                continue
            columns = value if isinstance(value[0], list) else [value]
            for j, column in enumerate(columns):
                index = None if columns is not value else j + 1
                rows = mine[(mine["series"] == name) & (mine["index"].isna() if index is None else mine["index"] == index)]
                same(rows["value"], column, f"series {media} run {run} {name} {index}")
                same(rows["t"], result["series"]["t"], f"series {media} run {run} t")

# The CLI.
spec_file = WORK / "spec.json"
spec_file.write_text(json.dumps(spec))
cli_json = json.loads(subprocess.run([BINARY, "run", str(spec_file)], check=True, capture_output=True).stdout)
for fmt, media in (("arrow", ARROW), ("parquet", PARQUET)):
    out = WORK / f"run.{fmt}"
    subprocess.run([BINARY, "run", str(spec_file), "--format", fmt, "--output", str(out)], check=True)
    check_series(table(media, out.read_bytes()).to_pandas(), cli_json, f"torquelab run --format {fmt}")
job_path = WORK / "sweep.json"
job_path.write_text(json.dumps(job_file))
parquet_path = WORK / "sweep.parquet"
subprocess.run([BINARY, "sweep", str(job_path), "--parquet", str(parquet_path), "--quiet"], check=True, capture_output=True)
check_run_table(pq.read_table(parquet_path), "torquelab sweep --parquet")

print("columnar round-trips hold")
