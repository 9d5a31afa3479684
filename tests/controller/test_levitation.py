"""Closed loop with the plant package (pure Python, no FMI): the paper's levitation bands."""
import numpy as np
import pytest

from controller import ControllerParameters
from cosim.metrics import first_reach, first_within, overshoot
from verification.twin import run
from plant import PlantParameters

NO_FEED = {"prop_on": False}


def gaps(r: dict) -> np.ndarray:
    return np.stack([r[f"d[{i}]"] for i in range(1, 5)], axis=1)


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_z_step_of_1_mm(model: str) -> None:
    """Paper VI.A: all gaps rise 1 mm in about 0.1 s with ~15 % overshoot."""
    r = run(0.8, lambda t: {**NO_FEED, "z_ref": 1e-3 if t >= 0.2 else 0.0},
            plant_params=PlantParameters(magnet_model=model))
    reach = first_reach(r["time"], r["z"], 0.2, 1e-3)
    peak = overshoot(r["time"], r["z"], 0.2, 0.0, 1e-3)
    assert 0.05 <= reach <= 0.15, reach
    assert 0.05 <= peak <= 0.25, peak
    np.testing.assert_allclose(gaps(r)[-1], 4e-3, atol=2e-5)  # every gap moved 1 mm
    assert not r["contact"].any()


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_delta_step_of_1_mrad(model: str) -> None:
    """Paper VI.A: the deliberately slow torsion loop, 0.4 mm per gap, about 0.5 s.

    The torsion loop is overdamped (one slow real pole), so it reaches its set point by
    entering the +-2 % band, not by crossing it."""
    r = run(1.6, lambda t: {**NO_FEED, "delta_ref": 1e-3 if t >= 0.2 else 0.0},
            plant_params=PlantParameters(magnet_model=model))
    reach = first_within(r["time"], r["delta"], 0.2, 1e-3, 0.02e-3)
    assert 0.3 <= reach <= 0.8, reach
    assert overshoot(r["time"], r["delta"], 0.2, 0.0, 1e-3) < 0.02
    final = gaps(r)[-1] - 3e-3
    np.testing.assert_allclose(final, [-0.4e-3, 0.4e-3, -0.4e-3, 0.4e-3], atol=1e-5)
    z_reach = first_reach(r["time"], r["z"], 0.2, 1e-3)
    assert z_reach == np.inf  # the other DOFs stay put


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_liftoff_from_the_skids(model: str) -> None:
    r = run(1.2, lambda t: NO_FEED, initial="skids",
            plant_params=PlantParameters(magnet_model=model))
    g = gaps(r)
    assert r["contact"][0]  # it really started on the skids
    lifted = r["time"] > 0.1
    assert g[lifted].min() > 2.0e-3  # never near the rail
    assert not r["contact"][r["time"] > 0.4].any()
    np.testing.assert_allclose(g[r["time"] >= 1.0], 3e-3, atol=3e-5)  # at 3 mm within 1 s


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_suitcase_dropped_off_centre(model: str) -> None:
    load = {"payload_mass": 20.0, "payload_x": 0.3, "payload_y": -0.4}
    r = run(3.0, lambda t: {**NO_FEED, **(load if t >= 0.5 else {})},
            plant_params=PlantParameters(magnet_model=model))
    assert not r["contact"].any()
    assert gaps(r).min() > 2.0e-3  # the drop sags one corner by ~0.65 mm
    late = r["time"] >= 2.5
    for dof, tol in (("z", 1e-5), ("alpha", 1e-5), ("beta", 1e-5), ("delta", 2e-5)):
        assert np.abs(r[dof][late]).max() < tol, dof
    currents = np.stack([r[f"i_meas[{i}]"] for i in range(1, 5)], axis=1)[late].mean(axis=0)
    assert currents.max() > 1.0  # the coils carry the extra 196 N


def test_zero_power_mode_brings_the_coil_currents_back_to_zero() -> None:
    """Paper VI.B: the gap adjusts so that the current stays near zero at any load."""
    load = {"payload_mass": 20.0, "payload_x": 0.3, "payload_y": -0.4}
    r = run(4.0, lambda t: {**NO_FEED, **(load if t >= 0.5 else {}), "zero_power": t >= 1.0})
    late = r["time"] >= 3.0
    currents = np.stack([r[f"i_meas[{i}]"] for i in range(1, 5)], axis=1)[late]
    assert np.abs(currents.mean(axis=0)).max() < 0.01  # A, from 2.4 A before the switch
    assert r["P_cu_lev"][late].mean() < 0.01  # W
    assert not r["contact"].any()
    assert 1.5e-3 < gaps(r)[late].min() < 3e-3  # the permanent magnets pull closer


def test_bumpless_start_from_the_operating_point() -> None:
    """Static coil currents (unbalanced mass) are taken over without a transient."""
    r = run(0.3, lambda t: NO_FEED, plant_params=PlantParameters(gap_noise_std=0.0))
    np.testing.assert_allclose(gaps(r), 3e-3, atol=1e-12)
    currents = np.stack([r[f"i_meas[{i}]"] for i in range(1, 5)], axis=1)
    assert np.abs(currents[0]).max() > 0.2  # A: there is a static load to take over
    assert np.ptp(currents, axis=0).max() < 1e-9


@pytest.mark.parametrize("ts, algorithm, delay", [  # (10 000 samples: `make test` only)
    pytest.param(1e-4, "gauss-seidel", 0, marks=pytest.mark.slow), (5e-4, "gauss-seidel", 0),
    (1e-3, "jacobi", 1)])
def test_z_step_holds_for_other_sample_times_and_masters(ts: float, algorithm: str,
                                                         delay: int) -> None:
    r = run(0.6, lambda t: {**NO_FEED, "z_ref": 1e-3 if t >= 0.2 else 0.0},
            controller_params=ControllerParameters(Ts=ts, delay_steps=delay),
            algorithm=algorithm)
    assert 0.05 <= first_reach(r["time"], r["z"], 0.2, 1e-3) <= 0.15
    assert 0.05 <= overshoot(r["time"], r["z"], 0.2, 0.0, 1e-3) <= 0.25
