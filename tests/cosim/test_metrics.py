"""The metric library against closed forms and hand-made results."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cosim import metrics
from cosim.metrics import METRICS, MetricError, check_options


class Fake:
    def __init__(self, **columns: np.ndarray) -> None:
        self.columns = columns

    def column(self, name: str) -> np.ndarray:
        return self.columns[name]


def second_order(zeta: float, omega: float, t: np.ndarray) -> np.ndarray:
    """Unit step response of omega^2 / (s^2 + 2 zeta omega s + omega^2)."""
    wd = omega * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta * omega / wd * np.sin(wd * t))


def test_step_metrics_of_a_second_order_response() -> None:
    zeta, omega = 0.5, 24.0
    t = np.arange(0.0, 2.0, 1e-5)
    z = np.where(t < 0.2, 0.0, 1e-3 * second_order(zeta, omega, np.maximum(t - 0.2, 0)))
    r = Fake(time=t, **{"plant.z": z})
    peak = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))  # 16.3 %
    assert metrics.step_overshoot(r, variable="plant.z", start=0.2, target=1e-3) == \
        pytest.approx(peak, abs=1e-6)
    wd = omega * math.sqrt(1 - zeta**2)
    # first reach of the target: cos(wd t) + zeta omega / wd sin(wd t) = 0
    reach = (math.pi - math.atan(wd / (zeta * omega))) / wd
    assert metrics.time_to_reach(r, variable="plant.z", start=0.2, target=1e-3) == \
        pytest.approx(reach, abs=2e-5)
    # the envelope enters 2 % at about 4 / (zeta omega); the response settles no later
    settle = metrics.settling_time(r, variable="plant.z", start=0.2, target=1e-3,
                                   tolerance=2e-5)
    envelope = -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * omega)
    assert reach < settle <= envelope
    assert abs(z[np.searchsorted(t, 0.2 + settle):] - 1e-3).max() <= 2e-5
    before = z[np.searchsorted(t, 0.2 + settle) - 1]
    assert abs(before - 1e-3) > 2e-5


def test_settling_is_infinite_when_the_end_is_outside() -> None:
    t = np.linspace(0, 1, 11)
    assert metrics.settling(t, t, 0.0, 0.5, 0.1) == math.inf
    assert metrics.settling(t, np.full(11, 0.5), 0.0, 0.5, 0.1) == 0.0


def test_window_metrics_and_gaps() -> None:
    t = np.linspace(0.0, 1.0, 11)
    gaps = {f"plant.d[{i}]": 3e-3 + 1e-4 * i * np.sin(t * 7) for i in range(1, 5)}
    currents = {f"plant.i_meas[{i}]": (-1.0) ** i * i * t for i in range(1, 5)}
    r = Fake(time=t, **gaps, **currents, **{"plant.contact": (t > 0.75).astype(float),
                                            "plant.P_lev": 30 + t})
    expected = min(g.min() for g in gaps.values())
    assert metrics.min_gap(r) == expected
    assert metrics.contact_samples(r) == 3.0 and metrics.contact_samples(r, stop=0.7) == 0.0
    assert metrics.levitation_power_mean(r, start=0.2, stop=0.4) == pytest.approx(30.3)
    assert metrics.levitation_power_peak(r) == 31.0
    assert metrics.peak_coil_current(r) == 4.0
    assert metrics.coil_current_mean(r) == pytest.approx(4 * 0.5)
    with pytest.raises(MetricError, match=r"no samples of plant.P_lev in 2.0 s <= t <= 3.0 s"):
        metrics.mean(r, variable="plant.P_lev", start=2.0, stop=3.0)
    with pytest.raises(MetricError, match="the run did not record plant.P_cu_prop"):
        metrics.drive_copper_loss(r)


def test_every_metric_has_a_unit_and_a_direction() -> None:
    for name, metric in METRICS.items():
        assert metric.worse in ("higher", "lower"), name
        assert metric.function.__doc__, name
    assert check_options("min_gap", {"start": 0.1}) is METRICS["min_gap"]
    with pytest.raises(MetricError, match="unknown metric 'x'"):
        check_options("x", {})


def _gap_columns(gaps: np.ndarray) -> dict[str, np.ndarray]:
    return {g: gaps[:, i] for i, g in enumerate(metrics.GAPS)}


def test_gap_change_and_when_the_gaps_settle() -> None:
    t = np.linspace(0.0, 1.0, 101)
    # each gap approaches 3 mm as 3 mm + e^(-10 (t - 0.1)) 0.1 mm after 0.1 s, one 0.2 mm off
    approach = 3e-3 + 1e-4 * np.exp(-10.0 * np.maximum(t - 0.1, 0.0))
    gaps = np.stack([approach, approach, approach, approach + 2e-4 * (1 - t)], axis=1)
    r = Fake(time=t, **_gap_columns(gaps))
    assert metrics.gap_change(r) == pytest.approx(
        (3 * abs(approach[-1] - approach[0]) + abs(gaps[-1, 3] - gaps[0, 3])) / 4)
    # the first three are within 0.05 mm from 0.17 s on, the fourth (its decay plus
    # 0.2 (1 - t) mm) from about 0.76 s on; sampled every 10 ms
    settled = metrics.gaps_settled_after(r, start=0.1, target=3e-3, tolerance=5e-5)
    expected = next(tk for tk in t if np.all(np.abs(gaps[t >= tk] - 3e-3) < 5e-5)) - 0.1
    assert settled == pytest.approx(expected) and 0.6 < settled < 0.75
    assert metrics.gaps_settled_after(r, start=0.1, target=3e-3, tolerance=1e-9) == math.inf
    assert metrics.gaps_settled_after(r, start=0.1, target=3e-3, tolerance=1.0) == 0.0


def test_moving_means_and_peaks_leave_out_the_standstill() -> None:
    v = np.array([0.0, 0.0, 1.0, 2.0, 1.0, 0.01])
    p = np.array([30.0, 30.0, 40.0, 100.0, 50.0, 30.0])
    r = Fake(**{"plant.v_x": v, "plant.P_lev": p})
    assert metrics.moving_mean(r, variable="plant.P_lev") == pytest.approx(190.0 / 3)
    assert metrics.moving_peak(r, variable="plant.P_lev") == 100.0


def test_joint_peak_ratio_compares_near_joints_with_elsewhere() -> None:
    x = np.linspace(0.0, 2.0, 2001)  # 1 mm per sample, moving at 1 m/s
    # z peaks 0.3 mm where the front sensor (x + 0.6) passes the joints at 0.25 + k 0.5 m
    # and 0.1 mm at x = 0.5 m, where no sensor is near a joint
    phase = np.mod(x + 0.6 - 0.25, 0.5)
    near_front = np.minimum(phase, 0.5 - phase) < 0.005
    z = np.where(near_front, 3e-4, 0.0) + np.where(np.abs(x - 0.5) < 1e-4, 1e-4, 0.0)
    r = Fake(**{"plant.x": x, "plant.v_x": np.ones_like(x), "plant.z": z})
    ratio = metrics.joint_peak_ratio(r, variable="plant.z", first_joint=0.25, joint_pitch=0.5,
                                     sensors=(0.6,))
    assert ratio == pytest.approx(3.0)


def test_corner_offset_peak_weighs_each_dof_by_its_lever() -> None:
    t = np.linspace(0.0, 1.0, 11)
    columns = {"time": t, "plant.z": np.full(11, 1e-6), "plant.alpha": np.full(11, 2e-6),
               "plant.beta": np.full(11, -4e-6), "plant.delta": np.full(11, 1e-6)}
    columns["plant.beta"][0] = -1.0  # outside the window
    r = Fake(**columns)
    # levers: alpha a/2 = 0.8 m, beta l/2 = 0.6 m, delta a/4 = 0.4 m
    assert metrics.corner_offset_peak(r, start=0.05, stop=1.0, lateral=1.6,
                                      longitudinal=1.2) == pytest.approx(2.4e-6)
