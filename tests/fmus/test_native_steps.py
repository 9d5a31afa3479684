"""DoSteps the FMUs' binary takes without Python (fmus/native_memory.py): the same results
as the Python steps, bit for bit, whatever calls reach Python in between."""
from __future__ import annotations

import importlib.machinery
import shutil
from pathlib import Path

import pytest

from tests.fmus import test_controller_fmu, test_plant_fmu
from tests.fmus.conftest import cache_without_ahead, drive, maglev_cache

pytestmark = pytest.mark.slow  # FMUs in other processes

H = 1e-3
#: calls that reach the FMU's Python between native steps, before these steps
CALLS = {250: "get parameter", 300: "state", 350: "refused set", 351: "refused set",
         420: "step off the point", 421: "state", 422: "get parameter"}


@pytest.fixture(params=["plant", "controller"])
def case(request, plant_fmu, controller_fmu) -> dict:
    """A driver spec of a closed-loop input sequence for one FMU, recording all outputs."""
    if request.param == "plant":
        steps = [{"h": H, "inputs": test_plant_fmu.as_fmi(u)}
                 for u in test_plant_fmu.recorded_inputs(800)]
        return {"fmu": plant_fmu, "parameters": test_plant_fmu.PARAMS, "steps": steps,
                "record": test_plant_fmu.RECORD, "parameter": "body_mass", "input": "u_lev[2]"}
    sequence = test_controller_fmu.recorded_inputs(600)
    return {"fmu": controller_fmu, "start_inputs": test_controller_fmu.as_fmi(sequence[0]),
            "steps": [{"h": H, "inputs": test_controller_fmu.as_fmi(u)} for u in sequence[1:]],
            "record": test_controller_fmu.RECORD, "parameter": "mass", "input": "z_ref"}


def test_native_steps_equal_python_steps_bitwise(case, tmp_path) -> None:
    native = drive("interleaved", case, tmp_path)
    python = drive("interleaved", case, tmp_path, env={"MAGLEV_NATIVE_STEPS": "0"})
    assert native["rows"] == python["rows"]
    assert python["native"] == 0
    # all but the steps Python takes: the first, lift-off from the skids and contacts
    # (plant), lift-off and the mode switches (controller)
    assert native["native"] > 0.5 * len(case["steps"]), native["native"]


def test_calls_reaching_python_between_native_steps_change_nothing(case, tmp_path) -> None:
    """State round trips, refused values and steps, parameter gets: each makes Python take
    over the native steps' results (and the next step, after a state is set)."""
    plain = drive("interleaved", case, tmp_path)
    interleaved = drive("interleaved", {**case, "calls": CALLS}, tmp_path)
    assert interleaved["rows"] == plain["rows"]
    assert 0 < interleaved["native"] <= plain["native"]


@pytest.fixture(params=["ahead of time", "numba's cache"])
def compiled(request, case, tmp_path) -> dict:
    """Where the driver's FMU finds its compiled code: the native step compiled ahead of
    time (`make fmus`), or only numba's cache (where no C compiler built that); the
    environment of the driver and the variant."""
    env = {} if request.param == "ahead of time" else cache_without_ahead(case["fmu"], tmp_path)
    return {"env": env, "ahead": request.param == "ahead of time"}


def test_a_short_experiment_runs_plain_python_and_a_long_one_compiled_code(case, compiled,
                                                                          tmp_path) -> None:
    """Loading compiled code costs more than a short experiment would save. With a stop
    time 300 steps ahead (fewer than AHEAD_EXPERIMENT, 400, and LONG_EXPERIMENT, 2000),
    the kernels run as plain Python, numba is never imported and every step runs in
    Python; with one further ahead, the binary takes the steps: the native step compiled
    ahead of time needs no numba, numba's cache does. The same bits all along."""
    steps = case["steps"]
    short = {**case, "steps": steps[:300], "stop": 300 * H}
    short_run = drive("interleaved", short, tmp_path, compiled["env"])
    long = drive("interleaved", {**case, "stop": (2001 + len(steps)) * H}, tmp_path,
                 compiled["env"])
    assert short_run["native"] == 0 and not short_run["numba"]
    assert long["native"] > 0.5 * len(steps) and long["numba"] != compiled["ahead"]
    assert short_run["rows"] == long["rows"][:300]
    # the plant's integrator matrices are kept per build: a later process reads them
    again = drive("interleaved", short, tmp_path, compiled["env"])
    assert not again["scipy"] and again["rows"] == short_run["rows"]


def test_a_process_of_many_short_experiments_loads_compiled_code_once_they_add_up(
        case, compiled, tmp_path) -> None:
    """A sweep of short runs: once the process has taken as many steps in plain Python as
    would pay for compiled code (AHEAD_EXPERIMENT, 400, for the native step compiled
    ahead of time; LONG_EXPERIMENT, 2000, for numba's cache), the next runs load it and
    the binary takes their steps. The same bits all along."""
    size = 300 if compiled["ahead"] else 400
    steps = case["steps"][:size]
    runs = drive("sweep", {**case, "steps": steps, "stop": size * H, "runs": 7}, tmp_path,
                 compiled["env"])["runs"]
    plain = 2 if compiled["ahead"] else 5
    assert [r["native"] == 0 for r in runs] == [True] * plain + [False] * (7 - plain)
    assert [r["numba"] for r in runs] == [False] * plain + [not compiled["ahead"]] * (7 - plain)
    alone = drive("interleaved", {**case, "steps": steps}, tmp_path)  # no stop time: long
    assert runs[-1]["native"] == alone["native"] > 0
    assert all(r["rows"] == alone["rows"] for r in runs)


@pytest.mark.parametrize("content", ["garbage", "another module"])
def test_a_module_compiled_ahead_of_time_that_does_not_load_falls_back_to_numba(
        case, content, tmp_path) -> None:
    """The module at the native step's place is bytes that are no library, or the other
    FMU's module (a library without this step's init function): the FMU compiles with
    numba instead, and the results are the same bits."""
    env = cache_without_ahead(case["fmu"], tmp_path)
    home = next(Path(env["MAGLEV_CACHE_DIR"]).iterdir())
    step_module = "plant_native" if (home / "plant_native.py").is_file() else "controller_native"
    other = "controller_native" if step_module == "plant_native" else "plant_native"
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    (home / "ahead").mkdir()
    target = home / "ahead" / f"{step_module}_ahead{suffix}"
    if content == "garbage":
        target.write_bytes(b"\x7fELF not a library" * 100)
    else:
        built = sorted(maglev_cache().glob(f"fmu-*/ahead/{other}_ahead{suffix}"),
                       key=lambda path: path.stat().st_mtime)
        shutil.copy(built[-1], target)
    fallback = drive("interleaved", case, tmp_path, env)
    ahead = drive("interleaved", case, tmp_path)
    assert fallback["numba"] and not ahead["numba"]
    assert fallback["native"] == ahead["native"] > 0.5 * len(case["steps"])
    assert fallback["rows"] == ahead["rows"]
