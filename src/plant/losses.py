"""Power consumption and losses (paper VI.B).

Iron losses follow the classical eddy-current law P_fe = P_ref (v / v_ref)^2:
the flux density is fixed by the operating point and the loss per cycle grows
with the frequency v / electrical_period, so the loss grows with v^2 and the
drag F = P_fe / v = (P_ref / v_ref^2) v is viscous. At 10 m/s this gives the
paper's 200 W (magnets) + 300 W (drives) and 50 N (eq. 24). (Skin effect in
solid iron would flatten the law towards v^1.5 at high speed; the paper gives
only the 10 m/s point.)
"""
from __future__ import annotations

import numpy as np

from .parameters import PlantParameters

LOSS_NAMES = ("P_cu_lev", "P_electronics", "P_fe_lev", "P_cu_prop", "P_fe_prop",
              "P_periphery")


def iron_drag_coefficient(reference_loss: float, reference_speed: float) -> float:
    """Viscous coefficient c of the iron-loss drag F = P_fe(v)/v = c v, N s/m."""
    return reference_loss / reference_speed ** 2


def iron_drag(p: PlantParameters, speed: float) -> float:
    """Total iron-loss drag of magnets and drives, N, positive against forward motion."""
    reference = p.iron_loss_magnets_ref + p.iron_loss_drives_ref
    return iron_drag_coefficient(reference, p.iron_loss_ref_speed) * speed


def power_breakdown(p: PlantParameters, coil_current: np.ndarray, drive_current: np.ndarray,
                    speed: float) -> tuple[float, ...]:
    """Losses in the order of LOSS_NAMES, W.

    Drive copper counts two conducting phases per drive (six-step commutation).
    """
    v2 = speed * speed / p.iron_loss_ref_speed ** 2
    return (p.coil_resistance * float(coil_current @ coil_current), p.electronics_power,
            p.iron_loss_magnets_ref * v2,
            2.0 * p.drive_phase_resistance * float(drive_current @ drive_current),
            p.iron_loss_drives_ref * v2, p.periphery_power)
