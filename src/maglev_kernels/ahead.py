"""Extension modules compiled ahead of time with numba's pycc: built reproducibly when
the FMUs are built, and checked and loaded without numba when they run (the FMUs' native
steps, `fmus/native_memory.py`, whose C functions `build_c_function` exports; the master's
step loop, `cosim/compiled_steps.py`).

A module is loaded only after its size and SHA-256 match what its build recorded
(`check`): a truncated extension module maps segments past the end of its file, and
the first touch of them kills the process with SIGBUS inside dlopen, which no Python
code can catch; dlopen itself refuses only files whose headers are broken.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import itertools
import os
import sys
import tempfile
import types
import warnings
from pathlib import Path
from typing import Any, Callable, Iterator


def digest(data: bytes) -> dict[str, Any]:
    """What a manifest records of a file's bytes: size and SHA-256."""
    return {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def check(path: Path, expected: Any) -> str:
    """'' if the file at ``path`` has the size and SHA-256 of ``expected`` (`digest`),
    else what is wrong with it (or with ``expected``, read from a file too)."""
    if not (isinstance(expected, dict) and isinstance(expected.get("size"), int)
            and isinstance(expected.get("sha256"), str)):
        return f"the check of {path.name} holds no size and SHA-256"
    try:
        data = path.read_bytes()
    except OSError as error:
        return f"{path.name} cannot be read ({error.strerror or error})"
    if len(data) != expected["size"]:
        return (f"{path.name} is {len(data)} bytes where its build wrote "
                f"{expected['size']} (cut short or replaced)")
    if hashlib.sha256(data).hexdigest() != expected["sha256"]:
        return f"{path.name} is not the file its build wrote (its SHA-256 differs)"
    return ""


def load(path: Path, expected: Any) -> tuple[types.ModuleType | None, str]:
    """The extension module at ``path`` (importing it runs its init, which sets up
    numba's runtime in it) once it passes `check`; else None and why not."""
    problem = check(path, expected)
    if problem:
        return None, problem
    try:
        spec = importlib.util.spec_from_file_location(path.name.split(".")[0], path)
        if spec is None or spec.loader is None:
            return None, f"{path.name} is not an extension module of this Python"
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError) as error:
        return None, f"{path.name} does not load here ({error})"
    return module, ""


