"""The torque spectrum of a run (`record.spectrum_segment`) against
scipy.signal.welch of the same torque, recorded at every step, and the
refusals of a spectrum that cannot be computed.

Usage: python spectrum.py BASE_URL
Prints "the spectrum is scipy's" at the end; any failure raises.
"""

import json
import sys
import urllib.error
import urllib.request

import numpy as np
from scipy.signal import welch

BASE = sys.argv[1]


def post(path, body):
    request = urllib.request.Request(BASE + path, data=json.dumps(body).encode(), method="POST")
    request.add_header("content-type", "application/json")
    try:
        with urllib.request.urlopen(request, timeout=120) as answer:
            return answer.status, json.loads(answer.read())
    except urllib.error.HTTPError as refused:
        return refused.code, json.loads(refused.read())


def preset(name):
    with urllib.request.urlopen(f"{BASE}/v1/presets/{name}", timeout=30) as answer:
        return json.loads(answer.read())["spec"]


# The paper's case 3 and the PUMA 560 with a torque limit (clipped torques have
# sharp corners), at every step, with segments of even and odd length.
cases = []
elbow = preset("paper-case-3")
elbow["simulation"]["t_end"] = 4.0
cases.append((elbow, 512))
puma = preset("puma560-ctc")
puma["simulation"]["t_end"] = 1.5
puma["simulation"]["torque_limit"] = [60.0, 60.0, 30.0, 5.0, 5.0, 5.0]
cases.append((puma, 301))
for spec, segment in cases:
    spec["record"] = {"every": 1, "series": ["tau"], "spectrum_segment": segment}
    status, result = post("/v1/simulations", spec)
    assert status == 200, result
    fs = 1.0 / spec["simulation"]["dt"]
    got = result["spectrum"]
    assert got["segment"] == segment and got["sample_rate"] == fs, got
    for j, tau in enumerate(result["series"]["tau"]):
        f, p = welch(np.array(tau), fs=fs, nperseg=segment)
        assert np.allclose(got["frequency"], f, rtol=0, atol=1e-9), "frequencies"
        assert np.allclose(got["tau"][j], p, rtol=1e-9, atol=1e-12 * p.max()), f"joint {j + 1}: {np.max(np.abs(np.array(got['tau'][j]) - p))}"
        assert got["segments"] == (len(tau) - segment // 2) // (segment - segment // 2)
    print(f"{len(result['series']['tau'])} joints, segment {segment}: equal to scipy.signal.welch")

# Refused, at the field: a variable-step integrator, a segment longer than the run, too short a segment.
dopri = preset("paper-case-3")
dopri["simulation"]["integrator"] = "dormand_prince45"
dopri["record"]["spectrum_segment"] = 256
longer = preset("paper-case-3")
longer["simulation"]["t_end"] = 0.1
longer["record"]["spectrum_segment"] = 102
short = preset("paper-case-3")
short["record"]["spectrum_segment"] = 4
for spec, words in [(dopri, "fixed-step"), (longer, "longer than the run"), (short, "outside the range [8, 65536]")]:
    status, problem = post("/v1/simulations", spec)
    assert status == 422, problem
    pointers = [e["pointer"] for e in problem["errors"]]
    assert "/record/spectrum_segment" in pointers, problem
    assert any(words in e["detail"] for e in problem["errors"]), problem
# A spectrum counts in the answer's size (--max-response-values, 4,000,000 by
# default): 148,001 samples of 27 columns are 3,996,027 values, and a segment of
# 65,536 samples adds 3 x 32,769 more.
big = preset("paper-case-3")
big["simulation"]["t_end"] = 148.0
thirteen = ["q", "qd", "e", "tau", "tau0", "tau_c", "rho", "rho_hat", "qdot", "qd_dot", "qddot", "qd_ddot", "edot"]
big["record"] = {"every": 1, "series": thirteen, "spectrum_segment": 65536}
status, problem = post("/v1/simulations", big)
assert status == 422 and [e["pointer"] for e in problem["errors"]] == ["/record/spectrum_segment"], problem
assert "spectrum values" in problem["errors"][0]["detail"], problem
# The longest segment a 0.1 s run at 1 ms can take is its 101 samples.
longer["record"]["spectrum_segment"] = 101
status, result = post("/v1/simulations", longer)
assert status == 200 and result["spectrum"]["segments"] == 1, result
# Not asked for, not there.
status, result = post("/v1/simulations", preset("paper-case-2"))
assert status == 200 and "spectrum" not in result
print("the spectrum is scipy's")
