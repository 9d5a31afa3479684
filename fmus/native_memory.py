"""Memory for a doStep the FMU's binary takes without Python (fmi2_python.h `NativeStep`).

A model's step compiled as a C function of ``(int64* context, double t, double h) ->
int32``: ``context`` is a record (`NativeContext`) of the addresses of the arrays it works
on, which the Python side owns and keeps alive, its numbers and its scratch arrays, and
`view` turns an address back into an array inside compiled code. The function returns
`TAKEN` when it took the step and anything else to hand the call to Python, having
changed nothing then. `TAKEN` is not 0: a compiled function that raises returns 0, which
so hands the step to Python too.

It runs without the GIL in the host's thread, so it touches no Python object; it is
written not to raise (a division or modulo only by a number checked first).

The step is compiled when the FMU is built, never where it runs (`build_ahead`: numba's
pycc, into an extension module under ``binaries/linux64/`` named by the building
Python's ABI tag, listed with its size and SHA-256 in ``resources/manifest.json``). At
run time `step_address` loads that module once per process, after checking it against
the manifest, without importing numba. Where it cannot (another Python, a module that
fails its check or does not load), every doStep runs in plain Python, with the same
results, and `problem` says why.
"""
from __future__ import annotations

import ctypes
import importlib.machinery
import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
from maglev_kernels import ahead as ahead_of_time

#: may native steps run? MAGLEV_NATIVE_STEPS=0 in the environment turns them off: every
#: doStep then runs in Python (the same results)
ALLOWED = os.environ.get("MAGLEV_NATIVE_STEPS", "1") != "0"
#: the C symbol of a native step in its module (`build_ahead`)
AHEAD_SYMBOL = "maglev_native_step"
TAKEN = 1  # what a native step returns when it took the step (fmi2_python.h)
TIME_TOLERANCE = 1e-9  # relative (to max(1 s, t)) tolerance on communication points
#: this Python's extension modules end so (the ABI tag: cpython-311-x86_64-linux-gnu)
EXTENSION = importlib.machinery.EXTENSION_SUFFIXES[0]
MODULES = "binaries/linux64"  # where the modules are, in the FMU

#: what a native step is written with: `build_ahead` sets these names in the step's
#: module to a compiled ``view`` (the array of a shape at an address, no copy), numba's
#: types float64 and int32 and a compiled `within_time_tolerance`
view: Any = None
F8: Any = None
I4: Any = None
_ADDRESSES: dict[Callable[..., int], int] = {}  # per step, once loaded
#: per step not loaded: the FMU folder it was last tried from, and why it did not load
_PROBLEMS: dict[Callable[..., int], tuple[Path, str]] = {}
_MODULES: list[Any] = []  # the loaded modules, kept alive


def module_path(step: Callable[..., int], root: Path, extension: str = EXTENSION) -> Path:
    """Where the module of ``step`` (a function of ``plant_native.py``, say) is in the
    FMU unpacked at ``root``, for the Python of ``extension``."""
    stem = Path(step.__globals__["__file__"]).stem
    return root / MODULES / f"{stem}_ahead{extension}"


def step_address(step: Callable[..., int], root: Path) -> int | None:
    """The address of ``step`` compiled ahead of time, loaded once per process from the
    FMU unpacked at ``root`` (the folder of the instance that asks: a host may delete an
    instance's folder when it frees it), or None where it does not load (`problem`)."""
    if step in _ADDRESSES:
        return _ADDRESSES[step]
    tried = _PROBLEMS.get(step)
    if tried is not None and tried[0] == root:
        return None
    address, why = _load(step, root)
    if address is None:
        _PROBLEMS[step] = (root, why)
        return None
    _ADDRESSES[step] = address
    _PROBLEMS.pop(step, None)
    return address


def problem(step: Callable[..., int], root: Path) -> str:
    """Why ``step`` runs in Python ('' where it loaded or native steps are turned off)."""
    if step_address(step, root) is not None:
        return ""
    return _PROBLEMS.get(step, (root, ""))[1]


