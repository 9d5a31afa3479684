"""Compiled per-step kernels: plain Python until their package's `Kernels.compile` hands
them to numba (`plant.compiled`, `controller.compiled`; each FMU bundles this package
beside its model's).

The kernels are the implementation either way: functions of float64 arrays and plain
numbers, written in the part of numpy that numba compiles, called by the model classes.

Every process starts with the kernels as plain Python and without importing numba. The
FMUs never compile them where they run: their build compiles each model's native step,
which calls the kernels, ahead of time (`ahead`, `fmus/native_memory.py`), and the steps
Python takes run the kernels as plain Python. Users in process (the twin, the
benchmarks) call `compile_kernels` themselves. The switch is one-way and per process.
The two give the same bits (tests/cosim/test_compiled.py), so results do not depend on
which ran. Without numba, or with NUMBA_DISABLE_JIT=1, the kernels stay plain Python.

In process, compiled code is cached on disk (``cache=True``: in the ``__pycache__``
beside the source, or under NUMBA_CACHE_DIR), so only the first run after a change
compiles. numba checks only the caller's own file: a kernel that calls a changed kernel
of another module keeps running the old one from the cache; after editing a kernel in
the source tree, delete ``src/*/__pycache__/*.nb[ic]`` before running the in-tree tests.
"""
from __future__ import annotations

import importlib.util
import os
import sys
from typing import Any, Callable

#: may compiled code run here (NUMBA_DISABLE_JIT unset or 0)?
ALLOWED = os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")
#: can numba compile here (installed, and allowed)? Known without importing it
CAN_COMPILE = ALLOWED and importlib.util.find_spec("numba") is not None


class Kernels:
    """The kernels of one package: registered by `kernel`, compiled by `compile`."""

    def __init__(self) -> None:
        self.functions: list[Callable[..., Any]] = []  # as defined (plain Python)
        self.compiled = False  # handed to numba in this process (`compile`)?

    def kernel(self, function: Callable[..., Any]) -> Callable[..., Any]:
        """Register ``function`` as a kernel; it stays plain Python until `compile`."""
        self.functions.append(function)
        return function

    def compile(self, cache: bool = True) -> bool:
        """Replace every kernel by ``numba.njit(cache=cache)`` of it, wherever a module
        holds it by name (its own module and those that imported it), so that compiled
        kernels call compiled kernels; return `compiled` (False where numba cannot
        compile). A build compiles without ``cache``: it must neither read code compiled
        before nor leave any behind."""
        if self.compiled or not CAN_COMPILE:
            return self.compiled
        import numba
        if numba.config.DISABLE_JIT:
            return False
        compiled = {id(function): numba.njit(cache=cache)(function)
                    for function in self.functions}
        for module in list(sys.modules.values()):
            names = getattr(module, "__dict__", None)
            if not isinstance(names, dict):
                continue
            for name, value in list(names.items()):
                dispatcher = compiled.get(id(value))
                if dispatcher is not None and dispatcher.py_func is value:
                    names[name] = dispatcher
        self.compiled = True
        return True
