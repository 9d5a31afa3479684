"""Losses at 10 m/s (paper VI.B) and the copper-loss formulas."""
import numpy as np
import pytest

from plant import Payload, Plant, PlantInputs, PlantParameters
from plant.losses import power_breakdown

P = PlantParameters()


def test_at_10_m_per_s_drag_is_50_N_and_iron_losses_500_W() -> None:
    plant = Plant(P)
    out = plant.reset(speed=10.0)
    assert out["F_drag"] == pytest.approx(50.0)  # eq. 24
    assert out["P_fe_lev"] == pytest.approx(200.0)
    assert out["P_fe_prop"] == pytest.approx(300.0)
    assert out["P_fe_lev"] + out["P_fe_prop"] == pytest.approx(out["F_drag"] * 10.0)
    # the dynamics feel the same drag: generalized x force with no thrust current
    force = plant.linear_part(Payload()).mass @ plant.rhs(0.0, plant.state, PlantInputs())[7:14]
    assert force[0] == pytest.approx(-50.0, rel=1e-9)


def test_iron_losses_follow_the_square_of_the_speed() -> None:
    at5 = power_breakdown(P, np.zeros(4), np.zeros(4), 5.0)
    at10 = power_breakdown(P, np.zeros(4), np.zeros(4), 10.0)
    assert at10[2] / at5[2] == pytest.approx(4.0)
    assert at10[4] / at5[4] == pytest.approx(4.0)


def test_copper_static_and_total() -> None:
    coil = np.array([1.0, 2.0, 0.0, -1.0])
    drive = np.array([2.0, 2.0, 2.0, 2.0])
    loss = power_breakdown(P, coil, drive, 0.0)
    assert loss[0] == pytest.approx(P.coil_resistance * 6.0)
    assert loss[1] == P.electronics_power == 30.0
    assert loss[3] == pytest.approx(2 * P.drive_phase_resistance * 16.0)
    assert loss[5] == P.periphery_power == 130.0
    plant = Plant(P)
    out = plant.reset()
    parts = ("P_cu_lev", "P_electronics", "P_fe_lev", "P_cu_prop", "P_fe_prop", "P_periphery")
    assert out["P_total"] == pytest.approx(sum(out[n] for n in parts))
    assert out["P_lev"] == pytest.approx(out["P_cu_lev"] + 30.0)