def _load(step: Callable[..., int], root: Path) -> tuple[int | None, str]:
    """The address of ``step`` from the FMU at ``root``, or None and why not."""
    if not ALLOWED:
        return None, ""
    path = module_path(step, root)
    name = f"{MODULES}/{path.name}"
    try:
        files = json.loads((root / "resources" / "manifest.json").read_text())["files"]
        expected = files.get(name)
        built = sorted(_tag(n[len(name) - len(EXTENSION):]) for n in files
                       if n.startswith(name[:-len(EXTENSION)]))
    except Exception as error:  # (any content: the manifest is not trusted to be whole)
        return None, f"resources/manifest.json is unreadable ({type(error).__name__}: {error})"
    if expected is None:
        return None, (f"the FMU carries its native step for {', '.join(built) or 'no'} "
                      f"Python, not for this one ({_tag(EXTENSION)})")
    module, why = ahead_of_time.load(path, expected)
    if module is None:
        return None, why
    try:
        address = ctypes.cast(getattr(ctypes.CDLL(str(path)), AHEAD_SYMBOL), ctypes.c_void_p).value
    except (OSError, AttributeError):
        return None, f"{path.name} has no native step ({AHEAD_SYMBOL})"
    _MODULES.append(module)
    return address, ""


def _tag(extension: str) -> str:
    """The ABI tag of an extension module's suffix (cpython-311-x86_64-linux-gnu)."""
    return extension.strip(".").removesuffix(".so")


def build_ahead(step: Callable[..., int], compiled_names: Callable[[Any], dict[str, Any]],
                root: Path) -> Path:
    """Compile ``step`` into an extension module at `module_path` in the FMU at ``root``,
    exporting its C wrapper as `AHEAD_SYMBOL` (`maglev_kernels.ahead.build_c_function`:
    the FMU's build, in a process of its own). Before numba compiles it, the names it is
    written with become compiled code in its module: ``view``, F8, I4 and
    `within_time_tolerance`, and ``compiled_names(numba)`` (the model's own: its kernels,
    compiled)."""
    import numba
    step.__globals__.update(view=ahead_of_time.compiled_view(), F8=numba.types.float64,
                            I4=numba.types.int32,
                            within_time_tolerance=numba.njit(inline="always")(
                                within_time_tolerance),
                            **compiled_names(numba))
    return ahead_of_time.build_c_function(module_path(step, root), step, "i4(i8, f8, f8)",
                                          AHEAD_SYMBOL)


#: the fields every native step's context begins with: the addresses of the shared value
#: tables (`fmi_shared.Shared.tables`) and their lengths
TABLE_FIELDS = tuple((f"{kind}_{type_}", np.int64, ()) for kind in ("table", "n")
                     for type_ in ("real", "integer", "boolean"))


class NativeContext:
    """The record a native step gets, of a dtype that begins with `TABLE_FIELDS`: the
    addresses of the arrays it works on (kept alive here), its numbers and its scratch."""

    def __init__(self, dtype: np.dtype, tables: dict[str, np.ndarray]) -> None:
        self.array = np.zeros(1, dtype)
        self.fields = self.array[0]  # (a view: setting a field sets it in the array)
        self._arrays: dict[str, np.ndarray] = {}
        for type_, table in tables.items():
            self.put(f"table_{type_.lower()}", table)
            self.fields[f"n_{type_.lower()}"] = len(table)

    def put(self, name: str, array: np.ndarray) -> np.ndarray:
        """Point field ``name`` at ``array`` (C-contiguous); returns it."""
        array = np.ascontiguousarray(array)
        self._arrays[name] = array
        self.fields[name] = array.ctypes.data
        return array

    @property
    def address(self) -> int:
        return self.array.ctypes.data


def within_time_tolerance(t: float, time: float) -> bool:
    """Is ``t`` the end of the previous step, ``time``, within round-off?"""
    return abs(t - time) <= TIME_TOLERANCE * max(1.0, abs(time))
