"""Compiled per-step kernels: numba's ``njit`` where numba is installed, plain Python
where it is not (or with NUMBA_DISABLE_JIT=1, where numba returns the function itself).

The kernels are the implementation either way: functions of float64 arrays and plain
numbers, written in the part of numpy that numba compiles, called by the model classes.
The usual sample is two calls into compiled code (levitation and feed) instead of
tens of numpy calls on 4-element arrays. (The plant has the same module: each FMU
bundles only its own package.)

Compiled code is cached on disk (``cache=True``: in the ``__pycache__`` beside the
source, or under NUMBA_CACHE_DIR), so only the first run after a change compiles.
numba checks only the caller's own file: a kernel that calls a changed kernel of another
module keeps running the old one from the cache. The FMUs are safe (their cache folder is
per build, named by a digest of all bundled files); after editing a kernel in the source
tree, delete ``src/*/__pycache__/*.nb[ic]`` before running the in-tree tests.
"""
from __future__ import annotations

from typing import Any, Callable

try:
    import numba
except ImportError:  # the same code runs as plain Python
    numba = None

#: are the kernels compiled (numba installed and not disabled)?
COMPILED = numba is not None and not numba.config.DISABLE_JIT


def kernel(function: Callable[..., Any]) -> Callable[..., Any]:
    """``numba.njit(cache=True)`` of ``function``, or ``function`` without numba."""
    if numba is None:
        return function
    return numba.njit(cache=True)(function)
