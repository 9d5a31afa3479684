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

`make fmus` also compiles it ahead of time (`build_ahead`), into an extension module a
process loads without numba (`compile_step` prefers it); see fmus/README.md, "Compiled
ahead of time".
"""
from __future__ import annotations

import ctypes
import importlib.machinery
import os
from pathlib import Path
from typing import Any, Callable

import maglev_kernels
import numpy as np
from maglev_kernels import ahead as ahead_of_time

#: may compiled native steps run (`maglev_kernels.ALLOWED`)? MAGLEV_NATIVE_STEPS=0 in the
#: environment turns them off: every doStep then runs in Python (the same results)
ALLOWED = maglev_kernels.ALLOWED and os.environ.get("MAGLEV_NATIVE_STEPS", "1") != "0"
#: can numba compile them here (`maglev_kernels.CAN_COMPILE`)?
AVAILABLE = ALLOWED and maglev_kernels.CAN_COMPILE
#: the C symbol of a native step compiled ahead of time (`build_ahead`)
AHEAD_SYMBOL = "maglev_native_step"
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
_NAMED: set[Callable[..., int]] = set()  # steps whose names are compiled code
_AHEAD_MODULES: list[Any] = []  # the loaded modules of `build_ahead`, kept alive
_UNLOADABLE: set[Callable[..., int]] = set()  # steps whose module did not load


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
    """The address of ``step`` compiled as a `NativeStep`, loaded once per process: from
    the module `build_ahead` made where there is one (no numba needed), else compiled by
    numba (cached on disk beside its source, like the kernels). Before numba compiles it,
    the names it is written with become compiled code in its module: those above, and
    ``compiled_names(numba)`` (the model's own, after its kernels are compiled)."""
    if step not in _ADDRESSES:
        address = _load_ahead(step)
        if address is None:
            import numba
            _set_compiled_names(step, compiled_names, numba)
            address = numba.cfunc(_signature(numba), cache=True, nopython=True)(step).address
        _ADDRESSES[step] = address
    return _ADDRESSES[step]


def _set_compiled_names(step: Callable[..., int],
                        compiled_names: Callable[[Any], dict[str, Any]], numba: Any) -> None:
    if step not in _NAMED:  # once: the names are then numba's already
        step.__globals__.update(_compiled_names(), **compiled_names(numba))
        _NAMED.add(step)


def _signature(numba: Any) -> Any:
    types = numba.types
    return types.int32(types.CPointer(types.int64), types.float64, types.float64)


def loaded(step: Callable[..., int]) -> bool:
    """Is ``step`` compiled in this process already (`compile_step`)?"""
    return step in _ADDRESSES


def loadable(step: Callable[..., int], may_load: bool) -> bool:
    """May ``step`` be loaded now: is it loaded already, or may it load (``may_load``:
    it pays) and can it, compiled ahead of time or by numba?"""
    return loaded(step) or (may_load and (ahead(step) or AVAILABLE))


def ahead_path(step: Callable[..., int]) -> Path:
    """Where `build_ahead` puts ``step``'s module: ``ahead/`` beside the step's source
    (the build's own persistent copy of its code, fmus/maglev_boot.py)."""
    source = Path(step.__globals__["__file__"])
    return (source.parent / "ahead"
            / f"{source.stem}_ahead{importlib.machinery.EXTENSION_SUFFIXES[0]}")


def ahead(step: Callable[..., int]) -> bool:
    """Is there a module of ``step`` compiled ahead of time (`build_ahead`) to load (and
    has it not failed to load in this process)?"""
    return ALLOWED and step not in _UNLOADABLE and ahead_path(step).is_file()


def _load_ahead(step: Callable[..., int]) -> int | None:
    """The address of ``step`` from its module compiled ahead of time, or None where
    there is none, or it does not load (then numba compiles it)."""
    if not ahead(step):
        return None
    path = ahead_path(step)
    module = ahead_of_time.load(path)
    try:
        if module is None:
            raise ImportError(path)
        address = ctypes.cast(getattr(ctypes.CDLL(str(path)), AHEAD_SYMBOL),
                              ctypes.c_void_p).value
    except (ImportError, OSError, AttributeError):  # not a loadable module of ours
        _UNLOADABLE.add(step)  # (not tried again)
        return None
    _AHEAD_MODULES.append(module)
    return address


def build_ahead(step: Callable[..., int], compiled_names: Callable[[Any], dict[str, Any]]
                ) -> Path:
    """Compile ``step`` ahead of time into an extension module at `ahead_path`, which
    exports it as `AHEAD_SYMBOL` (numba's pycc and a C compiler, `make fmus`): a later
    process loads it in about a millisecond, without importing numba, where numba's
    cache costs its import and a load (0.3-0.5 s in all). The same code as
    `compile_step`'s, so the same bits."""
    import numba
    pycc = ahead_of_time.pycc()
    _set_compiled_names(step, compiled_names, numba)

    class StepCompiler(pycc.compiler.ModuleCompiler):
        def _cull_exports(self) -> Any:
            """Also export the step's C wrapper (numba's cfunc ABI), under AHEAD_SYMBOL."""
            library = super()._cull_exports()
            wrappers = [fn for fn in library.get_defined_functions()
                        if fn.name.startswith("cfunc.")
                        and f"{len(step.__name__)}{step.__name__}B" in fn.name]
            if len(wrappers) != 1:
                raise RuntimeError(f"no single C wrapper of {step.__name__}: {wrappers}")
            wrappers[0].name, wrappers[0].visibility = AHEAD_SYMBOL, "default"
            return library

    class StepCC(pycc.CC):
        def _compile_object_files(self, build_dir: str) -> tuple[list[str], list[str]]:
            module = StepCompiler(self._export_entries, self._basename, self._use_nrt,
                                  cpu_name=self._target_cpu)
            module.external_init_function = self._init_function
            obj = os.path.join(build_dir, f"{self._basename}.o")
            module.write_native_object(obj, wrap=True)
            return [obj], module.dll_exports

    return ahead_of_time.build(ahead_path(step), {"step": ("i4(i8, f8, f8)", step)},
                               step.__module__, StepCC)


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
