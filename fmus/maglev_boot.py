"""The first Python an FMU runs: its own bundled code, whatever the host has imported.

The binary runs this file (`runpy.run_path`, so it has no module name a host could
shadow) and calls `instantiate`. The FMU's modules (`maglev_fmi`, `fmu_state`, the slave
module, the `plant` or `controller` package) have plain top-level names, and one process
holds one `sys.modules`: without care, a second build of the same FMU, or a host with a
module of its own named `plant`, would silently run code other than the FMU's.

So the bundled modules of one build are imported once, in a window in which those
names are taken out of `sys.modules` and the FMU's resources are first on `sys.path`;
afterwards the host's entries are put back and the build's modules are kept under a
private name, `_maglev_fmu_<digest of the bundled files>.<name>` (which is also their
`__name__` and that of their compiled kernels, see `_rename`). The modules bind what
they import at import time (none imports its own code lazily), so they keep running
their own build's code. Instances of one build share its modules (instantiation stays
cheap); two builds, or a build and the host, share nothing but third-party packages.

The modules are imported from a copy of the bundled code in a persistent folder per
build, `$MAGLEV_CACHE_DIR` (default `$XDG_CACHE_HOME/maglev-cosim` or
`~/.cache/maglev-cosim`) / `fmu-<digest>`, not from the host's unpack folder, which is
new for every instance: numba caches the compiled kernels beside their source, so they
are compiled once per build and machine (`make fmus` does it), not once per process.
Where that folder cannot be written, the code runs from the unpack folder.
"""
from __future__ import annotations

import compileall
import ctypes
import hashlib
import importlib
import importlib.util
import os
import re
import shutil
import sys
import tempfile
import types
from pathlib import Path
from typing import Any

ERROR = 3  # fmi2Error
#: requirements the FMU runs without: without numba its kernels run as plain Python
OPTIONAL = {"numba"}


def _digest(resources: Path) -> str:
    files = sorted(p for p in resources.rglob("*")
                   if p.is_file() and "__pycache__" not in p.parts)
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.relative_to(resources).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _bundled_names(resources: Path) -> set[str]:
    """Top-level module names of the bundled code: .py files and packages."""
    return ({p.stem for p in resources.glob("*.py")}
            | {p.name for p in resources.iterdir() if (p / "__init__.py").is_file()})


def cache_root() -> Path:
    """Where the builds' code and compiled kernels are kept."""
    if os.environ.get("MAGLEV_CACHE_DIR"):
        return Path(os.environ["MAGLEV_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "maglev-cosim"


def _code_home(resources: Path, digest: str) -> Path:
    """The persistent copy of the bundled code (made once), or ``resources``."""
    home = cache_root() / f"fmu-{digest}"
    if (home / "complete").is_file():
        return home
    try:
        home.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".fmu-{digest}-", dir=home.parent))
        shutil.copytree(resources, staging, dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("__pycache__"))
        # the bytecode too, once, named by where it will be: a host may not write it
        # (PYTHONDONTWRITEBYTECODE), and compiling the sources costs every process 0.1 s
        compileall.compile_dir(staging, ddir=str(home), quiet=2)
        (staging / "complete").write_text("")
        try:
            staging.rename(home)
        except OSError:  # another process was first: use its copy
            shutil.rmtree(staging, ignore_errors=True)
    except OSError:
        return resources
    return home if (home / "complete").is_file() else resources


def check_requirements(resources: Path) -> None:
    """Raise ImportError naming the first package of the FMU's requirements.txt (but
    `OPTIONAL`) that the host's Python cannot import. The code imports some only when a
    run needs them (scipy), so without this check a missing one would show only then."""
    requirements = resources / "requirements.txt"
    lines = requirements.read_text().splitlines() if requirements.is_file() else []
    for line in lines:
        name = re.match(r"[A-Za-z0-9_.-]*", line.strip()).group(0)  # "" for a comment
        if name and name not in OPTIONAL and importlib.util.find_spec(name) is None:
            raise ImportError(f"No module named {name!r}", name=name)


def load(resources: Path) -> dict[str, types.ModuleType]:
    """maglev_fmi and the slave module of the build in ``resources`` (imported once)."""
    digest = _digest(resources)
    private = f"_maglev_fmu_{digest}"
    package = sys.modules.get(private)
    if package is None:
        check_requirements(resources)
        slave_name = (resources / "slavemodule.txt").read_text().strip()
        names = _bundled_names(resources)
        code = _code_home(resources, digest)
        ours = lambda key: key.partition(".")[0] in names  # noqa: E731
        hosts = {key: module for key, module in sys.modules.items() if ours(key)}
        for key in hosts:
            del sys.modules[key]
        sys.path.insert(0, str(code))
        try:
            modules = {"maglev_fmi": importlib.import_module("maglev_fmi"),
                       "slave": importlib.import_module(slave_name)}
            imported = {key: module for key, module in sys.modules.items() if ours(key)}
        finally:
            sys.path.remove(str(code))
            for key in [key for key in sys.modules if ours(key)]:
                del sys.modules[key]
            sys.modules.update(hosts)
        package = types.ModuleType(private, f"the bundled code of the FMU, from {code}")
        package.modules = modules
        sys.modules[private] = package
        for key, module in imported.items():
            _rename(module, f"{private}.{key}", key)
            sys.modules[f"{private}.{key}"] = module
    return package.modules


def _rename(module: types.ModuleType, name: str, old: str) -> None:
    """Give a bundled module, its classes and functions and the numba kernels defined in
    it the private name.

    numba compiles a kernel on its first call, finds the kernel's module by the name in
    ``__module__`` and stores that name with the compiled code it caches; loading the
    cache imports the module by that name again. Under the plain name that is the host's
    module of that name, or, where the host has none (a C host), a dummy module whose
    cached code no later process can load ("No module named '<dynamic>'").
    """
    module.__name__ = name
    for value in vars(module).values():
        for defined in (value, getattr(value, "py_func", None)):  # py_func: a numba kernel
            if (isinstance(defined, (type, types.FunctionType))
                    and getattr(defined, "__module__", None) == old):
                defined.__module__ = name


def missing_package(error: ImportError, resources: Path) -> str:
    """What to tell a user whose Python lacks a package the FMU needs."""
    name = (getattr(error, "name", None) or str(error)).split(".")[0]
    requirements = resources / "requirements.txt"
    return (f"the FMU needs the Python package {name!r}, which the host's Python cannot "
            f"import: install the FMU's requirements into that Python with "
            f"`python -m pip install -r {requirements}` (or `pythonfmu deploy -f FMU`)")


def instantiate(resources: str, name: str, guid: str, log_address: int,
                instance_address: int, visible: int, logging_on: int) -> Any:
    """Called by the binary's fmi2Instantiate: an `Instance`, or None (reason logged)."""
    folder = Path(resources)
    try:
        modules = load(folder)
    except Exception as error:
        text = (missing_package(error, folder) if isinstance(error, ImportError)
                else f"cannot load the FMU's Python code: {error}")
        logger = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p,
                                  ctypes.c_char_p)(log_address)
        logger(instance_address, ERROR, b"logStatusError",
               f"fmi2Instantiate: {text}".encode("utf-8", "replace"))
        return None
    return modules["maglev_fmi"].instantiate(resources, name, guid, log_address,
                                             instance_address, visible, logging_on,
                                             modules["slave"])
