"""Two-body mechanics: zero-power point, heave instability, payload statics, mass matrix."""
import numpy as np
import pytest

from plant import Payload, PayloadError, Plant, PlantInputs, PlantParameters
from plant.mechanics import gravity_force, mass_matrix

P = PlantParameters()
CENTRED = P.replace(cog_offset_x=0.0, cog_offset_y=0.0)


def test_mass_matrix_is_symmetric_positive_definite_with_the_total_mass() -> None:
    payload = Payload(20.0, 0.3, -0.4)
    m = mass_matrix(P, payload)
    np.testing.assert_allclose(m, m.T, atol=1e-12)
    assert np.linalg.eigvalsh(m).min() > 0
    np.testing.assert_allclose(np.diag(m)[:3], P.vehicle_mass + 20.0)
    # the unbalance couples heave with pitch and roll: M_z,beta = -m c_x, M_z,alpha = m c_y
    m0 = mass_matrix(P)
    assert m0[2, 4] == pytest.approx(-P.vehicle_mass * P.cog_offset_x)
    assert m0[2, 3] == pytest.approx(P.vehicle_mass * P.cog_offset_y)


def test_zero_power_point_carries_the_nominal_mass() -> None:
    """With a centred mass, zero coil current at 3 mm leaves no residual acceleration."""
    plant = Plant(CENTRED)
    out = plant.reset()
    np.testing.assert_allclose([out[f"i_meas[{i}]"] for i in range(1, 5)], 0.0, atol=1e-12)
    accel = plant.rhs(0.0, plant.state, PlantInputs())[7:14]
    np.testing.assert_allclose(accel, 0.0, atol=1e-12)
    assert 4 * P.magnet_force_nominal == pytest.approx(P.vehicle_mass * P.gravity)


def test_unbalanced_mass_leaves_no_net_vertical_force_at_zero_current() -> None:
    """Off-centre gravity: the sum still balances; only moments need coil current."""
    plant = Plant(P)
    state = plant.state.copy()
    state[14:18] = 0.0
    force = plant.linear_part(Payload()).mass @ plant.rhs(0.0, state, PlantInputs())[7:14]
    assert force[2] == pytest.approx(0.0, abs=1e-9)  # z
    assert abs(force[4]) == pytest.approx(P.vehicle_mass * P.gravity * P.cog_offset_x, rel=1e-9)


def test_open_loop_heave_rate_matches_sqrt_4_kd_over_m() -> None:
    """Excite pure heave, let the stable mode die, read the growth rate off z(t)."""
    plant = Plant(CENTRED)
    plant.reset()
    dt = 1e-4
    pulse, hold = PlantInputs(u_lev=np.full(4, -0.05)), PlantInputs()
    z = []
    for k in range(1000):
        z.append(plant.step(pulse if k < 10 else hold, dt)["z"])
    t = dt * np.arange(1, 1001)
    rate = np.log(z[999] / z[799]) / (t[999] - t[799])
    expected = np.sqrt(4 * abs(P.k_d) / P.vehicle_mass)
    assert rate == pytest.approx(expected, rel=0.01)
    assert max(abs(v) for v in z) < 1e-3  # stayed in the linear range, no contact


def test_offcentre_payload_loads_the_magnets_as_statics_predicts() -> None:
    """Twist held at zero: a load at (x_p, y_p) spreads by bilinear lever weights."""
    payload = Payload(20.0, 0.3, -0.4)
    plant = Plant(P)
    empty = plant.reset()
    loaded = plant.reset(payload=payload)
    delta_f = np.array([loaded[f"F_mag[{i}]"] - empty[f"F_mag[{i}]"] for i in range(1, 5)])
    length, b = P.magnet_spacing_longitudinal, P.magnet_spacing_lateral
    sx = np.array([1, 1, -1, -1])
    sy = np.array([-1, 1, 1, -1])
    weights = (0.5 + sx * payload.x / length) * (0.5 + sy * payload.y / b)
    np.testing.assert_allclose(delta_f, payload.mass * P.gravity * weights, rtol=1e-9)
    assert delta_f.sum() == pytest.approx(payload.mass * P.gravity)


def test_payload_placed_during_a_run_accelerates_the_vehicle_down() -> None:
    plant = Plant(CENTRED)
    plant.reset()
    accel = plant.rhs(0.0, plant.state, PlantInputs(payload_mass=20.0))
    assert accel[9] == pytest.approx(20.0 * P.gravity / (P.vehicle_mass + 20.0), rel=1e-9)
    plant.step(PlantInputs(payload_mass=20.0), 1e-3)
    assert plant.outputs["v_z"] > 0  # z is down


def test_gravity_of_the_payload_acts_at_its_position() -> None:
    f = gravity_force(P, Payload(10.0, 0.2, 0.1)) - gravity_force(P)
    w = 10.0 * P.gravity
    assert f[2] == pytest.approx(w)
    assert f[3] == pytest.approx(w * 0.1)  # roll: right side down
    assert f[4] == pytest.approx(-w * 0.2)  # pitch: nose down is negative beta
    assert f[6] == pytest.approx(w * 0.2 * 0.1 / P.magnet_spacing_longitudinal)


@pytest.mark.parametrize("payload, message", [
    (Payload(-1.0), "payload_mass must be >= 0"),
    (Payload(5.0, 0.7, 0.0), "off the platform"),
    (Payload(5.0, np.nan, 0.0), "payload_x must be finite"),
])
def test_bad_payload_is_rejected(payload: Payload, message: str) -> None:
    with pytest.raises(PayloadError, match=message):
        payload.check(P)
