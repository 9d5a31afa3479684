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

import importlib.util
import os
from typing import Any, Callable

import numpy as np

#: are native steps possible (numba installed and NUMBA_DISABLE_JIT unset or 0)? Known
#: without importing numba. MAGLEV_NATIVE_STEPS=0 in the environment turns them off:
#: every doStep then runs in Python (the same results)
AVAILABLE = (importlib.util.find_spec("numba") is not None
             and os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")
             and os.environ.get("MAGLEV_NATIVE_STEPS", "1") != "0")
TAKEN = 1  # what a native step returns when it took the step (fmi2_python.c)
TIME_TOLERANCE = 1e-9  # relative (to max(1 s, t)) tolerance on communication points

#: what a native step is written with: `compile_step` sets these names in the step's
#: module to numba's ``view`` (the array of a shape at an address, no copy), its types
#: float64, int64, int32 and a compiled `within_time_tolerance` (numba is imported there)
view: Any = None
F8: Any = None
I8: Any = None
I4: Any = None
_ADDRESSES: dict[Callable[..., int], int] = {}


def _compiled_names() -> dict[str, Any]:
    """The names `compile_step` sets (see above)."""
    import numba
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def pointer_to(typingctx: Any, address: Any, pointee: Any) -> Any:
        """The int64 ``address`` as a pointer to ``pointee`` (a numba type, or a NumPy
        record dtype) in compiled code."""
        target = pointee.instance_type if hasattr(pointee, "instance_type") else pointee.dtype
        signature = types.CPointer(target)(address, pointee)

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], context.get_value_type(sig.return_type))
        return signature, codegen

    @numba.njit(inline="always")
    def view(address: int, shape: Any, pointee: Any) -> np.ndarray:
        return numba.carray(pointer_to(address, pointee), shape)

    return {"view": view, "F8": types.float64, "I8": types.int64, "I4": types.int32,
            "within_time_tolerance": numba.njit(inline="always")(within_time_tolerance)}


def compile_step(step: Callable[..., int], compiled_names: Callable[[Any], dict[str, Any]]
                 ) -> int:
    """The address of ``step`` compiled as a `NativeStep` (cached on disk beside its
    source, like the kernels; loaded once per process). Before, the names it is written
    with become compiled code in its module: those above, and ``compiled_names(numba)``
    (the model's own, after its kernels are compiled)."""
    if step not in _ADDRESSES:
        import numba
        step.__globals__.update(_compiled_names(), **compiled_names(numba))
        signature = numba.types.int32(numba.types.CPointer(numba.types.int64),
                                      numba.types.float64, numba.types.float64)
        _ADDRESSES[step] = numba.cfunc(signature, cache=True, nopython=True)(step).address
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
