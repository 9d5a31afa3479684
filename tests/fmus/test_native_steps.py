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


def test_a_short_experiment_does_not_load_the_native_step(case, tmp_path) -> None:
    """Loading costs more than a short experiment's native steps would save: with a stop
    time fewer than NATIVE_MIN_STEPS (3000) steps ahead, every step runs in Python; with
    one further ahead, the binary takes them."""
    steps = len(case["steps"])
    short = drive("interleaved", {**case, "stop": steps * H}, tmp_path)
    long = drive("interleaved", {**case, "stop": 3001 * H + steps * H}, tmp_path)
    assert short["native"] == 0 and long["native"] > 0.5 * steps
    assert short["rows"] == long["rows"]
