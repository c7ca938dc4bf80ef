"""The package against a live service: TORQUELAB_URL names it (the Rust suite,
tests/integration/python.rs, starts the binary and runs these with pytest).

Every flavour of table (pandas, polars when installed, dicts) is checked
against the service's JSON, which the tests read themselves with httpx.
"""

from __future__ import annotations

import math
import os

import httpx
import pytest

import torquelab
from torquelab import Client, InvalidRequest, NotFound, TooManyRequests, Unauthorized

URL = os.environ["TORQUELAB_URL"]
# Where that service keeps studies' tables (it plans sweeps of more than 1000 runs as studies).
RESULTS_URL = os.environ["TORQUELAB_RESULTS_URL"]
# A second service that asks for bearer tokens (its tokens file: "open", no limit; "slow", one
# request a second).
GUARDED = os.environ["TORQUELAB_GUARDED_URL"]
FLAVOURS = ["dict", "pandas"] + (["polars"] if __import__("importlib").util.find_spec("polars") else [])

SWEEP = {
    "kind": "sweep",
    "name": "python-client-sweep",
    "base": {"simulation": {"t_end": 1.0}, "record": {"every": 50, "series": ["e", "tau", "w_hat_norm"]}},
    "parameters": [{"pointer": "/controller/gamma/0", "values": {"type": "list", "values": [1, 9, 27]}}],
}


def raw(method: str, path: str, body=None):
    answer = httpx.request(method, URL + path, json=body, timeout=120)
    answer.raise_for_status()
    return answer.json()


def without_timing(result: dict) -> dict:
    """A result without its wall time (the one field that differs between two runs)."""
    return {k: v for k, v in result.items() if k != "wall_time_s"}