def pycc() -> Any:
    """numba.pycc, imported without its warning: it is pending deprecation (numba 0.57
    on), and no replacement exists yet. On Python 3.12 and later it needs setuptools."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import numba.pycc
    return numba.pycc


@contextlib.contextmanager
def reproducible() -> Iterator[None]:
    """numba compiling the same bytes in every build of the same code (with the same
    Python, numba and compiler, in a process started with PYTHONHASHSEED fixed):

    - array expressions are named by ``hash(expr)``, an object address: they are
      numbered in compile order instead;
    - the file names of compiled functions (ours and numba's own) are written into the
      module with every exception a compiled function can raise: they are made relative
      to the folder on ``sys.path`` that holds them, so that neither a clone's nor a
      virtual environment's path is part of the module;
    - the C helpers pycc compiles (numba's own sources) get no debug information, and
      their ``__FILE__`` is relative to the folder that holds numba.
    """
    import numba
    from numba.core import bytecode
    from numba.np.ufunc import array_exprs  # type: ignore[attr-defined]

    counter = itertools.count()
    roots = sorted((str(Path(p).resolve()) for p in sys.path if p), key=len, reverse=True)
    original = bytecode.FunctionIdentity.from_function.__func__  # type: ignore[attr-defined]

    def relative(path: str) -> str:
        for root in roots:
            if path.startswith(root + os.sep):
                return os.path.relpath(path, root)
        return os.path.basename(path)

    def from_function(cls: type, pyfunc: Callable[..., Any]) -> Any:
        identity = original(cls, pyfunc)
        identity.filename = relative(identity.filename)
        return identity

    saved_cflags = os.environ.get("CFLAGS")
    array_exprs.hash = lambda _: next(counter)  # type: ignore[attr-defined]
    bytecode.FunctionIdentity.from_function = classmethod(from_function)  # type: ignore[assignment]
    site = Path(numba.__file__).resolve().parent.parent
    os.environ["CFLAGS"] = f"{saved_cflags or ''} -g0 -ffile-prefix-map={site}{os.sep}=".strip()
    try:
        yield
    finally:
        del array_exprs.hash  # type: ignore[attr-defined]
        bytecode.FunctionIdentity.from_function = classmethod(original)  # type: ignore[assignment]
        if saved_cflags is None:
            del os.environ["CFLAGS"]
        else:
            os.environ["CFLAGS"] = saved_cflags


def build(target: Path, exports: dict[str, tuple[Any, Callable[..., Any]]], source_module: str,
          compiler: Any = None) -> Path:
    """Compile ``exports`` (name: (signature, function)) into the extension module at
    ``target`` with pycc's ``CC`` (or ``compiler``, a subclass of it), `reproducible`.
    Built in a temporary folder beside ``target`` and moved into place, so that a reader
    never sees half a module."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with reproducible(), tempfile.TemporaryDirectory(dir=target.parent) as staging:
        cc = (compiler or pycc().CC)(target.name.split(".")[0], source_module=source_module)
        cc.output_dir = staging
        for name, (signature, function) in exports.items():
            cc.export(name, signature)(function)
        cc.compile()
        os.replace(os.path.join(staging, target.name), target)
    return target


def compiled_view() -> Callable[..., Any]:
    """``view(address, shape, pointee)`` for compiled code: the array of ``shape`` at the
    int64 ``address`` (no copy), of ``pointee`` (a numba type, or a record type made
    from a NumPy dtype)."""
    import numba
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def pointer_to(typingctx: Any, address: Any, pointee: Any) -> Any:
        target = pointee.instance_type if hasattr(pointee, "instance_type") else pointee.dtype
        signature = types.CPointer(target)(address, pointee)

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], context.get_value_type(sig.return_type))
        return signature, codegen

    @numba.njit(inline="always")
    def view(address: int, shape: Any, pointee: Any) -> Any:
        return numba.carray(pointer_to(address, pointee), shape)

    return view


def build_c_function(target: Path, function: Callable[..., Any], signature: str,
                     symbol: str) -> Path:
    """`build` ``function`` of ``signature`` into the extension module at ``target``, its
    C wrapper (numba's cfunc ABI) exported as ``symbol``: a C function a C caller takes
    from the module with dlsym."""
    module_compiler: Any = pycc().compiler.ModuleCompiler  # numba's, made at its import
    c_compiler: Any = pycc().CC
    name = function.__name__

    class FunctionCompiler(module_compiler):
        def _cull_exports(self) -> Any:
            """Also export the function's C wrapper, under ``symbol``."""
            library = super()._cull_exports()
            wrappers = [fn for fn in library.get_defined_functions()
                        if fn.name.startswith("cfunc.") and f"{len(name)}{name}B" in fn.name]
            if len(wrappers) != 1:
                raise RuntimeError(f"no single C wrapper of {name}: {wrappers}")
            wrappers[0].name, wrappers[0].visibility = symbol, "default"
            return library

    class FunctionCC(c_compiler):
        def _compile_object_files(self, build_dir: str) -> tuple[list[str], list[str]]:
            module = FunctionCompiler(self._export_entries, self._basename, self._use_nrt,
                                      cpu_name=self._target_cpu)
            module.external_init_function = self._init_function
            obj = os.path.join(build_dir, f"{self._basename}.o")
            module.write_native_object(obj, wrap=True)
            return [obj], module.dll_exports

    return build(target, {"step": (signature, function)}, function.__module__, FunctionCC)
