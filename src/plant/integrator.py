"""Exponential quadrature for x' = A x + B u + E n(x) with u held over the step.

The linear part is integrated exactly (matrix exponential, ZOH input); the
nonlinear generalized force n(x) enters through the variation-of-constants
integral, which is evaluated with the quadratic interpolant of n at the three
Gauss-Legendre nodes and exact integrals of e^{A(h-s)} E s^m (one augmented
matrix exponential, Van Loan). The node states come from an exponential-Euler
predictor with n at the step start, which makes the scheme second order in the
state dependence of n; in time, n is integrated to fifth order. For the plant,
n is smooth within a step (thrust, cogging and commutation ripple with comm
held, the deviation of the nonlinear magnet law from eq. 5) and depends weakly
on the state, so the linear part's exactness carries over to the whole model.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from . import store
from .compiled import kernel

GAUSS_NODES = 0.5 + np.array([-np.sqrt(15.0) / 10.0, 0.0, np.sqrt(15.0) / 10.0])
GAUSS_WEIGHTS = np.array([5.0, 8.0, 5.0]) / 18.0  # on [0, 1]


@kernel
def node_states(predictor: np.ndarray, x: np.ndarray, u: np.ndarray, n0: np.ndarray
                ) -> np.ndarray:
    """The predicted states (3, n) at the Gauss nodes, from x, u and the force n0 at x."""
    return (predictor @ np.concatenate((x, u, n0))).reshape(3, x.shape[0])


@kernel
def corrected(corrector: np.ndarray, x: np.ndarray, u: np.ndarray, node_forces: np.ndarray
              ) -> np.ndarray:
    """x after the step, from x, u and the forces (3, k) at the Gauss nodes."""
    return corrector @ np.concatenate((x, u, node_forces.ravel()))


def _expm_balanced(z: np.ndarray) -> np.ndarray:
    """expm of a badly scaled matrix (states in m, rad and ampere-turns) via balancing."""
    from scipy.linalg import expm, matrix_balance  # 0.17 s of imports: where none are kept

    zb, t = matrix_balance(z, permute=False, separate=True)
    scale = t[0]
    return expm(zb) * scale[:, None] / scale[None, :]


def _matrices(a: np.ndarray, b: np.ndarray, e: np.ndarray, h: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """The predictor (3n, n + m + k) and the corrector (n, n + m + 3k) of the scheme for
    a step of ``h`` (see `ExponentialQuadrature`)."""
    n, m = b.shape
    k = e.shape[1]
    # full step: x(h) = Phi x0 + Gamma_u u + sum_m I_m a_m with I_m = int e^{A(h-s)} E s^m/m! ds
    size = n + m + 3 * k
    z = np.zeros((size, size))
    z[:n, :n] = a
    z[:n, n:n + m] = b
    z[:n, n + m:n + m + k] = e
    z[n + m:n + m + k, n + m + k:n + m + 2 * k] = np.eye(k)
    z[n + m + k:n + m + 2 * k, n + m + 2 * k:] = np.eye(k)
    full = _expm_balanced(z * h)
    phi, gamma_u = full[:n, :n], full[:n, n:n + m]
    integrals = [full[:n, n + m + j * k:n + m + (j + 1) * k] for j in range(3)]
    # weights of the Lagrange basis of the Gauss nodes: l_j(s/h) = sum_m V^-1[m, j] (s/h)^m
    vinv = np.linalg.inv(np.vander(GAUSS_NODES, 3, increasing=True))
    factorial = np.array([1.0, 1.0, 2.0])
    weights = [sum(vinv[mm, j] * factorial[mm] / h ** mm * integrals[mm] for mm in range(3))
               for j in range(3)]
    corrector = np.hstack([phi, gamma_u] + weights)  # (n, n + m + 3k)
    # predictor to the nodes: exponential Euler with n(x0)
    rows = []
    small = np.zeros((n + m + k, n + m + k))
    small[:n, :n] = a
    small[:n, n:n + m] = b
    small[:n, n + m:] = e
    for c in GAUSS_NODES:
        rows.append(_expm_balanced(small * (c * h))[:n])
    return np.vstack(rows), corrector  # (3n, n + m + k), (n, n + m + 3k)


class ExponentialQuadrature:
    """One fixed step h of the scheme above for fixed A, B, E.

    Parameters
    ----------
    a : (n, n) array, 1/s
    b : (n, m) array, input matrix of the held inputs u
    e : (n, k) array, map of the nonlinear force n(x) into x'
    h : float, step, s
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, e: np.ndarray, h: float) -> None:
        n, m = b.shape
        k = e.shape[1]
        self.h = h
        self.n, self.m, self.k = n, m, k
        kept = store.get(b"stepper" + np.float64(h).tobytes() + store.digest_of(a, b, e),
                         {"predictor": (3 * n, n + m + k), "corrector": (n, n + m + 3 * k)},
                         lambda: dict(zip(("predictor", "corrector"), _matrices(a, b, e, h))))
        self.predictor, self.corrector = kept["predictor"], kept["corrector"]

    def step(self, x: np.ndarray, u: np.ndarray, force: Callable[[np.ndarray], np.ndarray],
             n0: np.ndarray | None = None) -> np.ndarray:
        """Advance x by h. ``force`` maps states (r, n) to nonlinear forces (r, k).

        ``n0``, the force at x, may be passed in when the caller already has it.
        """
        if n0 is None:
            n0 = force(x[None, :])[0]
        forces = force(node_states(self.predictor, x, u, n0))
        return corrected(self.corrector, x, u, np.ascontiguousarray(forces))
