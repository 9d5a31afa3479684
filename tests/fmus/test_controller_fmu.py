"""MaglevController.fmu: standard-clean, equal to the pure-Python controller, robust."""
from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller import Controller, ControllerInputs, ControllerParameters
from controller.interface import INPUTS, OUTPUTS
from verification.twin import controller_inputs, plant_inputs
from plant import Plant, PlantParameters
from tests.fmus.conftest import assert_same_rows, assert_standard_clean, drive

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

RECORD = [v.name for v in OUTPUTS]
H = 1e-3


def test_validates_with_units_and_descriptions(controller_fmu) -> None:
    assert_standard_clean(controller_fmu)


def as_fmi(inputs: ControllerInputs) -> dict:
    """The FMU's input values (by the interface table's names) of a controller's inputs."""
    values = {}
    for v in INPUTS:
        stem, bracket, index = v.name.partition("[")
        value = getattr(inputs, stem)[int(index[:-1]) - 1] if bracket else getattr(inputs, stem)
        values[v.name] = bool(value) if v.type == "Boolean" else float(value)
    return values


def recorded_inputs(n: int) -> list[ControllerInputs]:
    """Controller inputs of a closed loop: lift-off, then a feed move and a z step."""
    plant, ctrl = Plant(PlantParameters()), Controller()
    y = plant.reset("skids")
    sequence = []
    for k in range(n):
        external = {"x_ref": 0.3, "z_ref": 0.5e-3 if k > n // 2 else 0.0,
                    "zero_power": k > 3 * n // 4}
        inputs = controller_inputs(y, external)
        sequence.append(inputs)
        y = plant.step(plant_inputs(ctrl.step(inputs), {}), H)
    return sequence


@pytest.fixture(scope="module")
def sequence() -> list[ControllerInputs]:
    return recorded_inputs(600)


def test_reproduces_the_pure_python_controller(controller_fmu, sequence, tmp_path) -> None:
    result = drive("replay", {"fmu": controller_fmu, "start_inputs": as_fmi(sequence[0]),
                              "record": RECORD,
                              "steps": [{"h": H, "inputs": as_fmi(u)} for u in sequence[1:]]},
                   tmp_path)
    ctrl = Controller()
    reference = [ctrl.step(u).as_dict() for u in sequence]
    assert_same_rows(result, reference, RECORD)
    assert max(abs(r["u_prop[1]"]) for r in reference) > 0.5  # the drives were used


def test_state_get_set_and_serialize_round_trip(controller_fmu, sequence, tmp_path) -> None:
    steps = [{"h": H, "inputs": as_fmi(u)} for u in sequence[1:300]]
    result = drive("state", {"fmu": controller_fmu, "start_inputs": as_fmi(sequence[0]),
                             "record": RECORD, "steps": steps, "snapshot_after": 150}, tmp_path)
    assert result["first"] == result["second"] == result["third"]


def test_sampling_every_second_step(controller_fmu, sequence, tmp_path) -> None:
    """Ts = 1 ms on a 0.5 ms communication step: new outputs every second step."""
    steps = [{"h": H / 2, "inputs": as_fmi(u)} for u in sequence[1:41] for _ in range(2)]
    result = drive("replay", {"fmu": controller_fmu, "start_inputs": as_fmi(sequence[0]),
                              "record": ["u_lev[1]"], "steps": steps}, tmp_path)
    u = [row[0] for row in result["rows"]]
    ctrl = Controller()
    reference = [ctrl.step(s).u_lev[0] for s in sequence[:41]]
    np.testing.assert_allclose(u[1::2], reference[1:], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u[0::2], reference[:-1], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("parameters, steps, function, status, message", [
    ({}, [{"h": 0.4e-3}], "fmi2DoStep", "discard", "does not fit the sample time"),
    ({"Ts": 1e-3}, [{"h": 2e-3}], "fmi2DoStep", "discard", "does not fit the sample time"),
    ({}, [{"h": H}, {"h": H, "inputs": {"d_meas[3]": math.nan}}], "fmi2SetReal", "error",
     r"d_meas\[3\] = nan is not finite"),
    ({}, [{"h": H}, {"h": H, "inputs": {"z_ref": math.inf}}], "fmi2SetReal", "error",
     "z_ref = inf is not finite"),
    ({"mass": -100.0}, [{"h": H}], "fmi2SetReal", "error", "mass = -100.0 is outside its range"),
    ({"coil_turns": 0.0}, [{"h": H}], "fmi2ExitInitializationMode", "error",
     "coil_turns must be > 0"),
    ({"torsion_time_constant": 1e300}, [{"h": H}], "fmi2SetReal", "error",
     "torsion_time_constant = 1e\\+300 is outside its range"),
])
def test_bad_input_is_refused_where_it_enters(controller_fmu, tmp_path, parameters: dict,
                                              steps: list, function: str, status: str,
                                              message: str) -> None:
    result = drive("bad", {"fmu": controller_fmu, "parameters": parameters, "steps": steps,
                           "record": ["u_lev[1]", "u_lev[3]", "u_prop[2]"]}, tmp_path)
    assert (result["failed"]["function"], result["failed"]["status"]) == (function, status)
    assert any(re.search(message, line) and line.startswith(f"[{status}]") for line in result["log"]), \
        result["log"]
    if result["outputs_after"] is not None:  # readable after a discard: never a NaN command
        assert all(math.isfinite(v) for v in result["outputs_after"].values())
    assert result["alive"]


def test_absurd_reading_is_a_reported_fault_not_a_failure(controller_fmu, tmp_path) -> None:
    steps = [{"h": H}, {"h": H, "inputs": {"d_meas[2]": 0.5}}, {"h": H}]
    result = drive("replay", {"fmu": controller_fmu, "record": ["fault", "fault_message", "u_lev[2]"],
                              "steps": steps}, tmp_path)
    faults = [row[0] for row in result["rows"]]
    assert faults == [False, True, True]  # still set: d_meas[2] stays at 0.5
    assert "d_meas[2] = 0.5 m is not a valid gap" in result["rows"][1][1]
    assert any(line.startswith("[warning]") and "d_meas[2]" in line for line in result["log"])


def test_instances_are_independent_and_reset_restarts(controller_fmu, tmp_path) -> None:
    low = [{"h": H, "inputs": {f"d_meas[{i}]": 3.2e-3 for i in range(1, 5)}}] * 10
    high = [{"h": H, "inputs": {f"d_meas[{i}]": 2.8e-3 for i in range(1, 5)}}] * 10
    result = drive("instances", {"fmu": controller_fmu, "record": ["u_lev[1]", "z_est"],
                                 "steps_a": low, "steps_b": high}, tmp_path)
    a, b = np.array(result["a"]), np.array(result["b"])
    assert a[-1, 1] > 0 > b[-1, 1]
    np.testing.assert_array_equal(np.array(result["a_after_reset"]), a)


def test_100_cycles_run_without_crash_or_growth(controller_fmu, tmp_path) -> None:
    result = drive("cycles", {"fmu": controller_fmu, "n": 100, "steps": [{"h": H}] * 5},
                   tmp_path)
    assert (result["rss_after_kb"] - result["rss_before_kb"]) / 1024 < 20


def test_runs_in_libcosim_with_the_same_outputs(controller_fmu, tmp_path) -> None:
    spec = {"fmu": controller_fmu, "record": ["u_lev[1]", "u_lev[3]", "z_est", "x_target"],
            "start_inputs": {"d_meas[1]": 3.1e-3, "x_ref": 0.5, "i_meas[2]": 0.3},
            "steps": [{"h": H}] * 30}
    theirs = drive("libcosim", spec, tmp_path)
    ours = drive("replay", spec, tmp_path)
    np.testing.assert_allclose(np.array(theirs["rows"]), np.array(ours["rows"]), rtol=1e-12,
                               atol=1e-15)
    assert ours["rows"][-1][3] == pytest.approx(0.48)


def test_design_parameters_are_tunable_at_initialization(controller_fmu, sequence, tmp_path) -> None:
    params = {"fast_omega": 30.0, "Ts": 0.5e-3}
    steps = [{"h": 0.5e-3, "inputs": as_fmi(u)} for u in sequence[1:50]]
    result = drive("replay", {"fmu": controller_fmu, "parameters": params, "record": ["u_lev[1]"],
                              "start_inputs": as_fmi(sequence[0]), "steps": steps}, tmp_path)
    ctrl = Controller(ControllerParameters(**params))
    reference = [ctrl.step(u).u_lev[0] for u in sequence[:50]]
    np.testing.assert_allclose([r[0] for r in result["rows"]], reference[1:], rtol=1e-12, atol=1e-12)


def test_the_fmu_with_default_parameters_never_imports_python_control(controller_fmu) -> None:
    """First instance in a fresh process: the bundled design is used; changing a design
    parameter designs anew (and imports python-control)."""
    code = f"""
import sys
from cosim.fmu import Component
for name, params in (("a", {{}}), ("b", {{"fast_omega": 20.0}})):
    c = Component({str(controller_fmu)!r}, name)
    c.instantiate(); c.setup(0.0); c.set(params); c.exit_initialization()
    print(name, "control" in sys.modules)
    c.terminate_and_free()
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=Path(__file__).resolve().parents[2])
    assert done.stdout.split() == ["a", "False", "b", "True"], done.stderr[-2000:]
