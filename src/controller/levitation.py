"""The sampled levitation control law: eq. 17 in, DOF-wise PI-state, eq. 23 out.

Per sample Ts:

1. Measurement transform (eq. 17): q~ = J~_AB (d_meas - d0), Theta~ = J~_AB N i_meas.
2. Kalman filter per DOF (current-estimator form, gains from `design`): predict with
   the command the plant really got (saturated; one sample older on a Jacobi master),
   correct with (q, Theta). Rates come only from here; a disturbance-force state takes
   up the static loads, so the first sample starts the filter in balance.
3. References: after lev_on the internal references ramp from where the vehicle is
   (on its skids) to the user's references at `liftoff_rate`; afterwards they follow
   the user's references (a step stays a step).
4. PI-state law u_j = -K_x x_hat_j - K_i xi_j (- K_u u_prev), xi_j += Ts (r_j - q_j),
   or in zero-power mode xi_j += Ts (0 - Theta_j) (VI.B). Mode switches and the first
   sample are bumpless: xi is set so that the command continues.
5. Back-transform to the magnets (eq. 23), converter saturation; while a magnet
   saturates the integrators hold (conditional-integration anti-windup).
"""
from __future__ import annotations

import numpy as np

from .design import MEASURED, J_lev_AB, J_lev_BA, LevitationDesign, geometry_factors
from .parameters import ControllerParameters


class _Gains:
    """The four DOFs' gains of one mode, stacked for vectorized use."""

    def __init__(self, designs: tuple) -> None:
        k = np.array([d.gain_sampled[0] for d in designs])
        self.kx, self.ki = k[:, :3], k[:, 3]
        self.ku = k[:, 4] if k.shape[1] > 4 else np.zeros(4)


class LevitationControl:
    """State and control law of the four levitation DOFs (z, alpha, beta, delta)."""

    def __init__(self, p: ControllerParameters, design: LevitationDesign) -> None:
        self.p = p
        self.jab, self.jba = J_lev_AB(p), J_lev_BA(p)
        self.ad = np.array([d.estimator_a for d in design.gap])
        self.bd = np.array([d.estimator_b[:, 0] for d in design.gap])
        self.m = np.array([d.estimator_gain for d in design.gap])
        models = [d.model for d in design.gap]
        # static balance of eq. 22: m q'' = a10 m q + a12 m Theta + F_d = 0
        self._balance = np.array([[-mod.a[1, 0] * mod.inertia, -mod.a[1, 2] * mod.inertia]
                                  for mod in models])
        self.gains = {"gap": _Gains(design.gap), "zero_power": _Gains(design.zero_power)}
        corner = np.sqrt(geometry_factors(p) / 4.0)  # gap motion per unit DOF
        self.ramp_rates = p.liftoff_rate / corner
        self.reset()

    def reset(self) -> None:
        self.x_hat = np.zeros((4, 4))  # (q, q', Theta, F_d) per DOF
        self.xi = np.zeros(4)
        self.u_prev = np.zeros(4)  # last DOF command (the delay state)
        self.u_applied = np.zeros(4)  # what the plant holds during the coming sample
        self.reference = np.zeros(4)
        self.ramping = False
        self.mode = "gap"
        self.active = False
        self.started = False

    def measure(self, gaps: np.ndarray, currents: np.ndarray) -> np.ndarray:
        """(q~, Theta~) per DOF, 4x2 (eq. 17)."""
        q = self.jab @ (gaps - self.p.nominal_gap)
        theta = self.jab @ (currents * self.p.coil_turns)
        return np.stack([q, theta], axis=1)

    def estimate(self, y: np.ndarray | None) -> None:
        """Kalman prediction with the held command; correction when y is valid."""
        if self.started:
            self.x_hat = np.einsum("jab,jb->ja", self.ad, self.x_hat) + self.bd * self.u_applied[:, None]
        if y is not None:
            if not self.started:  # first sample: at rest where measured, loads balanced
                disturbance = np.einsum("jk,jk->j", self._balance, y)
                self.x_hat = np.stack([y[:, 0], np.zeros(4), y[:, 1], disturbance], axis=1)
            innovation = y - self.x_hat @ MEASURED.T
            self.x_hat = self.x_hat + np.einsum("jab,jb->ja", self.m, innovation)
        self.started = True

    def _bumpless(self, u_dof: np.ndarray) -> None:
        """Set xi so that the law gives u_dof now (start, lev_on, mode switch)."""
        g = self.gains[self.mode]
        self.xi = -(u_dof + np.einsum("ja,ja->j", g.kx, self.x_hat[:, :3]) + g.ku * self.u_prev) / g.ki

    def step(self, references: np.ndarray, lev_on: bool, zero_power: bool) -> np.ndarray:
        """Commands of the four magnets (V) for this sample; call `estimate` first."""
        p = self.p
        if not lev_on:
            self.active, self.ramping = False, False
            return self._hold(np.zeros(4))
        mode = "zero_power" if zero_power else "gap"
        if not self.active:  # lev_on rose (or first sample): ramp from here, no bump
            self.active, self.mode = True, mode
            self.reference = self.x_hat[:, 0].copy()
            self.ramping = True
            steady = self.x_hat[:, 2] / (p.coil_turns * p.converter_gain)
            self.u_prev = steady  # what the plant holds now
            self._bumpless(steady)
        elif mode != self.mode:
            self.mode = mode
            self._bumpless(self.u_prev)
        if self.ramping:
            step = self.ramp_rates * p.Ts
            self.reference = self.reference + np.clip(references - self.reference, -step, step)
            self.ramping = not np.allclose(self.reference, references, rtol=0, atol=1e-12)
        else:
            self.reference = references.copy()
        g = self.gains[self.mode]
        u_dof = -np.einsum("ja,ja->j", g.kx, self.x_hat[:, :3]) - g.ki * self.xi - g.ku * self.u_prev
        u_local = self.jba @ u_dof  # eq. 23
        limit = p.voltage_limit
        saturated = np.abs(u_local).max() > limit
        u_local = np.clip(u_local, -limit, limit)
        if not saturated:
            error = (self.reference - self.x_hat[:, 0] if self.mode == "gap"
                     else -self.x_hat[:, 2])
            self.xi = self.xi + p.Ts * error
        return self._hold(u_local)

    def land(self) -> np.ndarray:
        """Safe output after a persistent sensor fault: weaken all magnets."""
        self.active, self.ramping = False, False
        return self._hold(np.full(4, self.p.landing_voltage))

    def _hold(self, u_local: np.ndarray) -> np.ndarray:
        """Book-keep the command for the estimator and the delay state."""
        u_dof = self.jab @ u_local
        self.u_applied = self.u_prev if self.p.delay_steps else u_dof
        self.u_prev = u_dof
        return u_local

    @property
    def estimates(self) -> np.ndarray:
        """Estimated (z, alpha, beta, delta)."""
        return self.x_hat[:, 0].copy()
