"""The feed against its physics: the 2 m move comes to rest in the cogging well, and the
10 m/s hold is steady with the copper loss of ideal six-step at any sampling time."""
from __future__ import annotations

import numpy as np
import pytest

from controller import ControllerParameters
from cosim import metrics
from cosim.master import simulate
from cosim.scenario import load_scenario
from cosim.system import PRODUCT_SYSTEM, load_system
from verification.twin import run
from plant import PlantParameters
from plant.losses import iron_drag
from tests.cosim.conftest import ideal_drive_copper

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

RECORD = ["plant.x", "plant.v_x", "plant.P_cu_prop", "controller.x_target"]


class Prefix:
    """The first ``stop`` seconds of a run: what a run stopped there records (the master
    is fixed-step and deterministic)."""

    def __init__(self, result: metrics.Columns, stop: float) -> None:
        self.result, self.keep = result, result.column("time") <= stop + 1e-9

    def column(self, name: str) -> np.ndarray:
        return self.result.column(name)[self.keep]


@pytest.mark.parametrize("scenario", ["feed-2m", "feed-2m-nonlinear"])
def test_the_2m_move_comes_to_rest_in_the_well(scenario: str) -> None:
    """The drives hand over to the cogging well only where the swing it is left with is
    below the controller's rest tolerance (0.5 mm): after switch-off the vehicle stays
    within 1 mm of the rest position (the well is 1 % damped: a swing would last), and the
    final-position metric, a mean over the last second, is the same at 8 s and 16 s."""
    result = simulate(load_system(PRODUCT_SYSTEM), load_scenario(scenario), stop_time=16.0,
                      record=RECORD)
    time, x = result.column("time"), result.column("plant.x")
    target = result.column("controller.x_target")[-1]
    assert target == pytest.approx(1.98)
    driven = np.flatnonzero(result.column("plant.P_cu_prop") > 1e-9)
    switched_off = time[driven[-1]]
    assert switched_off < 7.0  # at rest within the scenario's 8 s
    resting = time > switched_off + 0.01
    assert np.abs(x[resting] - target).max() <= 1e-3
    at_8, at_16 = (metrics.final_position_error(Prefix(result, stop)) for stop in (8.0, 16.0))
    assert abs(at_8 - at_16) <= 1e-3 and abs(at_16) <= 1e-3


@pytest.fixture(scope="module")
def holds() -> dict[float, dict[str, np.ndarray]]:
    """The 10 m/s cruise at Ts = 0.5, 1 and 2 ms, the communication step following Ts."""
    out = {}
    for ts in (0.5e-3, 1e-3, 2e-3):
        params = ControllerParameters(Ts=ts, speed_limit=10.0, thrust_limit=150.0)
        out[ts] = run(16.0, lambda t: {"x_ref": min(t / 0.2, 1.0) * 300.0},
                      controller_params=params, step=ts)
    return out


def hold_window(series: dict[str, np.ndarray], name: str) -> np.ndarray:
    return series[name][(series["time"] >= 13.0) & (series["time"] <= 16.0)]


def test_the_speed_loop_holds_10_m_s_without_hunting(holds: dict) -> None:
    for ts, series in holds.items():
        speed = hold_window(series, "v_x")
        assert abs(speed.mean() - 10.0) < 1e-3, ts
        assert speed.std() < 1e-3, ts  # hunting on counts alone: 0.01-0.02 m/s


def test_drive_copper_at_10_m_s_is_ideal_six_step_at_any_sampling_time(holds: dict) -> None:
    """At constant speed the thrust is the drag (50 N); ideal six-step with equal currents
    in the four drives needs I = F / (3/pi k_peak N (2 + 2 s)) and loses 4 x 2 R I^2."""
    ideal = ideal_drive_copper(PlantParameters(), iron_drag(PlantParameters(), 10.0))
    assert ideal == pytest.approx(20.3, abs=0.1)  # the paper's 20 W (VI.B)
    copper = {ts: hold_window(series, "P_cu_prop").mean() for ts, series in holds.items()}
    assert max(copper.values()) / min(copper.values()) < 1.10
    for ts, loss in copper.items():
        assert loss == pytest.approx(ideal, rel=0.03), ts


def test_holding_thrust_is_the_drag(holds: dict) -> None:
    p = PlantParameters()

    class Columns:
        def __init__(self, series: dict) -> None:
            self.series = series

        def column(self, name: str) -> np.ndarray:
            return self.series["time" if name == "time" else name.split(".", 1)[1]]

    for ts, series in holds.items():
        thrust = metrics.holding_thrust(Columns(series), start=13.0, stop=16.0,
                                        mass=p.vehicle_mass)
        assert thrust == pytest.approx(iron_drag(p, 10.0), rel=0.01), ts


@pytest.mark.parametrize("payload", [20.0, 50.0])
def test_a_loaded_vehicle_comes_to_rest_too(payload: float) -> None:
    """The feed moves the payload as well: its mass comes from the levitation's estimate of
    the weight it carries (the z disturbance force), so the final approach and the speed
    loop hold with 20 and 50 kg on the platform as without."""
    series = run(12.0, lambda t: {"x_ref": min(t / 0.2, 1.0) * 2.0, "payload_mass": payload})
    time, x = series["time"], series["x"]
    driven = np.flatnonzero(series["P_cu_prop"] > 1e-9)
    assert time[driven[-1]] < 7.0
    assert np.abs(x[time > time[driven[-1]] + 0.01] - 1.98).max() <= 1e-3
