"""The kernels of plant and controller compiled by numba and run as plain Python give the
same closed loop."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import controller.compiled
import plant.compiled

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

RUN = """
import json, sys
import numpy as np
from verification.twin import run
import controller.compiled, plant.compiled
from plant import PlantParameters
out = {"compiled": [plant.compiled.COMPILED, controller.compiled.COMPILED]}
for model in ("linear", "nonlinear"):  # a feed move (drives, joints), then a lift-off
    r = run(0.6, lambda t: {"x_ref": 0.5}, plant_params=PlantParameters(magnet_model=model))
    out[model] = {k: np.asarray(v, dtype=float).tolist() for k, v in r.items()}
r = run(0.4, lambda t: {"lev_on": t >= 0.05}, initial="skids")
out["skids"] = {k: np.asarray(v, dtype=float).tolist() for k, v in r.items()}
print(json.dumps(out))
"""


def closed_loop(disable_jit: bool) -> dict:
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1" if disable_jit else "0"}
    done = subprocess.run([sys.executable, "-c", RUN], capture_output=True, text=True,
                          timeout=900, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def test_compiled_and_plain_python_kernels_agree() -> None:
    # the project installs numba: compiled is the default
    assert plant.compiled.numba is not None and controller.compiled.numba is not None
    fast, plain = closed_loop(False), closed_loop(True)
    assert fast.pop("compiled") == [True, True] and plain.pop("compiled") == [False, False]
    for case, series in fast.items():
        for name, values in series.items():
            a, b = np.array(values), np.array(plain[case][name])
            scale = max(1.0, float(np.abs(b).max()))
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale, err_msg=f"{case} {name}")
    assert max(fast["linear"]["x"]) > 0.05  # the feed did move
    assert max(fast["skids"]["d[1]"]) > 5e-3 > fast["skids"]["d[1]"][-1]  # and it lifted
