"""The step integrator against closed forms and against solve_ivp on the plant's rhs."""
import zipfile

import numpy as np
import pytest
from scipy.linalg import expm

from plant import integrator, store
from plant.integrator import ExponentialQuadrature
from verification.reference import closed_loop_errors


def test_linear_part_is_exact_and_the_quadrature_converges() -> None:
    """x' = A x + B u + E K x: the K x part goes through the quadrature."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((4, 4)) - 2 * np.eye(4)
    b = rng.standard_normal((4, 1))
    e = rng.standard_normal((4, 2))
    k = rng.standard_normal((2, 4))
    x0, u = rng.standard_normal(4), np.array([0.7])
    z = np.zeros((5, 5))
    z[:4, :4], z[:4, 4:] = a + e @ k, b

    def exact(t: float) -> np.ndarray:
        return (expm(z * t) @ np.append(x0, u))[:4]

    def run(h: float, force_gain: np.ndarray) -> np.ndarray:
        scheme = ExponentialQuadrature(a, b, e, h)
        x = x0.copy()
        for _ in range(int(round(1.0 / h))):
            x = scheme.step(x, u, lambda s: s @ force_gain.T)
        return x

    np.testing.assert_allclose(run(0.1, np.zeros((2, 4))), (expm(np.block(
        [[a, b], [np.zeros((1, 5))]])) @ np.append(x0, u))[:4], rtol=1e-12)
    errors = [np.abs(run(h, k) - exact(1.0)).max() for h in (0.1, 0.05, 0.025)]
    assert errors[0] < 1e-2
    assert errors[0] / errors[1] > 3.5 and errors[1] / errors[2] > 3.5  # at least 2nd order


@pytest.mark.parametrize("model, speed, h", [  # (the longest: `make test` only)
    pytest.param("linear", 10.0, 1e-3, marks=pytest.mark.slow),
    pytest.param("nonlinear", 10.0, 1e-3, marks=pytest.mark.slow),
    pytest.param("nonlinear", 2.0, 1e-4, marks=pytest.mark.slow), ("nonlinear", 0.0, 5e-4)])
def test_step_matches_solve_ivp(model: str, speed: float, h: float) -> None:
    gap_error, x_error = closed_loop_errors(model, speed, h)
    assert gap_error <= 1e-7
    assert x_error <= 1e-6


def test_kept_matrices_are_the_computed_ones_and_a_bad_file_is_computed_again(
        tmp_path, monkeypatch) -> None:
    """The store keeps a stepper's matrices bit for bit; a file that is garbage, of other
    shapes or not finite is not taken but computed again and replaced."""
    rng = np.random.default_rng(1)
    a, b, e = rng.standard_normal((4, 4)) - 2 * np.eye(4), rng.standard_normal((4, 1)), \
        rng.standard_normal((4, 2))
    computed = ExponentialQuadrature(a, b, e, 1e-3)
    monkeypatch.setattr(store, "STORE", tmp_path / "steppers")
    first = ExponentialQuadrature(a, b, e, 1e-3)
    (kept,) = (tmp_path / "steppers").iterdir()  # one file, no temporary left
    compute = integrator._matrices
    monkeypatch.setattr(integrator, "_matrices", None)  # a second one can only read it
    again = ExponentialQuadrature(a, b, e, 1e-3)
    for scheme in (first, again):
        np.testing.assert_array_equal(scheme.predictor, computed.predictor)
        np.testing.assert_array_equal(scheme.corrector, computed.corrector)
    monkeypatch.setattr(integrator, "_matrices", compute)
    for bad in (b"not a zip file",
                _npz(predictor=np.zeros((3, 3)), corrector=computed.corrector),
                _npz(predictor=computed.predictor * np.nan, corrector=computed.corrector)):
        kept.write_bytes(bad)
        scheme = ExponentialQuadrature(a, b, e, 1e-3)
        np.testing.assert_array_equal(scheme.predictor, computed.predictor)
        np.testing.assert_array_equal(scheme.corrector, computed.corrector)
        assert kept.read_bytes() != bad  # replaced by the computed matrices
    other = ExponentialQuadrature(a, b, e, 2e-3)  # another step: another file
    assert len(list((tmp_path / "steppers").iterdir())) == 2
    assert not np.array_equal(other.corrector, computed.corrector)


def test_a_folder_that_cannot_be_written_or_is_full_keeps_nothing(tmp_path, monkeypatch
                                                                 ) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.setattr(store, "STORE", blocked / "steppers")  # below a file
    scheme = ExponentialQuadrature(-np.eye(2), np.ones((2, 1)), np.ones((2, 1)), 1e-3)
    assert np.isfinite(scheme.corrector).all() and blocked.read_text() == ""
    monkeypatch.setattr(store, "STORE", tmp_path / "full")
    monkeypatch.setattr(store, "MAX_FILES", 2)
    for h in (1e-3, 2e-3, 3e-3):
        ExponentialQuadrature(-np.eye(2), np.ones((2, 1)), np.ones((2, 1)), h)
    assert len(list((tmp_path / "full").iterdir())) == 2


def test_kept_files_are_the_same_bytes_every_time_and_remembered_ones_need_no_folder(
        tmp_path, monkeypatch) -> None:
    """The FMUs carry the set-up results of their default parameters (reproducible
    builds: no time stamps in the files) and read them into memory once: a host may
    delete the folder they came from while instances of the build run on."""
    args = (-np.eye(2), np.ones((2, 1)), np.ones((2, 1)), 1e-3)
    for folder in ("first", "second"):
        monkeypatch.setattr(store, "STORE", tmp_path / folder)
        ExponentialQuadrature(*args)
    (first,), (second,) = ((tmp_path / f).iterdir() for f in ("first", "second"))
    assert first.name == second.name and first.read_bytes() == second.read_bytes()
    with zipfile.ZipFile(first) as archive:  # (np.savez stamps the time of writing)
        assert {entry.date_time for entry in archive.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    expected = np.load(first)["corrector"]
    monkeypatch.setattr(store, "_MEMORY", {})
    assert store.remember(tmp_path / "first") == 1
    for path in (first, second):
        path.unlink()
    monkeypatch.setattr(store, "STORE", None)
    monkeypatch.setattr(integrator, "_matrices", None)  # it can only be remembered
    scheme = ExponentialQuadrature(*args)
    np.testing.assert_array_equal(scheme.corrector, expected)
    scheme.corrector[0, 0] = 7.0  # a caller's change does not reach the next one
    np.testing.assert_array_equal(ExponentialQuadrature(*args).corrector, expected)
    assert list(tmp_path.rglob("*.npz")) == []


def _npz(**arrays: np.ndarray) -> bytes:
    import io
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()
