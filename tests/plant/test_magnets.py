"""Hybrid magnets (eq. 5 and the reluctance law) and the coils (eq. 10)."""
import numpy as np
import pytest

from plant import Plant, PlantInputs, PlantParameters
from plant.magnets import MagnetModel

P = PlantParameters()


def test_reluctance_law_linearizes_to_eq5_at_the_operating_point() -> None:
    magnets = MagnetModel(P)
    d0 = P.nominal_gap
    h_theta, h_d = 1e-2, 1e-9
    k_theta = (magnets.reluctance(h_theta, d0) - magnets.reluctance(-h_theta, d0)) / (2 * h_theta)
    k_d = (magnets.reluctance(0.0, d0 + h_d) - magnets.reluctance(0.0, d0 - h_d)) / (2 * h_d)
    assert k_theta == pytest.approx(P.k_theta, rel=1e-8)
    assert k_d == pytest.approx(P.k_d, rel=1e-6)
    assert magnets.reluctance(0.0, d0) == pytest.approx(P.magnet_force_nominal, rel=1e-12)


def test_models_agree_to_first_order() -> None:
    """|F_nl - F_lin| shrinks with the square of the distance from the operating point."""
    magnets = MagnetModel(P)
    errors = []
    for scale in (1e-1, 1e-2, 1e-3):
        theta, gap = 300.0 * scale, P.nominal_gap + 1e-3 * scale
        errors.append(abs(magnets.reluctance(theta, gap) - magnets.linear(theta, gap)))
    assert errors[1] / errors[0] == pytest.approx(1e-2, rel=0.15)
    assert errors[2] / errors[1] == pytest.approx(1e-2, rel=0.02)


def test_magnets_only_attract() -> None:
    magnets = MagnetModel(P)
    assert magnets.force(np.array(0.0), np.array(P.skid_gap)) == 0.0  # eq. 5 would be < 0
    assert magnets.linear(0.0, P.skid_gap) < 0.0


def test_mmf_for_force_inverts_both_models() -> None:
    for model in ("linear", "nonlinear"):
        magnets = MagnetModel(P.replace(magnet_model=model))
        theta = magnets.mmf_for_force(np.array(300.0), np.array(2.5e-3))
        assert magnets.force(theta, np.array(2.5e-3)) == pytest.approx(300.0, rel=1e-12)


def test_coil_step_response_has_time_constant_T_and_gain_NK() -> None:
    """Eq. 10: Theta(t) = N K u (1 - exp(-t/T)); the converter reports i = Theta / N."""
    params = P.replace(cog_offset_x=0.0, cog_offset_y=0.0)  # equilibrium at zero current
    plant = Plant(params)
    plant.reset()
    u = 0.1
    inputs = PlantInputs(u_lev=np.full(4, u))
    dt = params.coil_time_constant / 10
    current = []
    for _ in range(100):
        current.append(plant.step(inputs, dt)["i_meas[1]"])
    t = dt * np.arange(1, 101)
    expected = params.converter_gain * u * (1 - np.exp(-t / params.coil_time_constant))
    np.testing.assert_allclose(current, expected, rtol=1e-10)
    assert current[9] / (params.converter_gain * u) == pytest.approx(1 - np.exp(-1), rel=1e-10)
    theta_final = current[-1] * params.coil_turns
    assert theta_final == pytest.approx(params.coil_turns * params.converter_gain * u, rel=1e-4)
