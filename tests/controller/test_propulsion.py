"""Propulsion: the 2 m feed move, 6 cm quantization, six-step commutation, anti-windup."""
import numpy as np
import pytest

from controller import Controller, ControllerInputs, ControllerParameters
from controller.propulsion import PropulsionControl
from cosim.twin import run
from plant import Plant, PlantInputs


@pytest.fixture(scope="module")
def move() -> dict:
    return run(8.0, lambda t: {"x_ref": 2.0 if t >= 0.2 else 0.0})


def test_feed_move_stops_at_the_nearest_rest_position(move: dict) -> None:
    assert move["x_target"][-1] == pytest.approx(1.98)  # 2.0 m -> 33 x 6 cm
    assert abs(move["x"][-1] - 1.98) < 0.01  # within one 1 cm count
    assert abs(move["v_x"][-1]) < 0.02
    assert not move["contact"].any()
    assert np.abs(move["z"]).max() < 0.5e-3


def test_speed_estimate_follows_the_cruise(move: dict) -> None:
    cruise = (move["time"] > 1.5) & (move["time"] < 1.9)
    assert np.abs(move["v_x"][cruise] - 1.0).max() < 0.1  # at the 1 m/s speed limit
    np.testing.assert_allclose(move["v_x_est"][cruise], move["v_x"][cruise], atol=0.05)


def test_thrust_saturates_without_winding_up(move: dict) -> None:
    params = ControllerParameters()
    assert np.abs(move["F_prop"]).max() < params.thrust_limit + 10.0  # + cogging
    accel = (move["time"] > 0.3) & (move["time"] < 1.0)
    assert np.abs(move["F_prop"][accel]).max() > 0.9 * params.thrust_limit  # saturated
    assert move["v_x"].max() < 1.1 * params.speed_limit  # no windup overshoot


@pytest.mark.parametrize("x_ref, target", [(2.0, 1.98), (2.02, 2.04), (-0.04, -0.06),
                                           (0.029, 0.0), (0.031, 0.06)])
def test_targets_are_quantized_to_6_cm(x_ref: float, target: float) -> None:
    assert PropulsionControl(ControllerParameters()).quantize(x_ref) == pytest.approx(target)


def test_commutation_follows_each_drives_sector_with_the_rear_shifted() -> None:
    plant = Plant()
    controller = Controller()
    for x in np.linspace(0.0, 0.06, 13):
        plant.state[0] = x
        out = plant.step(PlantInputs(), 1e-6)
        c = controller.step(ControllerInputs(sector=out.sector, x_meas=out["x_meas"],
                                             prop_on=False))
        np.testing.assert_array_equal(c.comm, out.sector)  # at standstill: no lead
        assert (c.comm[2] - c.comm[0]) % 6 == 3  # rear drives 180 deg electrical


def test_commutation_leads_at_speed() -> None:
    p = ControllerParameters()
    prop = PropulsionControl(p)
    prop.x_hat = np.array([0.0, 10.0])  # 10 m/s: 1 cm per ms
    _, comm = prop.step(5.0, np.array([0, 0, 3, 3]), True)
    lead = round(10.0 * (p.Ts / 2 + p.drive_time_constant) / 0.01)
    assert lead == 1
    np.testing.assert_array_equal(comm, [1, 1, 4, 4])


def test_wrong_commutation_would_cost_the_thrust() -> None:
    """Closed-form check through the plant: comm = sector gives thrust, comm + 3 brakes."""
    plant = Plant()
    plant.reset()
    good = plant.step(PlantInputs(u_prop=np.ones(4), comm=np.array([0, 0, 3, 3])), 2e-3)
    plant.reset()
    bad = plant.step(PlantInputs(u_prop=np.ones(4), comm=np.array([3, 3, 0, 0])), 2e-3)
    assert good["F_prop"] > 15.0 and bad["F_prop"] < -15.0
