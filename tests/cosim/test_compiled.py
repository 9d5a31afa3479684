"""The kernels of plant and controller compiled by numba and run as plain Python give the
same closed loop, bit for bit: which of them ran (an FMU's native step, compiled, or a
step Python takes, plain) never shows in results."""
from __future__ import annotations

import inspect
import json
import os
import re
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
out = {}
for model in ("linear", "nonlinear"):  # a feed move (drives, joints), then a lift-off
    r = run(0.6, lambda t: {"x_ref": 0.5}, plant_params=PlantParameters(magnet_model=model))
    out[model] = {k: np.asarray(v, dtype=float).tolist() for k, v in r.items()}
r = run(0.4, lambda t: {"lev_on": t >= 0.05}, initial="skids")
out["skids"] = {k: np.asarray(v, dtype=float).tolist() for k, v in r.items()}
out["compiled"] = [plant.compiled.KERNELS.compiled, controller.compiled.KERNELS.compiled]
print(json.dumps(out))
"""


def closed_loop(disable_jit: bool) -> dict:
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1" if disable_jit else "0"}
    done = subprocess.run([sys.executable, "-c", RUN], capture_output=True, text=True,
                          timeout=900, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def test_compiled_and_plain_python_kernels_agree() -> None:
    # the project installs numba, and the twin compiles where it can
    assert plant.compiled.CAN_COMPILE and controller.compiled.CAN_COMPILE
    fast, plain = closed_loop(False), closed_loop(True)
    assert fast.pop("compiled") == [True, True] and plain.pop("compiled") == [False, False]
    for case, series in fast.items():
        for name, values in series.items():
            np.testing.assert_array_equal(values, plain[case][name], err_msg=f"{case} {name}")
    assert max(fast["linear"]["x"]) > 0.05  # the feed did move
    assert max(fast["skids"]["d[1]"]) > 5e-3 > fast["skids"]["d[1]"][-1]  # and it lifted


def test_kernels_multiply_where_they_square() -> None:
    """Plain Python computes a float's ``x ** 2`` with libm's pow, which may differ from
    x * x in the last bit; compiled code multiplies. In the 10 m/s cruise one such value
    showed (an edge age, 9e-16 s off): kernels write products."""
    powers = {f"{k.__module__}.{k.__name__}": line.strip()
              for registry in (plant.compiled.KERNELS, controller.compiled.KERNELS)
              for k in registry.functions for line in inspect.getsource(k).splitlines()
              if re.search(r"\*\*\s*\d", line.split("#")[0])}
    assert powers == {}
