"""The FMU state format: bitwise round trips; every corruption is refused; decoding a
blob never imports or calls anything it names."""
from __future__ import annotations

import builtins
import importlib.util
import pickle
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

spec = importlib.util.spec_from_file_location(
    "fmu_state", Path(__file__).resolve().parents[2] / "fmus" / "fmu_state.py")
fmu_state = importlib.util.module_from_spec(spec)
spec.loader.exec_module(fmu_state)

GUID = "{8c4e810f-3df3-4a00-8276-176fa3c9f000}"
ITEMS = {"phase": 2, "state": np.array([1.0, -2.5e-300, np.pi]), "flags": np.array([True, False]),
         "comm": np.array([0, 5, 3, 1]), "mode": "zero_power", "x": 0.1 + 0.2, "on": True}


def test_round_trip_is_bitwise() -> None:
    items = fmu_state.decode(fmu_state.encode(GUID, ITEMS), GUID, fmu_state.layout_of(ITEMS))
    assert items["state"].tobytes() == ITEMS["state"].tobytes()
    assert items["x"] == ITEMS["x"] and items["mode"] == "zero_power" and items["on"] is True
    assert items["comm"].tolist() == [0, 5, 3, 1] and items["flags"].tolist() == [True, False]


@pytest.mark.parametrize("change, message", [
    (lambda b: b[:-1], "truncated"),
    (lambda b: b[:20], "truncated"),
    (lambda b: b + b"\0", "does not match its header"),
    (lambda b: b[:-3] + bytes([b[-3] ^ 1]) + b[-2:], "checksum"),
    (lambda b: b"XXXXXXXX" + b[8:], "magic"),
])
def test_corruption_is_refused(change, message: str) -> None:
    blob = fmu_state.encode(GUID, ITEMS)
    with pytest.raises(fmu_state.StateError, match=message):
        fmu_state.decode(change(blob), GUID, fmu_state.layout_of(ITEMS))


def test_another_fmu_or_layout_is_refused() -> None:
    blob = fmu_state.encode(GUID, ITEMS)
    with pytest.raises(fmu_state.StateError, match="another FMU"):
        fmu_state.decode(blob, "{00000000-0000-0000-0000-000000000000}",
                         fmu_state.layout_of(ITEMS))
    other = {**ITEMS, "state": np.zeros(4)}
    with pytest.raises(fmu_state.StateError, match="layout differs"):
        fmu_state.decode(blob, GUID, fmu_state.layout_of(other))


def test_a_well_formed_blob_naming_code_is_data_only() -> None:
    """Names that a pickle would resolve (os.system, __reduce__) and a pickled payload:
    refused by layout, and decoding neither imports nor calls anything."""
    evil = {"os.system": "rm -rf /", "__reduce__": np.zeros(2),
            "payload": pickle.dumps(print).decode("latin-1")}
    blob = fmu_state.encode(GUID, evil)
    real_import = builtins.__import__
    with mock.patch("builtins.__import__", side_effect=AssertionError("import")) as hook, \
            mock.patch("pickle.loads", side_effect=AssertionError("unpickle")), \
            mock.patch("builtins.eval", side_effect=AssertionError("eval")):
        with pytest.raises(fmu_state.StateError, match="layout differs"):
            fmu_state.decode(blob, GUID, fmu_state.layout_of(ITEMS))
        items = fmu_state.decode(blob, GUID, fmu_state.layout_of(evil))  # when it is expected:
        assert hook.call_count == 0
    assert builtins.__import__ is real_import
    assert items["os.system"] == "rm -rf /" and items["__reduce__"].tolist() == [0.0, 0.0]


def test_non_finite_numbers_are_refused() -> None:
    blob = fmu_state.encode(GUID, {"x": float("nan")})
    with pytest.raises(fmu_state.StateError, match="x is not finite"):
        fmu_state.decode(blob, GUID, [["x", "f", []]])
