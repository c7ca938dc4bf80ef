"""A client generated from the committed OpenAPI document by openapi-python-client,
used as a new user would against the live server.

Usage: python generated_client.py BASE_URL GENERATED_PACKAGE_DIR

Lists presets, runs a PUMA 560 (a serial arm from the library) synchronously,
submits a sweep, follows it to its end, reads its run table and one run's
result, and checks that a wrong field comes back as a 422 naming it. Every
request and answer goes through the generated models (from_dict / to_dict), so
a schema that a generator cannot express fails here. Prints "generated client
works" at the end; any failure raises.
"""

import sys
import time

BASE, PACKAGE = sys.argv[1], sys.argv[2]
sys.path.insert(0, PACKAGE)

from torquelab_client import Client  # noqa: E402
from torquelab_client.api.jobs import get_job, get_run_result, submit_job  # noqa: E402
from torquelab_client.api.presets import get_preset, list_presets  # noqa: E402
from torquelab_client.api.simulations import run_simulation  # noqa: E402
from torquelab_client.models import (  # noqa: E402
    JobBrief,
    JobView,
    ProblemDetails,
    SimulationResult,
    SimulationSpec,
)
from torquelab_client.models.job_request_sweep import JobRequestSweep  # noqa: E402

client = Client(base_url=BASE, timeout=120, raise_on_unexpected_status=True)

presets = list_presets.sync(client=client)
names = [p.name for p in presets]
assert "paper-case-3" in names and "puma560-ctc" in names, names

# A serial arm: the PUMA 560 preset, shortened, through the generated models.
puma = get_preset.sync(name="puma560-ctc", client=client)
spec = puma.spec.to_dict()
assert spec["robot"]["actual"]["model"] == "serial", spec["robot"]
spec["simulation"]["t_end"] = 0.5
spec["record"] = {"every": 10, "series": ["q", "e", "tau"]}
result = run_simulation.sync(client=client, body=SimulationSpec.from_dict(spec))
assert isinstance(result, SimulationResult), result
assert result.status.value == "completed", result.status
q = result.series.q
assert len(q) == 6 and len(q[0]) == len(result.series.t) == 51, (len(q), len(result.series.t))
assert len(result.metrics.rms_error) == 6

# A wrong field is a problem document naming it.
bad = dict(spec, controller={"type": "ctc", "kp": [-1, 1, 1, 1, 1, 1], "kv": [1] * 6})
answer = run_simulation.sync_detailed(client=client, body=SimulationSpec.from_dict(bad))
assert answer.status_code == 422, answer.status_code
assert isinstance(answer.parsed, ProblemDetails), answer.parsed
pointers = [e.pointer for e in answer.parsed.errors]
assert "/controller/kp/0" in pointers, pointers

# A sweep: submit, follow, read.
job_file = {
    "kind": "sweep",
    "base": {"simulation": {"t_end": 1.0}, "record": {"every": 50, "series": ["e"]}},
    "parameters": [{"pointer": "/controller/gamma/0", "values": {"type": "list", "values": [1, 9, 27]}}],
}
brief = submit_job.sync(client=client, body=JobRequestSweep.from_dict(job_file))
assert isinstance(brief, JobBrief), brief
deadline = time.monotonic() + 120
while True:
    view = get_job.sync(id=brief.id, client=client)
    assert isinstance(view, JobView), view
    if view.progress.state.value in ("completed", "failed", "cancelled"):
        break
    assert time.monotonic() < deadline, "the sweep did not finish"
    time.sleep(0.2)
assert view.progress.state.value == "completed", view.progress
assert [r.index for r in view.runs] == [0, 1, 2]
assert [r.parameters[0].value for r in view.runs] == [1, 9, 27]
run = get_run_result.sync(id=brief.id, index=2, client=client)
assert isinstance(run, SimulationResult), run
assert run.metrics.rms_error == view.runs[2].metrics.rms_error
assert len(run.series.e) == 2 and len(run.series.t) == 21

print("generated client works")
