"""Design: the poles land where the design says; sampled loops stay stable; textbook anchor."""
import numpy as np
import pytest

from controller import ControllerParameters, DesignError
from controller.design import (MEASURED, augmented, augmented_sampled, closed_loop_sampled,
                               design, dominant_pair, fine_adjust, targets)


@pytest.fixture(scope="module")
def default_design():
    return design(ControllerParameters())


def test_magnetic_ball_textbook_gains() -> None:
    """Classic magnetic-ball example: poles -10+-10j, -50 give K = [-280.714, -7.786, -0.3]."""
    import control
    a = np.array([[0.0, 1.0, 0.0], [980.0, 0.0, -2.8], [0.0, 0.0, -100.0]])
    b = np.array([[0.0], [0.0], [100.0]])
    gain = control.place(a, b, [-10 + 10j, -10 - 10j, -50])
    np.testing.assert_allclose(gain, [[-280.714, -7.786, -0.3]], atol=1e-3)
    # our fine adjustment reaches the same: keep -50, replace the slow pair
    poles = fine_adjust(np.array([-50.0, -3 + 1j, -3 - 1j]), dominant_pair(np.sqrt(200), 0.5 ** 0.5),
                        "ball")
    np.testing.assert_allclose(control.place(a, b, poles), [[-280.714, -7.786, -0.3]], atol=1e-3)


def test_continuous_poles_are_the_adjusted_riccati_poles(default_design) -> None:
    p = ControllerParameters()
    for mode in ("gap", "zero_power"):
        for d, (wanted, _) in zip(getattr(default_design, mode), targets(p, mode)):
            a, b = augmented(d.model, mode)
            poles = np.linalg.eigvals(a - b @ d.gain)
            np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(d.poles),
                                       rtol=1e-6)
            # the slowest are the specified ones, the others Riccati's
            n = len(wanted)
            np.testing.assert_allclose(np.sort_complex(d.poles[:n]), np.sort_complex(wanted),
                                       rtol=1e-9)
            lqr_fast = d.lqr_poles[np.argsort(np.abs(d.lqr_poles))[n:]]
            np.testing.assert_allclose(np.sort_complex(d.poles[n:]), np.sort_complex(lqr_fast),
                                       rtol=1e-9)
            assert np.all(poles.real < -4.0)  # margin: slowest decays within 0.25 s


def test_torsion_control_keeps_the_frame_stiffness(default_design) -> None:
    """The slow torsion loop must not cancel the frame's stiffness: the static stiffness
    with the integrator frozen stays most of the open-loop one (robust to loads)."""
    p = ControllerParameters()
    d = default_design.gap[3]
    a, b = d.model.a, d.model.b
    closed = a - b @ d.gain[:, :3]  # position, rate, MMF feedback; integral frozen
    dc = -np.linalg.solve(closed, np.array([0.0, 1.0 / d.model.inertia, 0.0]))[0]
    open_loop = -np.linalg.solve(a, np.array([0.0, 1.0 / d.model.inertia, 0.0]))[0]
    assert 0 < dc < 2.0 * open_loop  # a soft spot (negative or 1/dc large) would be unstable
    assert p.torsion_time_constant * 3.9 == pytest.approx(0.5, abs=0.02)


@pytest.mark.parametrize("ts", [1e-4, 5e-4, 1e-3])
@pytest.mark.parametrize("delay", [0, 1])
def test_sampled_loops_are_stable_with_estimator(ts: float, delay: int) -> None:
    p = ControllerParameters(Ts=ts, delay_steps=delay)
    d_all = design(p)
    for d in d_all.gap + d_all.zero_power:
        a, b = augmented_sampled(d.ad, d.bd, d.mode, ts, delay)
        poles = np.linalg.eigvals(a - b @ d.gain_sampled)
        np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(d.poles_sampled),
                                   atol=1e-7)
        # the dominant pair is the continuous one mapped by z = exp(s Ts)
        slow = d.poles_sampled[:2]
        s = np.log(slow.astype(complex)) / ts
        assert np.all(s.real < -4.0)
        # whole sampled loop: DOF plant + Kalman filter + law: separation holds
        rho = np.abs(np.linalg.eigvals(closed_loop_sampled(d, p))).max()
        assert rho < np.exp(-4.0 * ts)
        estimator = np.sort(np.abs(np.linalg.eigvals(
            (np.eye(4) - d.estimator_gain @ MEASURED) @ d.estimator_a)))
        assert estimator[-1] < 1.0  # the disturbance-force estimate
        assert estimator[-2] < np.exp(-150 * ts)  # the rest faster than the law


def test_weights_that_split_a_complex_pair_are_refused() -> None:
    with pytest.raises(DesignError, match="do not split into 2 slow and 2 fast"):
        fine_adjust(np.array([-1.0, -50 + 10j, -50 - 10j, -900.0]), dominant_pair(10, 0.5), "x")
