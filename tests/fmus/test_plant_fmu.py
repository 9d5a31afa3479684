"""MaglevPlant.fmu: standard-clean, equal to the pure-Python plant, robust at the FMI boundary."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from controller import Controller
from verification.twin import controller_inputs
from plant import Plant, PlantInputs, PlantParameters
from plant.interface import OUTPUTS
from tests.fmus.conftest import assert_same_rows, assert_standard_clean, drive

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

RECORD = [v.name for v in OUTPUTS]
H = 1e-3


def test_validates_with_units_and_descriptions(plant_fmu) -> None:
    assert_standard_clean(plant_fmu)


def recorded_inputs(n: int) -> list[PlantInputs]:
    """A closed-loop input sequence: lift-off from the skids, a payload, the drives."""
    params = PlantParameters(magnet_model="nonlinear")
    plant, ctrl = Plant(params), Controller()
    y = plant.reset("skids")
    sequence = []
    for k in range(n):
        external = {"x_ref": 0.5}
        u = ctrl.step(controller_inputs(y, external))
        load = 15.0 if k >= n // 2 else 0.0
        inputs = PlantInputs(u_lev=u.u_lev, u_prop=u.u_prop, comm=u.comm, payload_mass=load,
                             payload_x=0.2, payload_y=0.1)
        sequence.append(inputs)
        y = plant.step(inputs, H)
    return sequence


def as_fmi(inputs: PlantInputs) -> dict:
    values = {"payload_mass": inputs.payload_mass, "payload_x": inputs.payload_x,
              "payload_y": inputs.payload_y}
    for i in range(4):
        values[f"u_lev[{i + 1}]"] = float(inputs.u_lev[i])
        values[f"u_prop[{i + 1}]"] = float(inputs.u_prop[i])
        values[f"comm[{i + 1}]"] = int(inputs.comm[i])
    return values


PARAMS = {"magnet_model": 1, "initial_condition": 1}  # nonlinear, on the skids


@pytest.fixture(scope="module")
def sequence() -> list[PlantInputs]:
    return recorded_inputs(400)


def test_reproduces_the_pure_python_plant(plant_fmu, sequence, tmp_path) -> None:
    result = drive("replay", {"fmu": plant_fmu, "parameters": PARAMS, "record": RECORD,
                              "steps": [{"h": H, "inputs": as_fmi(u)} for u in sequence]},
                   tmp_path)
    plant = Plant(PlantParameters(magnet_model="nonlinear"))
    reference = [plant.reset("skids").as_dict()]
    reference += [plant.step(u, H).as_dict() for u in sequence]
    assert_same_rows(result, reference, RECORD)
    assert reference[-1]["x"] > 0.01 and not reference[-1]["contact"]  # it lifted and moved


def test_state_get_set_and_serialize_round_trip(plant_fmu, sequence, tmp_path) -> None:
    steps = [{"h": H, "inputs": as_fmi(u)} for u in sequence[:200]]
    result = drive("state", {"fmu": plant_fmu, "parameters": PARAMS, "record": RECORD,
                             "steps": steps, "snapshot_after": 120}, tmp_path)
    assert result["first"] == result["second"] == result["third"]
    assert len(result["first"]) == 80 and result["bytes"] > 1000


@pytest.mark.parametrize("parameters, inputs, function, status, message", [
    ({}, {"u_lev[2]": math.nan}, "fmi2SetReal", "error", r"u_lev\[2\] = nan is not finite"),
    ({}, {"payload_mass": math.inf}, "fmi2SetReal", "error", "payload_mass = inf is not finite"),
    ({}, {"payload_mass": 1e300}, "fmi2SetReal", "error",
     r"payload_mass = 1e\+300 is outside its range \[0.0, 200.0\]"),
    ({}, {"comm[1]": 9}, "fmi2SetInteger", "error", r"comm\[1\] = 9 is outside its range"),
    ({}, {"payload_mass": 10.0, "payload_x": 3.0}, "fmi2DoStep", "discard", "off the platform"),
    ({"body_mass": -50.0}, {}, "fmi2SetReal", "error", "body_mass = -50.0 is outside its range"),
    ({"coil_turns": 0.0}, {}, "fmi2ExitInitializationMode", "error", "coil_turns must be > 0"),
    ({"initial_condition": 2}, {}, "fmi2SetInteger", "error",
     r"initial_condition = 2 is outside its range \[0, 1\]"),
])
def test_bad_input_is_refused_where_it_enters(plant_fmu, tmp_path, parameters: dict,
                                              inputs: dict, function: str, status: str,
                                              message: str) -> None:
    steps = [{"h": H}] * 3 + [{"h": H, "inputs": inputs}] + [{"h": H}]
    result = drive("bad", {"fmu": plant_fmu, "parameters": parameters, "steps": steps,
                           "record": ["d[1]", "z", "P_total"]}, tmp_path)
    assert (result["failed"]["function"], result["failed"]["status"]) == (function, status)
    assert any(re.search(message, line) and line.startswith(f"[{status}]") for line in result["log"])
    if result["outputs_after"] is not None:  # readable after a discard: never a NaN
        assert all(math.isfinite(v) for v in result["outputs_after"].values())
    assert result["alive"]


def test_instances_are_independent_and_reset_restarts(plant_fmu, tmp_path) -> None:
    up = [{"h": H, "inputs": {f"u_lev[{i}]": 1.0 for i in range(1, 5)}}] * 20
    down = [{"h": H, "inputs": {f"u_lev[{i}]": -1.0 for i in range(1, 5)}}] * 20
    result = drive("instances", {"fmu": plant_fmu, "record": ["z", "i_meas[1]"],
                                 "steps_a": up, "steps_b": down}, tmp_path)
    a, b = np.array(result["a"]), np.array(result["b"])
    assert a[-1, 0] < 0 < b[-1, 0]  # a rises (z down is positive), b falls
    np.testing.assert_array_equal(np.array(result["a_after_reset"]), a)
    plant = Plant()
    plant.reset()
    for _ in range(20):
        out = plant.step(PlantInputs(u_lev=np.ones(4)), H)
    assert a[-1, 0] == out["z"]


def test_100_cycles_run_without_crash_or_growth(plant_fmu, tmp_path) -> None:
    result = drive("cycles", {"fmu": plant_fmu, "n": 100, "steps": [{"h": H}] * 5}, tmp_path)
    growth_mb = (result["rss_after_kb"] - result["rss_before_kb"]) / 1024
    assert growth_mb < 20, growth_mb  # pythonfmu keeps ~10 kB per instance; no model leaks


def test_runs_in_libcosim_with_the_same_outputs(plant_fmu, tmp_path) -> None:
    plant = Plant()
    plant.reset()
    hold = {f"u_lev[{i + 1}]": float(plant.state[14 + i] / 300.0) for i in range(4)}
    hold.update({f"u_prop[{i}]": 0.5 for i in range(1, 5)})
    spec = {"fmu": plant_fmu, "start_inputs": hold, "record": ["d[1]", "d[3]", "x", "z", "beta"],
            "steps": [{"h": H}] * 50}
    theirs = drive("libcosim", spec, tmp_path)
    ours = drive("replay", spec, tmp_path)
    assert "error" not in theirs
    np.testing.assert_allclose(np.array(theirs["rows"]), np.array(ours["rows"]), rtol=0,
                               atol=1e-15)
    assert np.ptp(np.array(ours["rows"])[:, 2]) > 0  # the drives moved it
