"""Sensors: 1 cm quantization, sectors every 1 cm, rail-joint bumps, seeded noise."""
import numpy as np
import pytest

from plant import Plant, PlantParameters
from plant.drives import DriveModel, sector
from plant.sensors import NOISE_BLOCK, GapSensors, incremental_position

P = PlantParameters()


def test_incremental_position_has_1_cm_steps() -> None:
    x = np.linspace(-0.2, 0.2, 40001)
    meas = np.array([incremental_position(P, v) for v in x])
    np.testing.assert_allclose(meas / 0.01, np.round(meas / 0.01), atol=1e-9)
    assert np.abs(meas - x).max() <= 0.005 + 1e-12
    steps = np.unique(np.round(np.diff(meas), 12))
    np.testing.assert_allclose(steps[steps != 0], [0.01])


def test_sector_changes_every_centimetre_and_matches_the_position_count() -> None:
    drives = DriveModel(P)
    x = np.linspace(0.0, 0.12, 120001)
    s = sector(drives.electrical_angle(np.repeat(x[:, None], 4, axis=1)))[:, 0]
    changes = x[1:][np.diff(s) != 0]
    np.testing.assert_allclose(np.diff(changes), 0.01, atol=2e-6)
    assert changes[0] == pytest.approx(0.005, abs=2e-6)
    assert set(np.unique(s)) == set(range(6))
    counted = np.array([incremental_position(P, v) for v in x[500::1000]])  # off boundaries
    np.testing.assert_array_equal(np.round(counted / 0.01).astype(int) % 6, s[500::1000])


def test_gap_sensors_read_a_bump_at_every_rail_joint() -> None:
    sensors = GapSensors(P.replace(gap_noise_std=0.0))
    joints = P.rail_joint_offset + P.rail_joint_pitch * np.arange(-3, 5)
    np.testing.assert_allclose(sensors.joint_error(joints), P.joint_error_amplitude)
    midway = joints + P.rail_joint_pitch / 2
    assert sensors.joint_error(midway).max() < 1e-12
    one_width = sensors.joint_error(joints + P.joint_error_width)
    np.testing.assert_allclose(one_width, P.joint_error_amplitude * np.exp(-1))


def test_a_moving_vehicle_sees_the_joints_front_then_rear() -> None:
    plant = Plant(P.replace(gap_noise_std=0.0))
    plant.reset()
    gap = np.full(4, P.nominal_gap)
    readings = []
    xs = np.linspace(0, 1.0, 2001)
    for x in xs:
        displacement = np.full(4, x)
        readings.append(plant.sensors.read(gap, displacement) - gap)
    readings = np.array(readings)
    first_peak = xs[np.argmax(readings, axis=0)]
    # front sensors at +0.6 m meet the joint at 0.75 m at x = 0.15; rear ones (-0.6 m) the
    # joint at -0.25 m at x = 0.35
    np.testing.assert_allclose(first_peak, [0.15, 0.15, 0.35, 0.35], atol=1e-3)


def test_noise_is_reproducible_by_seed() -> None:
    gap, x = np.full(4, 3e-3), np.zeros(4)
    a, b, c = (GapSensors(P.replace(sensor_seed=s)) for s in (7, 7, 8))
    ra = np.array([a.read(gap, x) for _ in range(2000)])
    rb = np.array([b.read(gap, x) for _ in range(2000)])
    rc = np.array([c.read(gap, x) for _ in range(2000)])
    np.testing.assert_array_equal(ra, rb)
    assert not np.allclose(ra, rc)
    error = ra - gap - a.joint_error(a.track_offset)
    assert error.std() == pytest.approx(P.gap_noise_std, rel=0.05)
    a.reset()
    np.testing.assert_array_equal(a.read(gap, x), ra[0])


def test_noise_drawn_ahead_is_the_sequence_of_one_draw_per_sample_and_resumes() -> None:
    """The sensors draw `NOISE_BLOCK` samples at a time: the samples are those of one
    generator call per sample, and a noise state taken anywhere in a block (or at its
    end) continues the sequence exactly, on a new sensor object too."""
    sensors = GapSensors(P)
    one_by_one = np.random.default_rng(P.sensor_seed)
    n = 2 * NOISE_BLOCK + 3
    expected = np.array([P.gap_noise_std * one_by_one.standard_normal(4) for _ in range(n)])
    drawn, states = [], []
    for _ in range(n):
        states.append(sensors.noise_state())
        assert np.array_equal(sensors.upcoming(), sensors.upcoming())  # peeking uses nothing
        drawn.append(sensors.noise())
    np.testing.assert_array_equal(drawn, expected)
    for k in (0, 1, NOISE_BLOCK - 1, NOISE_BLOCK, NOISE_BLOCK + 5, n - 1):
        resumed = GapSensors(P)
        resumed.set_noise_state(states[k])
        np.testing.assert_array_equal([resumed.noise() for _ in range(n - k)], expected[k:])
    assert states[5][10] == 5 and states[NOISE_BLOCK][10] == 0  # samples used of the block


def test_edge_age_is_the_time_since_the_newest_count_edge_at_any_step_size() -> None:
    """Coasting at 0.37 m/s on the skids (no friction; the magnets uncontrolled would
    leave the operating point) through the cogging: the age reported after 1 ms steps
    equals the age after 0.05 ms steps at the same instants (both from the step's Hermite
    path), is below the step where the count changed, and grows by the step elsewhere."""
    from plant import PlantInputs

    coarse, fine = Plant(), Plant()
    coarse.reset("skids", speed=0.37)
    fine.reset("skids", speed=0.37)
    changed = 0
    for _ in range(300):
        before = coarse.outputs["x_meas"]
        age_before = coarse.outputs["x_edge_age"]
        out = coarse.step(PlantInputs(), 1e-3)
        for _ in range(20):
            reference = fine.step(PlantInputs(), 5e-5)
        assert out["x_edge_age"] == pytest.approx(reference["x_edge_age"], abs=1e-10)
        if out["x_meas"] != before:
            changed += 1
            assert 0.0 <= out["x_edge_age"] < 1e-3
        else:
            assert out["x_edge_age"] == pytest.approx(age_before + 1e-3, abs=1e-12)
    assert changed == 11  # 0.11 m in 0.3 s: edges at 5, 15, ..., 105 mm
