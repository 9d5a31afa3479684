"""Extension modules compiled ahead of time with numba's pycc: built into place, and
loaded without numba (`fmus/native_memory.py` for the FMUs' native steps,
`cosim/compiled_steps.py` for the master's step loop)."""
from __future__ import annotations

import importlib.util
import os
import tempfile
import types
import warnings
from pathlib import Path
from typing import Any, Callable


def load(path: Path) -> types.ModuleType | None:
    """The extension module at ``path`` (importing it runs its init, which sets up
    numba's runtime in it), or None where that is no module that loads here."""
    try:
        spec = importlib.util.spec_from_file_location(path.name.split(".")[0], path)
        if spec is None or spec.loader is None:
            return None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError):
        return None
    return module


def pycc() -> Any:
    """numba.pycc, imported without its warning: it is pending deprecation (numba 0.57
    on), and no replacement exists yet."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import numba.pycc
    return numba.pycc


def build(target: Path, exports: dict[str, tuple[Any, Callable[..., Any]]], source_module: str,
          compiler: Any = None) -> Path:
    """Compile ``exports`` (name: (signature, function)) into the extension module at
    ``target`` with pycc's ``CC`` (or ``compiler``, a subclass of it). Built in a
    temporary folder beside ``target`` and moved into place, so that a reader never sees
    half a module."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as staging:
        cc = (compiler or pycc().CC)(target.name.split(".")[0], source_module=source_module)
        cc.output_dir = staging
        for name, (signature, function) in exports.items():
            cc.export(name, signature)(function)
        cc.compile()
        os.replace(os.path.join(staging, target.name), target)
    return target
