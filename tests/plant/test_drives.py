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


@pytest.mark.parametrize("ratio, rests_per_period", [(0.5, 1), (0.6, 1), (0.7, 2), (1.0, 2)])
def test_a_rest_position_half_way_only_when_rear_and_front_nearly_cancel(
        ratio: float, rests_per_period: int) -> None:
    """phi = pi is stable iff A1 (1 - s) < 2 A2 (1 + s): s > 0.667 with A1 = 3, A2 = 0.3 N.
    The paper's one rest position per 6 cm needs the rear drives clearly weaker."""
    force = net_cogging(P.replace(rear_drive_ratio=ratio))[:60001]  # one period, 0..6 cm
    falling = (force[:-1] > 0) & (force[1:] <= 0)
    assert falling.sum() + 1 == rests_per_period  # + the rest at x = 0 (force 0 falling)


def test_rear_drives_scale_thrust_and_cogging_alike() -> None:
    """One reason, a larger air gap: thrust per ampere-turn and cogging of the rear drives
    are both the front drives' times rear_drive_ratio (at the same electrical angle)."""
    drives = DriveModel(P)
    angle = np.repeat(np.linspace(-np.pi, np.pi, 721)[:, None], 4, axis=1)
    comm = drives.commutation(np.zeros(4))
    powered = drives.thrust_at(angle, np.full_like(angle, 50.0), comm)
    unpowered = drives.thrust_at(angle, np.zeros_like(angle), comm)
    for force in (powered - unpowered, unpowered):
        np.testing.assert_allclose(force[:, 2:], P.rear_drive_ratio * force[:, :2], atol=1e-12)
        assert np.abs(force[:, 0]).max() > 1.0


def thrust_per_mmf(advance: int) -> np.ndarray:
    """Drive 1's thrust per ampere-turn without cogging, over X, at a commutation advance."""
    drives = DriveModel(P.replace(cogging_fundamental=0.0, cogging_second_harmonic=0.0))
    x = np.repeat(X[:, None], 4, axis=1)
    comm = drives.commutation(np.full(4, advance))
    return drives.thrust(x, np.ones_like(x), comm)[:, 0]


def test_six_step_mean_thrust_is_0p955_of_peak_with_1_cm_ripple() -> None:
    """The drive electronics switch the phase pair at every sector edge (advance 0)."""
    shape = thrust_per_mmf(0)
    assert shape.mean() / P.thrust_constant == pytest.approx(3 / np.pi, rel=1e-4)  # 0.955
    assert shape.min() / P.thrust_constant == pytest.approx(np.cos(np.pi / 6), rel=1e-6)
    per_cm = int(round(0.01 / (X[1] - X[0])))
    np.testing.assert_allclose(shape[per_cm:], shape[:-per_cm], atol=1e-9)  # period 1 cm
    half_cm = per_cm // 2
    assert not np.allclose(shape[half_cm:], shape[:-half_cm], atol=1e-3)


@pytest.mark.parametrize("advance", [1, 2, 3, 4, 5])
def test_a_commutation_advance_lowers_or_reverses_thrust(advance: int) -> None:
    shape = thrust_per_mmf(advance)
    expected = 3 / np.pi * np.cos(advance * SECTOR)  # mean of cos over the sector, shifted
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
    within = angle - SECTOR * sector(angle)  # the angle within its sector, +-30 deg
    within = (within + np.pi) % (2 * np.pi) - np.pi
    expected = drives.scales * (P.thrust_constant * np.cos(within - comm * np.pi / 3) * theta
                                - P.cogging_fundamental * np.sin(angle)
                                - P.cogging_second_harmonic * np.sin(2 * angle))
    np.testing.assert_allclose(drives.thrust(x, theta, drives.commutation(comm)), expected,
                               rtol=1e-12)


@pytest.mark.parametrize("speed", [7.3, 10.0])
def test_step_average_thrust_is_the_time_average_of_eq_11(speed: float) -> None:
    """At 7-10 m/s a 1 ms step spans most of a 1 cm ripple and its kink at the sector
    edge (at 7.3 m/s inside a substep): the average is not the sample."""
    from plant import Plant, PlantInputs
    inputs = PlantInputs(u_prop=np.full(4, 2.0), comm=np.zeros(4, dtype=np.int64))
    coarse, fine = Plant(), Plant()
    coarse.reset(speed=speed)
    fine.reset(speed=speed)
    average = coarse.step(inputs, 1e-3)["F_prop_avg"]
    samples = [fine.step(inputs, 1e-5)["F_prop"] for _ in range(100)]
    start = coarse.reset(speed=speed)["F_prop"]
    reference = (np.sum(samples[:-1]) + 0.5 * samples[-1] + 0.5 * start) / 100
    assert average == pytest.approx(reference, rel=2e-3)
    assert abs(average - samples[-1]) > 1.0  # the end-of-step sample differs
