"""Coupling of local and global quantities (paper III.C, eq. 12-17).

Global coordinates (eq. 1): q = (x y z alpha beta gamma delta). Origin at the
centre of the magnet rectangle in the magnet plane; x forward, y to the right,
z down, so z and every gap grow together. alpha, beta, gamma are the small
rotations about x, y, z; delta is the torsion of the frame, the roll of the
front half relative to the rear half (front rolls alpha + delta/2, rear
alpha - delta/2).

Corner index i = 1..4 (magnet, drive, gap sensor and light barriers of one head)::

            left (y < 0)        right (y > 0)
    front     1 ----------------- 2        x
              |                   |        ^
              |         O         |        |
              |                   |        +--> y
    rear      4 ----------------- 3

Local coordinates (eq. 14): (d1 d2 d3 d4 dx1 dx2 dy): the four gap deviations,
the x displacement of the left (dx1) and right (dx2) drive line and the lateral
displacement dy, all for small motions of the rigid bodies.
"""
from __future__ import annotations

import numpy as np

from .parameters import PlantParameters

#: (sign of x, sign of y) of corner i = 1..4: front-left, front-right, rear-right, rear-left
CORNER_SIGNS = np.array([[1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]])
#: torsion share of the body each corner belongs to: front half +1/2, rear half -1/2
CORNER_TORSION_SHARE = np.array([0.5, 0.5, -0.5, -0.5])
N_DOF = 7
LEVITATION_DOFS = (2, 3, 4, 6)  # z, alpha, beta, delta in q (eq. 16)


def skew(s: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(s) @ w == np.cross(s, w)``."""
    return np.array([[0.0, -s[2], s[1]], [s[2], 0.0, -s[0]], [-s[1], s[0], 0.0]])


def body_jacobian(torsion_share: float) -> np.ndarray:
    """6x7 map from q to (translation, rotation) of a body that rolls alpha + share*delta."""
    g = np.zeros((6, N_DOF))
    g[0, 0] = g[1, 1] = g[2, 2] = 1.0
    g[3, 3] = 1.0
    g[3, 6] = torsion_share
    g[4, 4] = 1.0
    g[5, 5] = 1.0
    return g


def point_jacobian(position: np.ndarray, torsion_share: float) -> np.ndarray:
    """3x7 map from q to the small displacement u = t + theta x s of a body point s."""
    s = np.asarray(position, dtype=float)
    return np.hstack([np.eye(3), -skew(s)]) @ body_jacobian(torsion_share)


def corner_positions(p: PlantParameters, height: float = 0.0) -> np.ndarray:
    """4x3 positions of the corners at a given height below the magnet plane, m."""
    pos = np.zeros((4, 3))
    pos[:, 0] = CORNER_SIGNS[:, 0] * p.magnet_spacing_longitudinal / 2.0
    pos[:, 1] = CORNER_SIGNS[:, 1] * p.magnet_spacing_lateral / 2.0
    pos[:, 2] = height
    return pos


def corner_jacobians(p: PlantParameters, height: float = 0.0) -> np.ndarray:
    """4x3x7 point Jacobians of the corners at a given height."""
    return np.stack([point_jacobian(s, share) for s, share
                     in zip(corner_positions(p, height), CORNER_TORSION_SHARE)])


def J_BA(p: PlantParameters) -> np.ndarray:
    """Local from global (7x7): (d1 d2 d3 d4 dx1 dx2 dy) = J_BA q (inverse of eq. 14)."""
    corners = corner_jacobians(p)  # in the magnet plane: gaps move with z, alpha, beta, delta
    dy = np.zeros(N_DOF)
    dy[1] = 1.0
    # corners 1 and 2 lie on the left and right drive line; their x moves with x and gamma
    return np.vstack([corners[:, 2, :], corners[0, 0], corners[1, 0], dy])


def J_AB(p: PlantParameters) -> np.ndarray:
    """Global from local (7x7), eq. 14: q = J_AB (d1 d2 d3 d4 dx1 dx2 dy)."""
    return np.linalg.inv(J_BA(p))


def force_to_global(p: PlantParameters, local_forces: np.ndarray) -> np.ndarray:
    """Generalized forces from local forces along the local coordinates, eq. 15 (J_BA^T)."""
    return J_BA(p).T @ np.asarray(local_forces, dtype=float)


def J_lev_BA(p: PlantParameters) -> np.ndarray:
    """4x4 levitation part of J_BA: (d1..d4) deviations from (z alpha beta delta)."""
    return J_BA(p)[:4][:, LEVITATION_DOFS]


def J_lev_AB(p: PlantParameters) -> np.ndarray:
    """4x4 levitation part of J_AB (eq. 17): (z alpha beta delta) from (d1..d4)."""
    return np.linalg.inv(J_lev_BA(p))