def rows_of(table, flavour: str) -> list[dict]:
    """A table's rows as dicts, whatever its flavour (NaN and None both None)."""
    if flavour == "pandas":
        records = table.to_dict(orient="records")
    elif flavour == "polars":
        records = table.to_dicts()
    else:
        names = list(table)
        records = [dict(zip(names, values)) for values in zip(*table.values())]

    def clean(v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return None
        return v.item() if hasattr(v, "item") else v

    return [{k: clean(v) for k, v in r.items()} for r in records]


@pytest.fixture(scope="module")
def sweep():
    with Client(URL, frames="dict") as tl:
        job = tl.submit(SWEEP)
        done = tl.wait(job, progress=True, timeout=120)
    return job, done


def test_presets_and_models_are_the_services():
    with Client(URL) as tl:
        presets = tl.presets()
        assert [p.name for p in presets] == [p["name"] for p in raw("GET", "/v1/presets")]
        assert tl.preset("puma560-ctc") == raw("GET", "/v1/presets/puma560-ctc")["spec"]
        assert [m["name"] for m in tl.models()] == [m["name"] for m in raw("GET", "/v1/models")]
        assert tl.model("panda")["name"] == "panda"


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_run_by_preset_name_gives_its_series_and_metrics_as_tables(flavour):
    spec = raw("GET", "/v1/presets/paper-case-3-reproduced")["spec"]
    spec["simulation"]["t_end"] = 2.0
    expected = raw("POST", "/v1/simulations", spec)
    with Client(URL, frames=flavour) as tl:
        result = tl.run(spec)
    assert result.completed and result.status == expected["status"]
    assert without_timing(result.raw) == without_timing(expected)
    series = rows_of(result.series, flavour)
    assert len(series) == len(expected["series"]["t"])
    assert [r["t"] for r in series] == expected["series"]["t"]
    assert [r["q_2"] for r in series] == expected["series"]["q"][1]
    assert [r["w_hat_norm"] for r in series] == expected["series"]["w_hat_norm"]
    metrics = rows_of(result.metrics, flavour)
    assert [m["joint"] for m in metrics] == [1, 2]
    assert [m["rms_error_tail"] for m in metrics] == expected["metrics"]["rms_error_tail"]


def test_a_run_of_a_preset_by_name_is_that_preset():
    with Client(URL, frames="dict") as tl:
        result = tl.run("paper-case-1")
    assert result.raw["spec_hash"] == raw("POST", "/v1/simulations", raw("GET", "/v1/presets/paper-case-1")["spec"])["spec_hash"]


def test_bad_input_raises_an_error_that_names_every_field():
    with Client(URL) as tl:
        with pytest.raises(InvalidRequest) as refused:
            tl.run({"controller": {"type": "ctc", "kp": [-1, 1], "kv": [1]}})
    error = refused.value
    assert error.status == 422
    assert error.pointers == ["/controller/kp/0", "/controller/kv"]
    assert "/controller/kp/0: Kp" in str(error) and "/controller/kv:" in str(error)
    with Client(URL) as tl:
        with pytest.raises(InvalidRequest) as refused:
            tl.submit({"kind": "sweep", "base": {}, "parameters": [{"pointer": "/nowhere", "values": {"type": "list", "values": [1]}}]})
    assert refused.value.pointers and refused.value.pointers[0].startswith("/parameters/0/pointer")
    with Client(URL) as tl, pytest.raises(NotFound):
        tl.result("00000000-0000-4000-8000-000000000000", 0)


def test_wait_follows_a_job_to_its_end(sweep):
    job, done = sweep
    assert job.kind == "sweep" and job.total == 3
    assert done.finished and done.state == "completed" and done.done == 3
    assert done.used_cpu_s > 0


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_the_run_table_is_the_jobs(sweep, flavour):
    job, _ = sweep
    view = raw("GET", f"/v1/jobs/{job.id}")
    with Client(URL, frames=flavour) as tl:
        table = rows_of(tl.runs(job), flavour)
    assert len(table) == 3 * 2  # three runs, two joints
    for row in table:
        source = view["runs"][row["run"]]
        j = row["joint"] - 1
        assert row["state"] == source["state"] == "completed"
        assert row["/controller/gamma/0"] == source["parameters"][0]["value"]
        for metric in ("rms_error", "max_abs_torque", "control_energy"):
            assert row[metric] == source["metrics"][metric][j]
        assert row["settling_time"] == source["metrics"]["settling_time"][j]


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_a_runs_result_and_the_jobs_series_are_the_services(sweep, flavour):
    job, _ = sweep
    with Client(URL, frames=flavour) as tl:
        result = tl.result(job, 2)
        long = rows_of(tl.series(job), flavour)
    expected = raw("GET", f"/v1/jobs/{job.id}/runs/2")
    assert result.raw == expected
    assert [r["tau_1"] for r in rows_of(result.series, flavour)] == expected["series"]["tau"][0]
    samples = len(expected["series"]["t"])
    # e and tau per joint (2 + 2 columns) and the scalar w_hat_norm, for three runs.
    assert len(long) == 3 * 5 * samples
    run2 = [r for r in long if r["run"] == 2]
    e2 = [r["value"] for r in run2 if r["series"] == "e" and r["index"] == 2]
    assert e2 == expected["series"]["e"][1]
    w = [r for r in run2 if r["series"] == "w_hat_norm"]
    assert [r["value"] for r in w] == expected["series"]["w_hat_norm"]
    assert all(r["index"] is None for r in w)
    assert [r["t"] for r in w] == expected["series"]["t"]


def test_cancel_stops_a_job():
    long_sweep = dict(SWEEP, base={"simulation": {"t_end": 60.0}, "record": {"every": 1000}})
    long_sweep["parameters"] = [{"pointer": "/controller/gamma/0", "values": {"type": "linspace", "start": 1, "stop": 30, "num": 40}}]
    with Client(URL, frames="dict") as tl:
        job = tl.submit(long_sweep)
        tl.cancel(job)
        ended = tl.wait(job, progress=False, timeout=60)
        states = set(tl.runs(job)["state"])
    assert ended.state == "cancelled" and ended.finished
    assert "cancelled" in states, states


def test_the_package_is_typed_and_versioned():
    assert torquelab.__version__ == "0.1.0"
    assert os.path.exists(os.path.join(os.path.dirname(torquelab.__file__), "py.typed"))


def test_the_token_is_sent_and_a_missing_or_unknown_one_is_refused():
    expected = [p["name"] for p in raw("GET", "/v1/presets")]
    for token in (None, "not-a-token"):
        with Client(GUARDED, token=token, frames="dict") as tl:
            with pytest.raises(Unauthorized) as refused:
                tl.presets()
        assert refused.value.status == 401, refused.value
    with Client(GUARDED, token="t-open-0123456789abcdef", frames="dict") as tl:
        assert [p.name for p in tl.presets()] == expected


def test_over_its_rate_a_token_is_answered_429_with_when_to_retry():
    with Client(GUARDED, token="t-slow-0123456789abcdef", frames="dict") as tl:
        tl.presets()
        with pytest.raises(TooManyRequests) as refused:
            tl.presets()
    assert refused.value.status == 429
    assert refused.value.retry_after is not None and refused.value.retry_after >= 1, refused.value


def test_a_request_past_the_clients_timeout_raises_and_wait_keeps_its_deadline():
    # 10^5 steps: well past a 20 ms timeout, short enough not to hold a worker long after it.
    short = {"simulation": {"t_end": 10.0, "dt": 1e-4}, "record": {"every": 100000, "series": ["e"]}}
    with Client(URL, frames="dict", timeout=0.02) as impatient:
        with pytest.raises(httpx.TimeoutException):
            impatient.run(short)
    # 9 x 10^5 steps, silent between its start and its end: wait() must not outlive its deadline.
    long = {"simulation": {"t_end": 90.0, "dt": 1e-4}, "record": {"every": 100000, "series": ["e"]}}
    with Client(URL, frames="dict") as tl:
        job = tl.submit({"kind": "batch", "specs": [long]})
        started = __import__("time").monotonic()
        with pytest.raises(TimeoutError):
            tl.wait(job, progress=False, timeout=0.5)
        assert __import__("time").monotonic() - started < 5.0
        tl.cancel(job)
        assert tl.wait(job, progress=False, timeout=60).state == "cancelled"


def test_a_studys_table_reads_as_one_frame_through_the_api_and_straight_from_its_store():
    study = {
        "kind": "monte_carlo", "samples": 1500, "seed": 3,
        "base": {"simulation": {"t_end": 0.02}},
        "parameters": [{"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 6, "high": 10}}],
    }
    with Client(URL, frames="pandas") as tl:
        job = tl.wait(tl.submit(study), progress=False, timeout=120)
        assert job.state == "completed"
        frame = tl.runs(job)
        assert len(frame) == 2 * 1500  # one row per run and joint
        assert sorted(set(frame["run"])) == list(range(1500))
        summary = tl.view(job)["summary"]
        assert summary["quantile_relative_error"] == 0.01
    stored = torquelab.study_dataset(RESULTS_URL, job).to_table().to_pandas()
    stored = stored.sort_values(["run", "joint"]).reset_index(drop=True)
    assert stored.equals(frame.sort_values(["run", "joint"]).reset_index(drop=True))


def test_a_studys_kept_series_read_through_the_api_and_from_its_store_are_the_same():
    study = {
        "kind": "monte_carlo", "samples": 1500, "seed": 4,
        "base": {"simulation": {"t_end": 0.02}, "record": {"series": ["e"]}},
        "parameters": [{"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 6, "high": 10}}],
        "keep_series": {"worst": {"metric": "rms_error", "count": 2}, "indices": [7]},
    }
    with Client(URL, frames="pandas") as tl:
        job = tl.wait(tl.submit(study), progress=False, timeout=120)
        kept = tl.view(job)["summary"]["kept_series"]
        frame = tl.series(job)
    assert kept["named"] == [7] and len(kept["worst"]) == 2
    runs = set(frame["run"])
    assert {7} | {w["run"] for w in kept["worst"]} <= runs and len(runs) == kept["stored"]
    stored = torquelab.series_dataset(RESULTS_URL, job).to_table().to_pandas()
    order = ["run", "series", "index", "t"]
    assert stored.sort_values(order).reset_index(drop=True).equals(frame.sort_values(order).reset_index(drop=True))
    # Dicts: the study's named and worst runs, computed again, the same numbers.
    with Client(URL, frames="dict") as tl:
        rows = tl.series(job)
    again = [v for r, s, v in zip(rows["run"], rows["series"], rows["value"]) if r == 7 and s == "e"]
    seven = frame[(frame["run"] == 7) & (frame["series"] == "e")]
    assert again and sorted(again) == sorted(seven["value"].tolist())
