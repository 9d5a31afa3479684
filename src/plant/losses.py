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

from .compiled import kernel
from .parameters import PlantParameters


def iron_drag_coefficient(reference_loss: float, reference_speed: float) -> float:
    """Viscous coefficient c of the iron-loss drag F = P_fe(v)/v = c v, N s/m."""
    return reference_loss / reference_speed ** 2


def iron_drag(p: PlantParameters, speed: float) -> float:
    """Total iron-loss drag of magnets and drives, N, positive against forward motion."""
    reference = p.iron_loss_magnets_ref + p.iron_loss_drives_ref
    return iron_drag_coefficient(reference, p.iron_loss_ref_speed) * speed


@kernel
def loss_powers(coil_current: np.ndarray, drive_current: np.ndarray, speed: float,
                coil_resistance: float, electronics_power: float, iron_loss_magnets_ref: float,
                drive_phase_resistance: float, iron_loss_drives_ref: float,
                periphery_power: float, iron_loss_ref_speed: float) -> np.ndarray:
    """Losses, W: levitation coil copper, electronics, magnet iron, drive copper, drive
    iron, periphery (`power_breakdown` with the numbers)."""
    v2 = speed * speed / (iron_loss_ref_speed * iron_loss_ref_speed)
    return np.array([coil_resistance * np.dot(coil_current, coil_current), electronics_power,
                     iron_loss_magnets_ref * v2,
                     2.0 * drive_phase_resistance * np.dot(drive_current, drive_current),
                     iron_loss_drives_ref * v2, periphery_power])


def loss_constants(p: PlantParameters) -> tuple[float, ...]:
    """The parameters `loss_powers` takes after the currents and the speed."""
    return (p.coil_resistance, p.electronics_power, p.iron_loss_magnets_ref,
            p.drive_phase_resistance, p.iron_loss_drives_ref, p.periphery_power,
            p.iron_loss_ref_speed)


def power_breakdown(p: PlantParameters, coil_current: np.ndarray, drive_current: np.ndarray,
                    speed: float) -> tuple[float, ...]:
    """Losses in the order of `loss_powers`, W.

    Drive copper counts two conducting phases per drive (six-step commutation).
    """
    return tuple(loss_powers(np.asarray(coil_current, dtype=float),
                             np.asarray(drive_current, dtype=float), float(speed),
                             *loss_constants(p)).tolist())
