"""Homopolar linear drives: thrust shape, six-step commutation and cogging (eq. 11).

The electrical angle of drive i is ``2 pi x_i / electrical_period`` plus
``rear_drive_shift`` for the rear drives 3 and 4 (IV.B). The light barriers of
each drive report the 60 deg sector of its own angle; sector k is centred on
the angle k * 60 deg, so the rest positions of the cogging (angle 0) lie in the
middle of sector 0 and a sector changes every 1 cm.

Six-step commutation is done by the drive electronics on the light barriers
themselves: at every sector edge they switch to the phase pair whose thrust
peaks in the new sector, advanced by the drive's commutation input a (0..5
sectors). So ``k_theta,prop(x) = k_peak cos(psi - a * 60 deg)`` with psi the
angle within its sector (-30 .. +30 deg). With a = 0 the mean thrust is
sin(30 deg)/(pi/6) = 0.955 of the peak at any speed and sampling time, and
ripples with one sector (1 cm); an advance of one sector costs half the
thrust, three reverse it. The phase currents switch instantly (no phase
inductance is modelled; only the current amplitude lags, eq. 10's form), so no
advance is needed.
"""
from __future__ import annotations

import numpy as np

from .compiled import kernel
from .parameters import PlantParameters

SECTOR = np.pi / 3.0  # 60 deg electrical
REAR = np.array([0.0, 0.0, 1.0, 1.0])  # drives 3 and 4 are the rear drives
#: cos and sin of the commutation advance a * 60 deg, a = 0..5
PEAK_COS, PEAK_SIN = np.cos(SECTOR * np.arange(6.0)), np.sin(SECTOR * np.arange(6.0))


@kernel
def drive_thrust(angle: np.ndarray, theta_prop: np.ndarray, cos_c: np.ndarray,
                 sin_c: np.ndarray, k_peak: float, scales: np.ndarray, cog1: float,
                 cog2: float) -> np.ndarray:
    """Eq. 11 at electrical angles (rad; corners on the last axis), N per drive.

    k_theta,prop = k_peak cos(psi - a 60 deg), psi the angle within its sector and
    (cos_c, sin_c) of the commutation advance a 60 deg;
    F_cog = -(A1 sin(angle) + A2 sin(2 angle)), restoring towards angle 0; both times
    the drive's scale (1 front, the rear drive ratio rear).
    """
    sin, cos = np.sin(angle), np.cos(angle)
    within = angle - SECTOR * np.floor(angle / SECTOR + 0.5)
    shape = k_peak * (np.cos(within) * cos_c + np.sin(within) * sin_c)
    cogging = -sin * (cog1 + 2.0 * cog2 * cos)
    return scales * (shape * theta_prop + cogging)


@kernel
def sector(angle: np.ndarray) -> np.ndarray:
    """Light-barrier sector 0..5 of an electrical angle (sector k centred on k*60 deg)."""
    return np.floor(angle / SECTOR + 0.5).astype(np.int64) % 6


class DriveModel:
    """The four drives; arrays have the corners on the last axis."""

    def __init__(self, p: PlantParameters) -> None:
        self.wavenumber = 2.0 * np.pi / p.electrical_period  # rad/m
        self.offsets = REAR * p.rear_drive_shift  # electrical angle at x_i = 0, rad
        self.scales = 1.0 + REAR * (p.rear_drive_ratio - 1.0)  # thrust and cogging
        self.k_peak = p.thrust_constant
        self.cog1, self.cog2 = p.cogging_fundamental, p.cogging_second_harmonic

    def electrical_angle(self, x_drive: np.ndarray) -> np.ndarray:
        """Electrical angle of the drives at their x displacements (m), rad."""
        return self.wavenumber * x_drive + self.offsets

    @staticmethod
    def commutation(comm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """cos and sin of the commutation advances ``comm`` (sectors) times 60 deg."""
        index = np.asarray(comm, dtype=np.int64)
        return PEAK_COS[index], PEAK_SIN[index]

    def thrust(self, x_drive: np.ndarray, theta_prop: np.ndarray,
               commutation: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Eq. 11: F_prop,i = k_theta,prop(x_i) Theta_prop,i + F_cog(x_i), N per drive."""
        return self.thrust_at(self.electrical_angle(x_drive), theta_prop, commutation)

    def thrust_at(self, angle: np.ndarray, theta_prop: np.ndarray,
                  commutation: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """Thrust at electrical angles for the `commutation` of advance a, N per drive."""
        return drive_thrust(np.asarray(angle, dtype=float), np.asarray(theta_prop, dtype=float),
                            commutation[0], commutation[1], self.k_peak, self.scales,
                            self.cog1, self.cog2)
