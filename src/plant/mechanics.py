"""Two-body mechanics M q'' + P q' + Q q = f (paper III.A, eq. 2).

The front and rear half of the H-frame are rigid bodies joined by a torsion
spring/damper about x; together they have the seven DOFs of eq. 1 (see
`transforms`). Small motions: every body point moves by u = t + theta x s, so
M, P and Q are constant for a given payload, and every force enters through the
transposed Jacobian of the point it acts on (virtual work, eq. 15).

The payload is a point mass on the loading plate. The plate twists with the
frame, so a load at platform position x_p rolls with alpha + (x_p / l) delta:
with the front half at +l/2 and the rear half at -l/2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import PlantError
from .losses import iron_drag_coefficient
from .parameters import PlantParameters
from .transforms import N_DOF, body_jacobian, corner_jacobians, point_jacobian, skew


class PayloadError(PlantError):
    """A payload is not finite, negative or off the loading platform."""


@dataclass(frozen=True)
class Payload:
    """A load on the platform: mass (kg) at (x, y) (m) relative to the vehicle centre."""

    mass: float = 0.0
    x: float = 0.0
    y: float = 0.0

    def check(self, p: PlantParameters) -> None:
        """Raise `PayloadError` naming the offending quantity."""
        for name in ("mass", "x", "y"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise PayloadError(f"payload_{name} must be finite, got {value!r}")
        if self.mass < 0.0:
            raise PayloadError(f"payload_mass must be >= 0 kg, got {self.mass!r}")
        if self.mass == 0.0:
            return  # no load: its position does not matter
        half_l, half_b = p.magnet_spacing_longitudinal / 2, p.magnet_spacing_lateral / 2
        if abs(self.x) > half_l or abs(self.y) > half_b:
            raise PayloadError(
                f"payload position ({self.x!r}, {self.y!r}) m is off the platform "
                f"(|x| <= {half_l} m, |y| <= {half_b} m)")


def body_centres(p: PlantParameters) -> np.ndarray:
    """2x3 centres of gravity of the front and rear half, m (with the unbalance)."""
    offset = np.array([p.cog_offset_x, p.cog_offset_y, 0.0])
    return np.array([[p.body_cog_distance, 0.0, 0.0], [-p.body_cog_distance, 0.0, 0.0]]) + offset


def rigid_body_mass(mass: float, centre: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """6x6 mass matrix of a rigid body about the origin for (translation, rotation)."""
    c = skew(centre)
    return np.block([[mass * np.eye(3), -mass * c],
                     [mass * c, np.diag(inertia) - mass * c @ c]])


def payload_jacobian(p: PlantParameters, payload: Payload) -> np.ndarray:
    """3x7 point Jacobian of the payload on the twisting plate."""
    share = payload.x / p.magnet_spacing_longitudinal
    return point_jacobian(np.array([payload.x, payload.y, p.platform_height]), share)


def mass_matrix(p: PlantParameters, payload: Payload = Payload()) -> np.ndarray:
    """M of eq. 2 (7x7), kg and kg m^2."""
    inertia = np.array([p.body_inertia_roll, p.body_inertia_pitch, p.body_inertia_yaw])
    m = np.zeros((N_DOF, N_DOF))
    for centre, share in zip(body_centres(p), (0.5, -0.5)):
        g = body_jacobian(share)
        m += g.T @ rigid_body_mass(p.body_mass, centre, inertia) @ g
    jp = payload_jacobian(p, payload)
    return m + payload.mass * jp.T @ jp


def gravity_force(p: PlantParameters, payload: Payload = Payload()) -> np.ndarray:
    """Generalized gravity force (7), N and N m (z is down)."""
    f = np.zeros(N_DOF)
    down = np.array([0.0, 0.0, p.gravity])
    for centre, share in zip(body_centres(p), (0.5, -0.5)):
        f += point_jacobian(centre, share).T @ (p.body_mass * down)
    return f + payload_jacobian(p, payload).T @ (payload.mass * down)


@dataclass(frozen=True)
class Kinematics:
    """Rows of the point Jacobians the forces act through (each 4x7, corners 1..4)."""

    gap: np.ndarray  # vertical displacement of the magnets = gap deviation
    lateral: np.ndarray  # y displacement of the magnets (reluctance centring)
    magnet_x: np.ndarray  # x displacement of the magnets (iron-loss drag of the magnets)
    drive_x: np.ndarray  # x displacement of the drives (thrust, cogging, drive drag)

    @classmethod
    def of(cls, p: PlantParameters) -> "Kinematics":
        magnets = corner_jacobians(p)
        drives = corner_jacobians(p, p.drive_height)
        return cls(gap=magnets[:, 2], lateral=magnets[:, 1], magnet_x=magnets[:, 0],
                   drive_x=drives[:, 0])


def linear_matrices(p: PlantParameters, kin: Kinematics) -> tuple[np.ndarray, np.ndarray]:
    """P and Q of eq. 2 for the linear elements, 7x7.

    Torsion spring/damper; magnet eddy-current damping and reluctance centring in
    y (passive guidance, which also gives the uncontrolled yaw its stiffness);
    viscous iron-loss drag of magnets and drives (see `losses`). The magnet
    stiffness k_d is part of the magnet model, not of Q here.
    """
    c_mag = iron_drag_coefficient(p.iron_loss_magnets_ref, p.iron_loss_ref_speed) / 4.0
    c_drive = iron_drag_coefficient(p.iron_loss_drives_ref, p.iron_loss_ref_speed) / 4.0
    damping = (p.magnet_eddy_damping * kin.gap.T @ kin.gap
               + p.lateral_damping * kin.lateral.T @ kin.lateral
               + c_mag * kin.magnet_x.T @ kin.magnet_x
               + c_drive * kin.drive_x.T @ kin.drive_x)
    stiffness = p.lateral_stiffness * kin.lateral.T @ kin.lateral
    damping[6, 6] += p.torsion_damping
    stiffness[6, 6] += p.torsion_stiffness
    return damping, stiffness
