"""Linear drives: cogging rest positions, the 180 deg shift and six-step commutation."""
import numpy as np
import pytest

from plant import PlantParameters
from plant.drives import SECTOR, DriveModel, sector

P = PlantParameters()
X = np.linspace(0.0, 0.24, 240001)  # 1 um grid over four electrical periods


def net_cogging(params: PlantParameters) -> np.ndarray:
    drives = DriveModel(params)
    x = np.repeat(X[:, None], 4, axis=1)
    angle = drives.electrical_angle(x)
    return drives.thrust_at(angle, np.zeros_like(x), drives.commutation(np.zeros(4))).sum(axis=1)


def test_unpowered_rest_positions_every_6_cm() -> None:
    force = net_cogging(P)
    crossing = np.flatnonzero(np.sign(force[:-1]) != np.sign(force[1:]))
    stable = X[crossing][np.diff(force)[crossing] < 0]  # restoring: force falls through zero
    rest = np.array([0.06, 0.12, 0.18])
    np.testing.assert_allclose(stable[np.abs(stable - 0.03) > 0.01][:3], rest, atol=2e-6)
    assert len(stable) == 3 or (len(stable) == 4 and stable[0] < 1e-5)
    assert force[0] == pytest.approx(0.0, abs=1e-12)
    assert np.diff(force)[0] < 0  # x = 0 is a rest position too


def test_rear_shift_lowers_the_net_cogging_amplitude() -> None:
    shifted = np.abs(net_cogging(P)).max()
    unshifted = np.abs(net_cogging(P.replace(rear_drive_shift=0.0))).max()
    ratio = shifted / unshifted
    # closed form: 2 A1 (1 -+ r) sin + 2 A2 (1 + r) sin 2x with A1 = 3 N, A2 = 0.3 N, r = 0.5
    phi = np.linspace(0, 2 * np.pi, 100001)
    closed = (np.abs(3.0 * np.sin(phi) + 0.9 * np.sin(2 * phi)).max()
              / np.abs(9.0 * np.sin(phi) + 0.9 * np.sin(2 * phi)).max())
    assert ratio == pytest.approx(closed, rel=1e-6)
    assert ratio == pytest.approx(0.37, abs=0.01)  # the shift cuts the net cogging to 37 %


def test_six_step_mean_thrust_is_0p955_of_peak_with_1_cm_ripple() -> None:
    drives = DriveModel(P)
    angle = drives.wavenumber * X
    shape = drives.k_peak * np.cos(angle - SECTOR * sector(angle))
    assert shape.mean() / P.thrust_constant == pytest.approx(3 / np.pi, rel=1e-4)  # 0.955
    assert shape.min() / P.thrust_constant == pytest.approx(np.cos(np.pi / 6), rel=1e-6)
    per_cm = int(round(0.01 / (X[1] - X[0])))
    np.testing.assert_allclose(shape[per_cm:], shape[:-per_cm], atol=1e-9)  # period 1 cm
    half_cm = per_cm // 2
    assert not np.allclose(shape[half_cm:], shape[:-half_cm], atol=1e-3)


@pytest.mark.parametrize("lag", [1, 2, 3, 4, 5])
def test_wrong_commutation_lowers_or_reverses_thrust(lag: int) -> None:
    drives = DriveModel(P)
    angle = drives.wavenumber * X
    shape = drives.k_peak * np.cos(angle - SECTOR * ((sector(angle) + lag) % 6))
    expected = 3 / np.pi * np.cos(lag * SECTOR)  # mean of cos over the sector, lagged
    assert shape.mean() / P.thrust_constant == pytest.approx(expected, abs=1e-4)
    assert shape.mean() < 0.5 * P.thrust_constant


def test_rear_drives_are_shifted_180_degrees() -> None:
    drives = DriveModel(P)
    angle = drives.electrical_angle(np.zeros(4))
    np.testing.assert_allclose(angle, [0, 0, np.pi, np.pi])
    np.testing.assert_array_equal(sector(angle), [0, 0, 3, 3])


def test_thrust_is_shape_times_mmf_plus_cogging() -> None:
    drives = DriveModel(P)
    x = np.array([0.001, 0.013, 0.027, 0.049])
    theta = np.array([100.0, 0.0, -50.0, 20.0])
    comm = np.array([0, 1, 4, 5])
    angle = drives.electrical_angle(x)
    expected = (P.thrust_constant * np.cos(angle - comm * np.pi / 3) * theta
                - drives.cogging_scales * (P.cogging_fundamental * np.sin(angle)
                                           + P.cogging_second_harmonic * np.sin(2 * angle)))
    np.testing.assert_allclose(drives.thrust(x, theta, drives.commutation(comm)), expected,
                               rtol=1e-12)


def test_step_average_thrust_is_the_time_average_of_eq_11() -> None:
    """At 10 m/s a 1 ms step spans a whole 1 cm ripple: the average is not the sample."""
    from plant import Plant, PlantInputs
    inputs = PlantInputs(u_prop=np.full(4, 2.0), comm=np.array([0, 0, 3, 3]))
    coarse, fine = Plant(), Plant()
    coarse.reset(speed=10.0)
    fine.reset(speed=10.0)
    average = coarse.step(inputs, 1e-3)["F_prop_avg"]
    samples = [fine.step(inputs, 1e-5)["F_prop"] for _ in range(100)]
    reference = (np.sum(samples[:-1]) + 0.5 * samples[-1] + 0.5 * coarse.reset(speed=10.0)["F_prop"]) / 100
    assert average == pytest.approx(reference, rel=2e-3)
    assert abs(average - samples[-1]) > 1.0  # the end-of-step sample differs
