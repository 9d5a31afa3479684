"""The Plant object: interface names, reset, rhs purity, bad input."""
import math

import numpy as np
import pytest

from plant import InputError, ParameterError, Plant, PlantInputs, PlantParameters
from plant.interface import BOOLEAN_OUTPUTS, INTEGER_OUTPUTS, REAL_OUTPUTS


def test_outputs_carry_the_interface_names() -> None:
    out = Plant().reset().as_dict()
    names = [v.name for v in REAL_OUTPUTS + INTEGER_OUTPUTS + BOOLEAN_OUTPUTS]
    assert list(out) == names
    assert {"d_meas[1]", "i_meas[4]", "x_meas", "sector[3]", "v_delta", "P_total",
            "contact"} <= set(out)


def test_rhs_is_pure() -> None:
    plant = Plant()
    before = plant.state.copy()
    state = before + 1e-4
    first = plant.rhs(0.0, state, PlantInputs(u_lev=np.ones(4)))
    second = plant.rhs(0.0, state, PlantInputs(u_lev=np.ones(4)))
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(plant.state, before)


def test_reset_restores_the_start() -> None:
    plant = Plant()
    first = plant.reset().real.copy()
    for _ in range(20):
        plant.step(PlantInputs(u_prop=np.ones(4)), 1e-3)
    np.testing.assert_array_equal(plant.reset().real, first)
    assert plant.time == 0.0


@pytest.mark.parametrize("inputs, message", [
    (PlantInputs(u_lev=np.array([0.0, math.nan, 0.0, 0.0])), r"u_lev\[2\] must be finite"),
    (PlantInputs(u_prop=np.array([0.0, 0.0, 0.0, math.inf])), r"u_prop\[4\] must be finite"),
    (PlantInputs(comm=np.array([0, 6, 0, 0])), r"comm\[2\] must be an integer 0..5"),
    (PlantInputs(comm=np.array([0.5, 0, 0, 0])), r"comm\[1\] must be an integer 0..5"),
    (PlantInputs(payload_mass=math.nan), "payload_mass must be finite"),
    (PlantInputs(payload_mass=-3.0), "payload_mass must be >= 0"),
    (PlantInputs(payload_mass=5.0, payload_y=2.0), "off the platform"),
    (PlantInputs(u_lev=np.zeros(3)), "u_lev must have 4 entries"),
])
def test_bad_inputs_are_named_and_leave_the_state_untouched(inputs: PlantInputs,
                                                            message: str) -> None:
    plant = Plant()
    before = plant.state.copy()
    with pytest.raises(ValueError, match=message):
        plant.step(inputs, 1e-3)
    np.testing.assert_array_equal(plant.state, before)
    assert plant.time == 0.0


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan, math.inf])
def test_bad_step_sizes_are_rejected(dt: float) -> None:
    with pytest.raises(InputError, match="step size must be a finite positive"):
        Plant().step(PlantInputs(), dt)


def test_bad_initial_conditions_are_rejected() -> None:
    with pytest.raises(InputError, match="initial condition must be one of"):
        Plant().reset("hovering")
    with pytest.raises(InputError, match="initial speed must be finite"):
        Plant().reset(speed=math.nan)


def test_negative_mass_parameter_is_rejected() -> None:
    with pytest.raises(ParameterError, match="body_mass must be > 0"):
        Plant(PlantParameters().replace(body_mass=-5.0))


def test_steps_of_any_size_land_on_the_same_trajectory() -> None:
    """Substepping: one 2 ms step equals twenty 0.1 ms steps (inputs held; the drives
    push front and rear against each other, the rear ones at their half thrust constant
    with twice the command: yaw and torsion, no feed)."""
    a, b = Plant(), Plant()
    inputs = PlantInputs(u_lev=a.state[14:18] / 300 + 0.2,
                         u_prop=np.array([1.0, 1.0, -2.0, -2.0]))
    a.step(inputs, 2e-3)
    for _ in range(20):
        b.step(inputs, 1e-4)
    np.testing.assert_allclose(a.state[:14], b.state[:14], rtol=1e-9, atol=1e-12)


def test_the_rest_on_the_skids_is_kept_and_read_back_bitwise(tmp_path, monkeypatch) -> None:
    """With a store, a later reset reads the rest instead of searching it again; another
    payload is another rest."""
    from plant import Payload, store

    computed = Plant().reset("skids").real
    monkeypatch.setattr(store, "STORE", tmp_path)
    first = Plant().reset("skids").real
    monkeypatch.setattr(Plant, "_skids_rest", None)  # a second plant can only read it
    again = Plant().reset("skids").real
    np.testing.assert_array_equal(first, computed)
    np.testing.assert_array_equal(again, computed)
    monkeypatch.undo()
    monkeypatch.setattr(store, "STORE", tmp_path)
    loaded = Plant().reset("skids", payload=Payload(20.0, 0.1, 0.0)).real
    assert len(list(tmp_path.glob("*.npz"))) == 2 and not np.array_equal(loaded, computed)
