"""Mechanical limits: an uncontrolled vehicle ends on the rail or on the skids."""
import numpy as np
import pytest

from plant import Plant, PlantInputs, PlantParameters
from plant.limits import contact_force

P = PlantParameters()


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
@pytest.mark.parametrize("u", [0.0, 2.0, -2.0])
def test_without_control_the_vehicle_ends_on_rail_or_skids(model: str, u: float) -> None:
    plant = Plant(P.replace(magnet_model=model))
    plant.reset()
    inputs = PlantInputs(u_lev=np.full(4, u))
    lowest = np.inf
    for _ in range(400):
        out = plant.step(inputs, 1e-3)
        gaps = np.array([out[f"d[{i}]"] for i in range(1, 5)])
        lowest = min(lowest, gaps.min(), min(out[f"d_meas[{i}]"] for i in range(1, 5)))
        raw = P.nominal_gap + plant.kin.gap @ plant.state[:7]
        assert raw.min() > -0.3e-3  # pad deflection stays small
    assert lowest >= 0.0
    assert out.contact
    on_limit = (gaps <= 1e-12) | (gaps >= P.skid_gap - 1e-12)
    assert on_limit.sum() >= 2  # at least two corners rest on rail or skids
    assert np.all(np.isfinite(plant.state))


def test_vehicle_can_start_resting_on_the_skids() -> None:
    plant = Plant(P)
    out = plant.reset("skids")
    assert out.contact
    np.testing.assert_allclose([out[f"d[{i}]"] for i in range(1, 5)], P.skid_gap)
    for _ in range(200):  # it stays there without current
        out = plant.step(PlantInputs(), 1e-3)
    assert out.contact
    np.testing.assert_allclose(plant.state[7:14], 0.0, atol=1e-6)


def test_strong_current_lifts_the_vehicle_off_the_skids_onto_the_rail() -> None:
    plant = Plant(P.replace(magnet_model="nonlinear"))
    plant.reset("skids")
    for _ in range(300):
        out = plant.step(PlantInputs(u_lev=np.full(4, 8.0)), 1e-3)
    np.testing.assert_allclose([out[f"d[{i}]"] for i in range(1, 5)], 0.0)
    assert out.contact


def test_contacts_only_push() -> None:
    gap = np.array([-1e-5, 1e-3, P.skid_gap + 1e-5, -1e-5])
    rate = np.array([0.0, 0.0, 0.0, 10.0])  # corner 4 leaves the rail fast: no pull
    force = contact_force(P, gap, rate, 1e4)
    assert force[0] == pytest.approx(P.contact_stiffness * 1e-5)
    assert force[1] == 0.0
    assert force[2] == pytest.approx(-P.contact_stiffness * 1e-5)
    assert force[3] == 0.0


def test_a_saturated_pull_presses_the_pads_0_55_mm() -> None:
    """The README's figure: all four converters saturated toward the rail (+1e6 V clipped
    to 10 V), nonlinear magnets: the vehicle hits the rail with the energy the pull
    gave it over the 3 mm gap and the pads yield 0.55 mm at the deepest, more than twice
    the static 0.16 mm of the saturated pull at zero gap (7.9 kN on 5e7 N/m). Fine steps:
    the deepest point lasts well under a millisecond."""
    plant = Plant(P.replace(magnet_model="nonlinear"))
    plant.reset()
    deepest = 0.0
    for _ in range(3000):
        plant.step(PlantInputs(u_lev=np.full(4, 1e6)), 1e-4)
        deepest = max(deepest, -(P.nominal_gap + plant.kin.gap @ plant.state[:7]).min())
    assert deepest == pytest.approx(0.55e-3, abs=0.02e-3)


@pytest.mark.parametrize("speed", [0.5, 1.0])
def test_a_level_impact_rebounds_at_0_59(speed: float) -> None:
    """The README's figures: the pads' damping ratio 0.3 holds for the lightest corner mode
    (restitution exp(-pi 0.3 / sqrt(1 - 0.09)) = 0.37 there); the whole vehicle meeting
    the rail level is a heavier mode, so the same dampers give it less damping: it rebounds
    at 0.59 of its speed."""
    plant = Plant(P)
    plant.reset()
    plant.state[9] = -speed  # the heave rate z' toward the rail (z opens the gaps)
    rates, gaps = [], []
    for _ in range(600):
        plant.step(PlantInputs(), 2e-5)
        rates.append(plant.state[9])
        gaps.append((P.nominal_gap + plant.kin.gap @ plant.state[:7]).mean())
    touching = np.flatnonzero(np.array(gaps) < 0)
    before, after = rates[touching[0] - 1], rates[touching[-1] + 1]
    assert -after / before == pytest.approx(0.59, abs=0.02)
    zeta = P.contact_damping_ratio
    assert np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2)) == pytest.approx(0.37, abs=0.005)
