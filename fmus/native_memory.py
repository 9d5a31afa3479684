"""Memory for a doStep the FMU's binary takes without Python (fmi2_python.c `NativeStep`).

A model's step compiled as a C function (a numba ``cfunc``) of
``(int64* context, double t, double h) -> int32``: ``context`` holds the addresses of
the arrays it works on, which the Python side owns and keeps alive (`Context`), and
`view` turns an address back into an array inside compiled code. The function returns
`TAKEN` when it took the step and anything else to hand the call to Python, having
changed nothing then. `TAKEN` is not 0: a cfunc that raises returns 0 (numba prints the
exception), which so hands the step to Python too.

It runs without the GIL in the host's thread, so it touches no Python object; it is
written not to raise (a division or modulo only by a number checked first), and where it
still did, numba's wrapper takes the GIL to print the error and returns 0.
"""
from __future__ import annotations

import os
from typing import Any, Callable

import numpy as np

try:
    import numba
    from numba import types
    from numba.extending import intrinsic
except ImportError:  # no native steps: every doStep runs in Python
    numba = None

#: are native steps possible (numba installed and not disabled)? MAGLEV_NATIVE_STEPS=0 in
#: the environment turns them off: every doStep then runs in Python (the same results)
AVAILABLE = (numba is not None and not numba.config.DISABLE_JIT
             and os.environ.get("MAGLEV_NATIVE_STEPS", "1") != "0")
TAKEN = 1  # what a native step returns when it took the step (fmi2_python.c)
#: load a native step only for an experiment with at least this many steps left (or no
#: stop time): loading one from the cache costs 0.14-0.19 s once per process (measured
#: in a 1-step run), and each native step saves about 45-55 us of Python
NATIVE_MIN_STEPS = 3000
TIME_TOLERANCE = 1e-9  # relative (to max(1 s, t)) tolerance on communication points

if AVAILABLE:
    SIGNATURE = types.int32(types.CPointer(types.int64), types.float64, types.float64)

    @intrinsic
    def pointer_to(typingctx: Any, address: Any, pointee: Any) -> Any:
        """The int64 ``address`` as a pointer to ``pointee`` (a numba type, or a NumPy
        record dtype) in compiled code."""
        target = pointee.instance_type if hasattr(pointee, "instance_type") else pointee.dtype
        signature = types.CPointer(target)(address, pointee)

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], context.get_value_type(sig.return_type))
        return signature, codegen

    F8, I8, I4 = types.float64, types.int64, types.int32

    @numba.njit(inline="always")
    def view(address: int, shape: Any, pointee: Any) -> np.ndarray:
        """The array of ``shape`` at ``address`` (no copy)."""
        return numba.carray(pointer_to(address, pointee), shape)


_ADDRESSES: dict[Callable[..., int], int] = {}


def compile_step(step: Callable[..., int]) -> int:
    """The address of ``step`` compiled as a `NativeStep` (cached on disk beside its
    source, like the kernels; loaded once per process)."""
    if step not in _ADDRESSES:
        _ADDRESSES[step] = numba.cfunc(SIGNATURE, cache=True, nopython=True)(step).address
    return _ADDRESSES[step]


def loaded(step: Callable[..., int]) -> bool:
    """Is ``step`` compiled in this process already (`compile_step`)?"""
    return step in _ADDRESSES


class Context:
    """The int64 array a native step gets: per slot the address of an array (kept alive
    here)."""

    def __init__(self, slots: int) -> None:
        self.array = np.zeros(slots, dtype=np.int64)
        self._arrays: dict[int, np.ndarray] = {}

    def put(self, slot: int, array: np.ndarray) -> np.ndarray:
        """Point ``slot`` at ``array`` (C-contiguous); returns it."""
        array = np.ascontiguousarray(array)
        self._arrays[slot] = array
        self.array[slot] = array.ctypes.data
        return array

    @property
    def address(self) -> int:
        return self.array.ctypes.data


def within_time_tolerance(t: float, time: float) -> bool:
    """Is ``t`` the end of the previous step, ``time``, within round-off?"""
    return abs(t - time) <= TIME_TOLERANCE * max(1.0, abs(time))


if AVAILABLE:  # the same rule inside the native steps (Python's own calls stay plain
    # Python: a kernel not cached on disk would be compiled at its first call from Python)
    compiled_within_time_tolerance = numba.njit(inline="always")(within_time_tolerance)
