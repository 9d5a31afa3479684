"""Mechanical limits: rail contact (gap zero) and landing skids (largest gap).

Both are stiff one-sided spring-dampers at the corners (the glide pads of the
rail side, the skids below); they only push. The gap the model reports is never
negative: a negative raw gap is the deflection of the pad.
"""
from __future__ import annotations

import numpy as np

from .compiled import kernel
from .parameters import PlantParameters


def contact_damping(p: PlantParameters, corner_mass: float) -> float:
    """Damping of one contact, N s/m, for a damping ratio on the given corner mass."""
    return 2.0 * p.contact_damping_ratio * np.sqrt(p.contact_stiffness * corner_mass)


@kernel
def contact_forces(gap: np.ndarray, gap_rate: np.ndarray, stiffness: float, damping: float,
                   skid_gap: float) -> np.ndarray:
    """Net contact force on each corner along the gap-opening direction, N.

    Positive: the rail pushes the corner away (gap < 0); negative: the skid
    pushes it back up (gap > skid_gap).
    """
    rail = np.where(gap < 0.0, np.maximum(-stiffness * gap - damping * gap_rate, 0.0), 0.0)
    over = gap - skid_gap
    skid = np.where(over > 0.0, np.maximum(stiffness * over + damping * gap_rate, 0.0), 0.0)
    return rail - skid


def contact_force(p: PlantParameters, gap: np.ndarray, gap_rate: np.ndarray,
                  damping: float) -> np.ndarray:
    """`contact_forces` with the contact stiffness and skid gap of ``p``, N."""
    return contact_forces(np.asarray(gap, dtype=float), np.asarray(gap_rate, dtype=float),
                          p.contact_stiffness, damping, p.skid_gap)
