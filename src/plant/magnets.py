"""Hybrid levitation magnets and their current-controlled coils (paper III.B, eq. 3-10).

Force convention: ``F`` is the attraction of a magnet towards its rail (up, i.e.
closing the gap), per magnet, N. ``theta`` is the coil MMF in ampere-turns (A),
zero at the zero-power operating point where the permanent magnets alone carry
``magnet_force_nominal`` at ``nominal_gap``.
"""
from __future__ import annotations

import numpy as np

from .compiled import kernel
from .parameters import PlantParameters


@kernel
def reluctance_force(theta: np.ndarray, gap: np.ndarray, k_rel: float, pm_mmf: float,
                     d_pm: float) -> np.ndarray:
    """F = k (Theta_pm + Theta)^2 / (d + d_pm)^2, N; a gap below zero (pad deflection in
    rail contact) counts as zero: the magnet cannot come closer than touching."""
    mmf = pm_mmf + theta
    distance = np.maximum(gap, 0.0) + d_pm
    return k_rel * mmf * mmf / (distance * distance)


@kernel
def magnet_beyond_linear(theta: np.ndarray, deviation: np.ndarray, nonlinear: bool, f0: float,
                         k_theta: float, k_d: float, d0: float, k_rel: float, pm_mmf: float,
                         d_pm: float) -> tuple[np.ndarray, np.ndarray]:
    """(F of the selected model - F of eq. 5, F of eq. 5) at gap d0 + deviation, N."""
    linear = f0 + k_theta * theta + k_d * deviation
    if nonlinear:
        return reluctance_force(theta, d0 + deviation, k_rel, pm_mmf, d_pm) - linear, linear
    return np.maximum(-linear, 0.0), linear


class MagnetModel:
    """Force laws of one magnet type; the arrays may have any shape (e.g. nodes x corners)."""

    def __init__(self, p: PlantParameters) -> None:
        self.nonlinear = p.magnet_model == "nonlinear"
        self.f0, self.d0 = p.magnet_force_nominal, p.nominal_gap
        self.k_theta, self.k_d = p.k_theta, p.k_d
        self.pm_mmf, self.d_pm = p.pm_mmf, p.pm_equivalent_gap
        self.k_rel = p.reluctance_constant

    def linear(self, theta: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """Eq. 5: F = F0 + k_theta dTheta + k_d dd (valid near the operating point), N."""
        return self.f0 + self.k_theta * theta + self.k_d * (gap - self.d0)

    def reluctance(self, theta: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """F = k (Theta_pm + Theta)^2 / (d + d_pm)^2, N.

        ``k`` and ``Theta_pm`` follow from F0, k_theta and k_d at (0, d0), so its
        linearization there is eq. 5. A gap below zero (pad deflection in rail
        contact) counts as zero: the magnet cannot come closer than touching.
        """
        return reluctance_force(np.asarray(theta, dtype=float), np.asarray(gap, dtype=float),
                                self.k_rel, self.pm_mmf, self.d_pm)

    def force(self, theta: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """Force of the selected model; a magnet only attracts, so F >= 0, N."""
        if self.nonlinear:
            return self.reluctance(theta, gap)
        return np.maximum(self.linear(theta, gap), 0.0)

    def beyond_linear(self, theta: np.ndarray, deviation: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """(F of the selected model - F of eq. 5, F of eq. 5) at gap d0 + deviation, N.

        The first is what the plant's nonlinear force adds to its linear part: the
        reluctance law's deviation, or in the linear model the clipping at zero force.
        """
        return magnet_beyond_linear(np.asarray(theta, dtype=float),
                                    np.asarray(deviation, dtype=float), self.nonlinear, self.f0,
                                    self.k_theta, self.k_d, self.d0, self.k_rel, self.pm_mmf,
                                    self.d_pm)

    def mmf_for_force(self, force: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """Coil MMF at which the selected model gives ``force`` at ``gap``, A."""
        if self.nonlinear:
            return np.sqrt(force / self.k_rel) * (gap + self.d_pm) - self.pm_mmf
        return (force - self.f0 - self.k_d * (gap - self.d0)) / self.k_theta
