"""Stored designs: exact, and what lets an instance skip python-control."""
from __future__ import annotations

import dataclasses
import numpy as np

from controller import Controller, ControllerInputs, ControllerParameters, store
from controller.design import design


def assert_same_design(a, b) -> None:
    for da, db in zip(a.gap + a.zero_power, b.gap + b.zero_power):
        for f in dataclasses.fields(da):
            x, y = getattr(da, f.name), getattr(db, f.name)
            if f.name == "model":
                for g in dataclasses.fields(x):
                    xa, ya = getattr(x, g.name), getattr(y, g.name)
                    assert np.array_equal(xa, ya) and np.asarray(xa).dtype == np.asarray(ya).dtype
            elif isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), f.name
            else:
                assert x == y, f.name


def test_a_design_file_gives_the_computed_design_bitwise(tmp_path, monkeypatch) -> None:
    params = [ControllerParameters(), ControllerParameters(Ts=5e-4, fast_omega=30.0)]
    path = tmp_path / "designs.json"
    store.write(path, params)
    monkeypatch.setattr(store, "_MEMORY", {})
    monkeypatch.setattr(store, "_LOADED", {})
    monkeypatch.setattr(store, "FILES", [path])
    for p in params:
        assert_same_design(store.get(p), design(p))
    fresh = ControllerParameters(fast_omega=20.0)  # not in the file: designed
    assert store.key(fresh) not in store._LOADED[path]
    assert_same_design(store.get(fresh), design(fresh))


def test_controller_on_a_stored_design_commands_the_same(tmp_path, monkeypatch) -> None:
    p = ControllerParameters()
    computed = Controller(p)
    path = tmp_path / "designs.json"
    store.write(path, [p])
    monkeypatch.setattr(store, "_MEMORY", {})
    monkeypatch.setattr(store, "FILES", [path])
    stored = Controller(p)
    inputs = ControllerInputs(d_meas=np.array([3.1e-3, 3.0e-3, 2.9e-3, 3.0e-3]))
    for _ in range(50):
        a, b = computed.step(inputs), stored.step(inputs)
        assert a.u_lev.tobytes() == b.u_lev.tobytes()


def test_a_remembered_design_file_serves_after_it_is_gone(tmp_path, monkeypatch) -> None:
    """The FMU reads its bundled design file at import: a host may delete the folder of
    the instance that brought it while instances of the same build run on."""
    p = ControllerParameters()
    path = tmp_path / "designs.json"
    store.write(path, [p])
    expected = store.get(p)
    for name, value in (("_MEMORY", {}), ("_LOADED", {}), ("FILES", [])):
        monkeypatch.setattr(store, name, value)
    store.remember(path)
    store.remember(path)  # once in the list
    path.unlink()
    monkeypatch.setattr(store, "design", None)  # it can only be read back
    assert store.FILES == [path]
    assert_same_design(store.get(p), expected)
