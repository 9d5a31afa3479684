"""DoSteps the FMUs' binary takes without Python (fmus/native_memory.py): the same results
as the Python steps, bit for bit, whatever calls reach Python in between."""
from __future__ import annotations

import pytest

from tests.fmus import test_controller_fmu, test_plant_fmu
from tests.fmus.conftest import drive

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


def test_a_short_experiment_runs_plain_python_and_a_long_one_compiled_code(case, tmp_path
                                                                          ) -> None:
    """Importing numba and loading compiled code cost more than a short experiment would
    save: with a stop time fewer than LONG_EXPERIMENT (2000) steps ahead, the kernels run
    as plain Python, numba is never imported and every step runs in Python; with one
    further ahead, the binary takes the steps. Both give the same bits."""
    steps = len(case["steps"])
    short = drive("interleaved", {**case, "stop": steps * H}, tmp_path)
    long = drive("interleaved", {**case, "stop": 2001 * H + steps * H}, tmp_path)
    assert short["native"] == 0 and not short["numba"]
    assert long["native"] > 0.5 * steps and long["numba"]
    assert short["rows"] == long["rows"]
    # the plant's integrator matrices are kept per build: a later process reads them
    again = drive("interleaved", {**case, "stop": steps * H}, tmp_path)
    assert not again["scipy"] and again["rows"] == short["rows"]


def test_a_process_of_many_short_experiments_compiles_once_they_add_up(case, tmp_path
                                                                       ) -> None:
    """A sweep of short runs: once the process has taken LONG_EXPERIMENT (2000) steps in
    plain Python, what they cost is what compiling costs once, so the next runs compile
    and the binary takes their steps. The same bits all along."""
    steps = case["steps"][:400]
    runs = drive("sweep", {**case, "steps": steps, "stop": len(steps) * H, "runs": 7},
                 tmp_path)["runs"]
    assert [r["numba"] for r in runs] == [False] * 5 + [True] * 2
    assert [r["native"] == 0 for r in runs] == [True] * 5 + [False] * 2
    alone = drive("interleaved", {**case, "steps": steps}, tmp_path)  # no stop time: long
    assert runs[-1]["native"] == alone["native"] > 0
    assert all(r["rows"] == alone["rows"] for r in runs)
