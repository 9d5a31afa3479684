"""Transforms of eq. 12-17 against their defining relations."""
import numpy as np
import pytest

from plant import PlantParameters
from plant.transforms import J_AB, J_BA, J_lev_AB, J_lev_BA, force_to_global

P = PlantParameters()


def test_J_BA_times_J_AB_is_identity() -> None:
    np.testing.assert_allclose(J_BA(P) @ J_AB(P), np.eye(7), atol=1e-14)
    np.testing.assert_allclose(J_lev_AB(P) @ J_lev_BA(P), np.eye(4), atol=1e-14)


def test_levitation_part_is_the_levitation_block_of_J_AB() -> None:
    lev = [2, 3, 4, 6]
    np.testing.assert_allclose(J_lev_AB(P), J_AB(P)[np.ix_(lev, range(4))], atol=1e-14)
    # and the gaps do not see x, y, gamma (negligible coupling, III.C)
    np.testing.assert_array_equal(J_BA(P)[:4, [0, 1, 5]], 0.0)


def test_virtual_work_is_conserved_through_the_force_transform() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        dq = rng.standard_normal(7)
        f_local = rng.standard_normal(7)
        work_local = f_local @ (J_BA(P) @ dq)
        work_global = force_to_global(P, f_local) @ dq
        assert work_global == pytest.approx(work_local, rel=1e-12)


def test_one_mrad_of_torsion_moves_each_gap_by_0p4_mm() -> None:
    q = np.zeros(7)
    q[6] = 1e-3
    gaps = J_BA(P)[:4] @ q
    np.testing.assert_allclose(gaps, [-0.4e-3, 0.4e-3, -0.4e-3, 0.4e-3], rtol=1e-12)
    # eq. 13: delta = (-d1 + d2 - d3 + d4) / a with a the lateral spacing
    assert (-gaps[0] + gaps[1] - gaps[2] + gaps[3]) / P.magnet_spacing_lateral == pytest.approx(1e-3)
    np.testing.assert_allclose(J_lev_AB(P) @ gaps, [0, 0, 0, 1e-3], atol=1e-15)


def test_heave_moves_all_gaps_equally() -> None:
    gaps = J_lev_BA(P) @ np.array([1e-3, 0, 0, 0])
    np.testing.assert_allclose(gaps, 1e-3)
