"""The interface tables are the only source of names: the models' input records have one
field per quantity of the table (with its start value), the adapters fill them by name,
and every output a host reads is the quantity its name says (checked against known
values, so a swapped position fails)."""
from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller import ControllerInputs, ControllerOutputs
from controller import interface as controller_interface
from plant import Plant, PlantInputs, PlantParameters
from plant import interface as plant_interface
from plant.losses import iron_drag

FMUS = Path(__file__).resolve().parents[2] / "fmus"


def adapter(name: str) -> Any:
    """An instance of the FMU's slave class, in this process (no FMU is built)."""
    sys.path.insert(0, str(FMUS))
    try:
        module = __import__(name)
    finally:
        sys.path.remove(str(FMUS))
    return getattr(module, name)(instance_name="test")


def stems(variables: list) -> dict[str, list]:
    out: dict[str, list] = {}
    for v in variables:
        out.setdefault(v.name.partition("[")[0], []).append(v)
    return out


@pytest.mark.parametrize("record, interface", [(PlantInputs, plant_interface),
                                               (ControllerInputs, controller_interface)])
def test_input_records_are_the_tables_quantities_with_their_starts(record: Any,
                                                                   interface: Any) -> None:
    quantities = stems(interface.INPUTS)
    assert [f.name for f in dataclasses.fields(record)] == list(quantities)
    default = record()
    for stem, variables in quantities.items():
        value = getattr(default, stem)
        starts = [v.start for v in variables]
        if "[" in variables[0].name:
            assert np.asarray(value).tolist() == starts, stem
        else:
            assert value == starts[0], stem


@pytest.mark.parametrize("name, record", [("MaglevPlant", PlantInputs),
                                          ("MaglevController", ControllerInputs)])
def test_adapters_fill_each_input_field_from_the_value_of_that_name(name: str,
                                                                    record: Any) -> None:
    slave = adapter(name)
    known = {}
    for k, v in enumerate(slave.inputs):  # a distinct value per input, in its range
        known[v.name] = (k % 2 == 0 if v.type == "Boolean" else k % 6 if v.type == "Integer"
                         else 0.5 + 0.01 * k)
    slave.values.update(known)
    filled = slave._inputs()
    assert isinstance(filled, record)
    for v in slave.inputs:
        stem, bracket, index = v.name.partition("[")
        value = getattr(filled, stem)[int(index[:-1]) - 1] if bracket else getattr(filled, stem)
        assert value == known[v.name], v.name


def test_every_controller_output_is_the_quantity_its_name_says() -> None:
    slave = adapter("MaglevController")
    out = ControllerOutputs(u_lev=np.array([1.1, 1.2, 1.3, 1.4]),
                            u_prop=np.array([2.1, 2.2, 2.3, 2.4]),
                            comm=np.array([1, 2, 3, 4]),
                            estimates=np.array([3.1, 3.2, 3.3, 3.4]),  # z, alpha, beta, delta
                            x_est=4.1, v_x_est=4.2, x_target=4.3, fault=True,
                            fault_message="known")
    slave._take(out)
    expected = {**{f"u_lev[{i}]": 1.0 + 0.1 * i for i in range(1, 5)},
                **{f"u_prop[{i}]": 2.0 + 0.1 * i for i in range(1, 5)},
                **{f"comm[{i}]": i for i in range(1, 5)},
                "z_est": 3.1, "alpha_est": 3.2, "beta_est": 3.3, "delta_est": 3.4,
                "x_est": 4.1, "v_x_est": 4.2, "x_target": 4.3, "fault": True,
                "fault_message": "known"}
    assert set(expected) == {v.name for v in controller_interface.OUTPUTS}
    for name, value in expected.items():
        assert slave.getters[name]() == pytest.approx(value, abs=1e-12), name
    # what the binary serves: the outputs of each type as one vector, in table order
    for type_ in ("Real", "Integer", "Boolean"):
        names = [v.name for v in controller_interface.OUTPUTS if v.type == type_]
        np.testing.assert_allclose(slave.output_vector(type_), [expected[n] for n in names],
                                   rtol=0, atol=1e-12, err_msg=type_)


def test_every_plant_output_is_the_quantity_its_name_says() -> None:
    """After a few steps away from rest (moving, tilted, with coil and drive currents),
    each named output against what it is computed from: the state and the parameters."""
    p = PlantParameters()
    plant = Plant(p)
    plant.reset(x=0.1234, speed=2.0)
    inputs = PlantInputs(u_lev=np.array([0.4, -0.3, 0.2, -0.1]), u_prop=np.full(4, 1.5))
    for _ in range(20):
        out = plant.step(inputs, 1e-3)
    s, kin = plant.state, plant.kin
    q, v, theta, theta_prop = s[:7], s[7:14], s[14:18], s[18:22]
    assert np.abs(q[2:]).max() > 1e-7 and abs(v[0]) > 1.0  # away from rest
    gap = p.nominal_gap + kin.gap @ q
    named = out.as_dict()
    expected = {**dict(zip(plant_interface.DOFS, q)),
                **{f"v_{n}": rate for n, rate in zip(plant_interface.DOFS, v)},
                **{f"d[{i}]": gap[i - 1] for i in range(1, 5)},
                **{f"i_meas[{i}]": theta[i - 1] / p.coil_turns for i in range(1, 5)},
                **{f"F_mag[{i}]": f for i, f in
                   enumerate(plant.magnets.force(theta, gap), start=1)},
                "F_drag": iron_drag(p, v[0]), "P_electronics": p.electronics_power,
                "P_periphery": p.periphery_power,
                "P_cu_lev": p.coil_resistance * float(np.sum((theta / p.coil_turns) ** 2)),
                "P_cu_prop": 2.0 * p.drive_phase_resistance
                * float(np.sum((theta_prop / p.drive_turns) ** 2))}
    for name, value in expected.items():
        assert named[name] == pytest.approx(value, rel=1e-9, abs=1e-12), name
    speed_ratio = (v[0] / p.iron_loss_ref_speed) ** 2
    assert named["P_fe_lev"] == pytest.approx(p.iron_loss_magnets_ref * speed_ratio, rel=1e-9)
    assert named["P_fe_prop"] == pytest.approx(p.iron_loss_drives_ref * speed_ratio, rel=1e-9)
    assert named["P_lev"] == pytest.approx(named["P_electronics"] + named["P_cu_lev"])
    assert named["P_total"] == pytest.approx(sum(named[k] for k in (
        "P_lev", "P_fe_lev", "P_cu_prop", "P_fe_prop", "P_periphery")))
    # the sensors: readings within the joint error and noise of the true gaps, the count a
    # whole number of 1 cm steps behind x, the edge age one step at most
    resolution = p.electrical_period / 6.0
    for i in range(1, 5):
        assert abs(named[f"d_meas[{i}]"] - named[f"d[{i}]"]) < 1e-3
    assert 0.0 <= q[0] - named["x_meas"] < resolution + 1e-12
    assert named["x_meas"] / resolution == pytest.approx(round(named["x_meas"] / resolution))
    assert 0.0 <= named["x_edge_age"] <= 20e-3
    # the thrust: forward, with the drives' currents, and the step average near it
    assert named["F_prop"] > 0.0 and math.isclose(named["F_prop_avg"], named["F_prop"],
                                                  rel_tol=0.5)
    assert set(expected) | {"P_fe_lev", "P_fe_prop", "P_lev", "P_total", "x_meas",
                            "x_edge_age", "F_prop", "F_prop_avg"} | {
        f"d_meas[{i}]" for i in range(1, 5)} == {v.name for v in plant_interface.REAL_OUTPUTS}
