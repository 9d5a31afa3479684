"""The step integrator against closed forms and against solve_ivp on the plant's rhs."""
import numpy as np
import pytest
from scipy.linalg import expm

from plant.integrator import ExponentialQuadrature
from verification.reference import closed_loop_errors


def test_linear_part_is_exact_and_the_quadrature_converges() -> None:
    """x' = A x + B u + E K x: the K x part goes through the quadrature."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((4, 4)) - 2 * np.eye(4)
    b = rng.standard_normal((4, 1))
    e = rng.standard_normal((4, 2))
    k = rng.standard_normal((2, 4))
    x0, u = rng.standard_normal(4), np.array([0.7])
    z = np.zeros((5, 5))
    z[:4, :4], z[:4, 4:] = a + e @ k, b

    def exact(t: float) -> np.ndarray:
        return (expm(z * t) @ np.append(x0, u))[:4]

    def run(h: float, force_gain: np.ndarray) -> np.ndarray:
        scheme = ExponentialQuadrature(a, b, e, h)
        x = x0.copy()
        for _ in range(int(round(1.0 / h))):
            x = scheme.step(x, u, lambda s: s @ force_gain.T)
        return x

    np.testing.assert_allclose(run(0.1, np.zeros((2, 4))), (expm(np.block(
        [[a, b], [np.zeros((1, 5))]])) @ np.append(x0, u))[:4], rtol=1e-12)
    errors = [np.abs(run(h, k) - exact(1.0)).max() for h in (0.1, 0.05, 0.025)]
    assert errors[0] < 1e-2
    assert errors[0] / errors[1] > 3.5 and errors[1] / errors[2] > 3.5  # at least 2nd order


@pytest.mark.parametrize("model, speed, h", [
    ("linear", 10.0, 1e-3), ("nonlinear", 10.0, 1e-3), ("nonlinear", 2.0, 1e-4),
    ("nonlinear", 0.0, 5e-4)])
def test_step_matches_solve_ivp(model: str, speed: float, h: float) -> None:
    gap_error, x_error = closed_loop_errors(model, speed, h)
    assert gap_error <= 1e-7
    assert x_error <= 1e-6
