"""Controller designs computed once: in memory per process, and in design files.

A design (the levitation gains and estimators of every DOF in both modes) depends
only on the parameter record. It is kept per process, and
can be written to a JSON file of exact numbers (floats in hexadecimal) that a later
process reads instead of designing again: the FMU bundles the design of its default
parameters, so an instance with those parameters needs neither the ~0.1 s of design
nor the ~2 s import of python-control. A design read back equals the computed one
bitwise (tests/controller/test_store.py).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from .design import DofDesign, DofModel, LevitationDesign, design
from .parameters import ControllerParameters

Design = LevitationDesign
FORMAT = "maglev-controller-designs/2"

#: design files searched after the memory cache (the FMU adds its bundled one, `remember`)
FILES: list[Path] = []
_MEMORY: dict[ControllerParameters, Design] = {}
_LOADED: dict[Path, dict[str, Any]] = {}


def key(p: ControllerParameters) -> str:
    """A digest of every parameter value (exact: floats in hexadecimal)."""
    values = [[f.name, float(getattr(p, f.name)).hex()] for f in dataclasses.fields(p)]
    return hashlib.sha256(json.dumps(values).encode()).hexdigest()


def get(p: ControllerParameters) -> Design:
    """The design of ``p``: from memory, a design file, or computed (single-threaded
    BLAS: on 4x4 matrices threads cost more than they save)."""
    if p in _MEMORY:
        return _MEMORY[p]
    found = _from_files(key(p))
    if found is None:
        with threadpool_limits(limits=1):
            found = design(p)
    if len(_MEMORY) > 32:
        _MEMORY.clear()
    _MEMORY[p] = found
    return found


def write(path: Path, params: list[ControllerParameters]) -> None:
    """A design file holding the designs of ``params``."""
    designs = {key(p): _encode_design(get(p)) for p in params}
    path.write_text(json.dumps({"format": FORMAT, "designs": designs}, sort_keys=True))


def remember(path: Path) -> None:
    """Read the design file ``path`` now and search it after the memory cache (the FMU
    reads its bundled one at import: a host may delete the folder later)."""
    if path not in FILES:
        FILES.append(path)
    _read(path)


def _read(path: Path) -> dict[str, Any]:
    if path not in _LOADED:
        try:
            data = json.loads(path.read_text())
            _LOADED[path] = data["designs"] if data.get("format") == FORMAT else {}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            _LOADED[path] = {}  # unreadable: design instead
    return _LOADED[path]


def _from_files(digest: str) -> Design | None:
    for path in FILES:
        designs = _read(path)
        if digest in designs:
            return _decode_design(designs[digest])
    return None


# ----- exact JSON -----
def _array(a: np.ndarray) -> dict[str, Any]:
    a = np.asarray(a)
    if a.dtype.kind == "c":
        return {"shape": list(a.shape), "real": [float(v).hex() for v in a.real.ravel()],
                "imag": [float(v).hex() for v in a.imag.ravel()]}
    return {"shape": list(a.shape), "real": [float(v).hex() for v in a.ravel()]}


def _unarray(d: dict[str, Any]) -> np.ndarray:
    real = np.array([float.fromhex(v) for v in d["real"]], dtype=float)
    if "imag" not in d:
        return real.reshape(d["shape"])
    out = np.empty(real.shape, dtype=complex)
    out.real, out.imag = real, [float.fromhex(v) for v in d["imag"]]
    return out.reshape(d["shape"])


def _encode(obj: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, np.ndarray):
            out[f.name] = _array(value)
        elif isinstance(value, float):
            out[f.name] = float(value).hex()
        elif isinstance(value, str):
            out[f.name] = value
        else:
            out[f.name] = _encode(value)
    return out


def _decode(cls: type, d: dict[str, Any]) -> Any:
    values = {}
    for f in dataclasses.fields(cls):
        value = d[f.name]
        if f.name == "model":
            values[f.name] = _decode(DofModel, value)
        elif isinstance(value, dict):
            values[f.name] = _unarray(value)
        elif f.name in ("name", "mode"):
            values[f.name] = value
        else:
            values[f.name] = float.fromhex(value)
    return cls(**values)


def _encode_design(levitation: Design) -> dict[str, Any]:
    return {"gap": [_encode(d) for d in levitation.gap],
            "zero_power": [_encode(d) for d in levitation.zero_power]}


def _decode_design(d: dict[str, Any]) -> Design:
    return LevitationDesign(tuple(_decode(DofDesign, x) for x in d["gap"]),
                            tuple(_decode(DofDesign, x) for x in d["zero_power"]))
