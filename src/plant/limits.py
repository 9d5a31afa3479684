"""Mechanical limits: rail contact (gap zero) and landing skids (largest gap).

Both are stiff one-sided spring-dampers at the corners (the glide pads of the
rail side, the skids below); they only push. The gap the model reports is never
negative: a negative raw gap is the deflection of the pad.
"""
from __future__ import annotations

import numpy as np

from .parameters import PlantParameters


def contact_damping(p: PlantParameters, corner_mass: float) -> float:
    """Damping of one contact, N s/m, for a damping ratio on the given corner mass."""
    return 2.0 * p.contact_damping_ratio * np.sqrt(p.contact_stiffness * corner_mass)


def contact_force(p: PlantParameters, gap: np.ndarray, gap_rate: np.ndarray,
                  damping: float) -> np.ndarray:
    """Net contact force on each corner along the gap-opening direction, N.

    Positive: the rail pushes the corner away (gap < 0); negative: the skid
    pushes it back up (gap > skid_gap).
    """
    rail = np.maximum(-p.contact_stiffness * gap - damping * gap_rate, 0.0)
    rail = np.where(gap < 0.0, rail, 0.0)
    over = gap - p.skid_gap
    skid = np.maximum(p.contact_stiffness * over + damping * gap_rate, 0.0)
    skid = np.where(over > 0.0, skid, 0.0)
    return rail - skid

