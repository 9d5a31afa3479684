"""Propulsion: the 2 m feed move, 6 cm quantization, commutation, anti-windup."""
import math

import numpy as np
import pytest

from controller import ControllerParameters
from controller.propulsion import PropulsionControl, known_acceleration
from verification.twin import run
from plant import Plant, PlantInputs


def feed(x: float, v: float = 0.0) -> np.ndarray:
    """A feed estimate at x (m) moving at v (m/s), no disturbance, the nominal thrust
    gain and cogging scale."""
    return np.array([x, v, 0.0, 1.0, 1.0])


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


@pytest.mark.parametrize("speed, pushes", [(0.0, 1.0), (10.0, -1.0)])
def test_commutation_is_left_to_the_drive_electronics(speed: float, pushes: float) -> None:
    """The drives switch their phase pairs at the light-barrier edges: the controller
    sends no advance, at standstill (accelerating) or at 10 m/s (braking to 1 m/s)."""
    prop = PropulsionControl(ControllerParameters())
    prop.x_hat = feed(0.0, speed)
    u, comm = prop.step(5.0, True)
    np.testing.assert_array_equal(comm, [0, 0, 0, 0])
    assert (np.sign(u) == pushes).all()


def test_drives_stay_off_while_the_cogging_holds_the_vehicle() -> None:
    """Once off at the target, a swing across a count edge does not switch them on; a
    count beyond 1.5 from the target, or a new target, does."""
    prop = PropulsionControl(ControllerParameters())
    prop.x_hat = feed(0.0)
    u, _ = prop.step(0.0, True)
    assert prop.holding and not u.any()
    prop.x_hat = feed(-0.01, 0.02)  # one count off, moving: the swing in the well
    u, _ = prop.step(0.0, True)
    assert prop.holding and not u.any()
    prop.x_hat = feed(-0.02)  # two counts off: pushed out of the well
    u, _ = prop.step(0.0, True)
    assert not prop.holding and (u > 0).all()
    prop.x_hat = feed(0.0)
    prop.step(0.0, True)
    u, _ = prop.step(0.06, True)  # the next rest position
    assert not prop.holding and (u > 0).all()


def test_an_advance_of_three_sectors_brakes() -> None:
    """Closed-form check through the plant: advance 0 gives thrust, 3 reverses it."""
    plant = Plant()
    plant.reset()
    good = plant.step(PlantInputs(u_prop=np.ones(4), comm=np.zeros(4, dtype=np.int64)), 2e-3)
    plant.reset()
    bad = plant.step(PlantInputs(u_prop=np.ones(4), comm=np.full(4, 3)), 2e-3)
    assert good["F_prop"] > 15.0 and bad["F_prop"] < -15.0


def test_count_edges_pin_the_feed_estimate() -> None:
    """A vehicle at a constant 0.37 m/s, the model exact (no drag or cogging): from the
    counts and the ages of their newest edges alone the estimate finds the speed it did
    not know at the start, and the position to 10 um (the count alone: +-5 mm)."""
    p = ControllerParameters(drag_coefficient=0.0, cogging_fundamental=0.0,
                             cogging_second_harmonic=0.0)
    prop = PropulsionControl(p)
    res, speed, x0 = 0.01, 0.37, 0.0021
    last_edge = -math.inf
    for k in range(400):
        t = k * p.Ts
        x = x0 + speed * t
        count = res * math.floor(x / res + 0.5)
        boundary = count - res / 2
        if boundary > x0:
            last_edge = (boundary - x0) / speed
        prop.estimate(count, t - last_edge)
        assert abs(prop.x_hat[0] - count) <= res / 2 + 1e-3  # never far outside the count
    assert prop.x_hat[0] == pytest.approx(x, abs=1e-5)
    assert prop.x_hat[1] == pytest.approx(speed, abs=1e-4)


@pytest.mark.parametrize("error, speed, off", [(0.1e-3, 0.0, True), (0.0, 0.3e-3, True),
                                               (0.2e-3, 0.0, False), (0.0, 0.5e-3, False)])
def test_drives_go_off_where_the_well_would_be_left_swinging_less_than_the_tolerance(
        error: float, speed: float, off: bool) -> None:
    """Off when sqrt(e^2 + (v/omega)^2) < 0.15 mm, omega = 2.24 rad/s of the cogging well."""
    prop = PropulsionControl(ControllerParameters())
    assert prop.well_omega == pytest.approx(2.24, abs=0.01)
    prop.x_hat = feed(-error, speed)
    u, _ = prop.step(0.0, True)
    assert prop.holding == off and (not u.any()) == off


@pytest.mark.parametrize("gain", [0.95, 1.05])
def test_the_feed_filter_finds_a_thrust_constant_it_was_not_told(gain: float) -> None:
    """The vehicle pushed by 30 N forth, then back, on drives whose thrust constant is
    ``gain`` times the design model's: from the counts and their edge times the filter's
    thrust-gain state comes within 0.5 % of it (an additive disturbance could not, as
    the thrust changes sign), and the position stays within 1 mm."""
    p = ControllerParameters()
    prop = PropulsionControl(p)
    x = v = 0.0
    count, last_edge, dt = 0.0, -math.inf, 1e-4
    prop.estimate(0.0)
    for k in range(1, 2000):
        prop.thrust = 30.0 if k < 1000 else -30.0
        for j in range(round(p.Ts / dt)):
            v += dt * known_acceleration(x, v, prop.thrust, p.mass, prop.drives, gain, 1.0)
            x += dt * v
            if 0.01 * math.floor(x / 0.01 + 0.5) != count:
                count, last_edge = 0.01 * math.floor(x / 0.01 + 0.5), (k - 1) * p.Ts + (j + 1) * dt
        prop.estimate(count, k * p.Ts - last_edge)
    assert prop.x_hat[3] == pytest.approx(gain, abs=0.005)
    assert prop.x_hat[0] == pytest.approx(x, abs=1e-3)


def test_a_vehicle_the_well_holds_is_estimated_at_its_target() -> None:
    """Switched off in the target's count, the estimate is the target at rest, within
    the tolerance's swing; what the filter learnt of the plant (disturbance, thrust gain,
    cogging scale) stays as it was."""
    p = ControllerParameters()
    prop = PropulsionControl(p)
    prop.estimate(0.0)
    prop.x_hat = np.array([0.1e-3, 0.05e-3, 0.002, 1.04, 0.9])
    u, _ = prop.step(0.0, True)
    assert prop.holding and not u.any()
    np.testing.assert_array_equal(prop.x_hat, [0.0, 0.0, 0.002, 1.04, 0.9])
    assert prop.cov[0, 0] == pytest.approx(p.rest_tolerance ** 2)
    assert prop.cov[1, 1] == pytest.approx((p.rest_tolerance * prop.well_omega) ** 2)
    assert not prop.cov[:2, 2:].any()


def test_the_speed_reference_rises_within_the_thrust_limit() -> None:
    """From rest toward a far target the speed reference rises by at most
    speed_ramp_share x thrust_limit / mass per sample, so the speed loop does not
    saturate."""
    p = ControllerParameters()
    prop = PropulsionControl(p)
    prop.estimate(0.0)
    references = []
    for _ in range(5):
        prop.step(2.0, True)
        references.append(prop.ramp)
    rise = p.speed_ramp_share * p.thrust_limit / p.mass * p.Ts
    np.testing.assert_allclose(np.diff([0.0, *references]), rise)
