"""The first Python an FMU runs: its own bundled code, checked, whatever the host has
imported.

The binary runs this file (`runpy.run_path`, so it has no module name a host could
shadow) and calls `instantiate`.

Before anything is imported, the files under resources/ are checked against the FMU's
manifest (`resources/manifest.json`, written by its build: size and SHA-256 of each
file, `verified`): each listed file there and the same, and none it does not list, so
that a folder a host unpacked incompletely, changed or unpacked over another FMU is
refused with the name of the file instead of failing somewhere inside the code. The native steps' modules
(under binaries/) are checked by `native_memory` before they are loaded.

The FMU's modules (`maglev_fmi`, `fmu_state`, the slave module, the `plant` or
`controller` package) have plain top-level names, and one process holds one
`sys.modules`: without care, a second build of the same FMU, or a host with a module of
its own named `plant`, would silently run code other than the FMU's. So the bundled
modules of one build are imported once, in a window in which those names are taken out
of `sys.modules` and the FMU's resources are first on `sys.path`; afterwards the host's
entries are put back and the build's modules are kept under a private name,
`_maglev_fmu_<digest of the manifest>.<name>` (also their `__name__` and that of their
classes and functions, so that whatever finds a module by name, pickle for one, finds
the build's own). The modules bind what they import at import time (none imports its
own code lazily), so they keep running their own build's code. Instances of one build
share its modules (instantiation stays cheap); two builds, or a build and the host,
share nothing but third-party packages.

The FMU writes nothing at run time: the modules are imported from the folder the host
unpacked, with the bytecode the build compiled (for the building Python; another Python
compiles the sources in memory, as bytecode is not written in the window).
"""
from __future__ import annotations

import ctypes
import hashlib
import importlib
import importlib.util
import json
import re
import sys
import types
from pathlib import Path
from typing import Any

ERROR = 3  # fmi2Error


#: the files of resources/ that the manifest does not list (fmus/build_fmu.py: they carry
#: the GUID derived from it, or only hint where Python is), and the manifest itself
UNLISTED = ("resources/guid.txt", "resources/manifest.json", "resources/python.txt")


def verified(resources: Path) -> tuple[str, str]:
    """Check the files under ``resources`` against the manifest: each listed one there
    with its size and SHA-256, and none that it does not list. (A digest of the
    manifest, which names the build, and ''), or ('', what is wrong with the first file
    that fails)."""
    try:
        data = (resources / "manifest.json").read_bytes()
        listed = {name: (int(entry["size"]), str(entry["sha256"]))
                  for name, entry in json.loads(data)["files"].items()
                  if name.startswith("resources/")}  # the binaries are checked on loading
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        return "", f"resources/manifest.json is missing or unreadable ({error})"
    present = {f"resources/{p.relative_to(resources).as_posix()}"
               for p in resources.rglob("*") if p.is_file()}
    extra = sorted(present - set(listed) - set(UNLISTED))
    if extra:
        return "", f"{extra[0]} is not a file of this FMU (left from another one?)"
    for name, (size, sha256) in listed.items():
        try:
            content = (resources.parent / name).read_bytes()
        except OSError:
            return "", f"{name} is missing"
        if len(content) != size or hashlib.sha256(content).hexdigest() != sha256:
            return "", f"{name} is not the file the FMU's build wrote"
    return hashlib.sha256(data).hexdigest()[:16], ""


def _bundled_names(resources: Path) -> set[str]:
    """Top-level module names of the bundled code: .py files and packages."""
    return ({p.stem for p in resources.glob("*.py")}
            | {p.name for p in resources.iterdir() if (p / "__init__.py").is_file()})


def check_requirements(resources: Path) -> None:
    """Raise ImportError naming the first package of the FMU's requirements.txt that the
    host's Python cannot import. The code imports some only when a run needs them
    (scipy), so without this check a missing one would show only then."""
    requirements = resources / "requirements.txt"
    lines = requirements.read_text().splitlines() if requirements.is_file() else []
    for line in lines:
        name = re.split(r"[^A-Za-z0-9_.-]", line.strip(), maxsplit=1)[0]  # "" for a comment
        if name and importlib.util.find_spec(name) is None:
            raise ImportError(f"No module named {name!r}", name=name)


def load(resources: Path, digest: str) -> dict[str, types.ModuleType]:
    """maglev_fmi and the slave module of the build in ``resources`` (`verified`, as
    ``digest``), imported once."""
    private = f"_maglev_fmu_{digest}"
    package = sys.modules.get(private)
    if package is None:
        check_requirements(resources)
        slave_name = (resources / "slavemodule.txt").read_text().strip()
        names = _bundled_names(resources)
        ours = lambda key: key.partition(".")[0] in names  # noqa: E731
        hosts = {key: module for key, module in sys.modules.items() if ours(key)}
        for key in hosts:
            del sys.modules[key]
        sys.path.insert(0, str(resources))
        writes_bytecode, sys.dont_write_bytecode = sys.dont_write_bytecode, True
        try:
            modules = {"maglev_fmi": importlib.import_module("maglev_fmi"),
                       "slave": importlib.import_module(slave_name)}
            imported = {key: module for key, module in sys.modules.items() if ours(key)}
        finally:
            sys.dont_write_bytecode = writes_bytecode
            sys.path.remove(str(resources))
            for key in [key for key in sys.modules if ours(key)]:
                del sys.modules[key]
            sys.modules.update(hosts)
        package = types.ModuleType(private, f"the bundled code of the FMU, from {resources}")
        package.modules = modules  # type: ignore[attr-defined]
        sys.modules[private] = package
        for key, module in imported.items():
            _rename(module, f"{private}.{key}", key)
            sys.modules[f"{private}.{key}"] = module
    return package.modules


def _rename(module: types.ModuleType, name: str, old: str) -> None:
    """Give a bundled module, and the classes and functions defined in it, the private
    name."""
    module.__name__ = name
    for value in vars(module).values():
        if (isinstance(value, (type, types.FunctionType))
                and getattr(value, "__module__", None) == old):
            value.__module__ = name


def missing_package(error: ImportError, resources: Path) -> str:
    """What to tell a user whose Python lacks a package the FMU needs."""
    name = (getattr(error, "name", None) or str(error)).split(".")[0]
    requirements = resources / "requirements.txt"
    return (f"the FMU needs the Python package {name!r}, which the host's Python cannot "
            f"import: install the FMU's requirements into that Python with "
            f"`python -m pip install -r {requirements}`")


def instantiate(resources: str, name: str, guid: str, log_address: int,
                instance_address: int, visible: int, logging_on: int, contract: str) -> Any:
    """Called by the binary's fmi2Instantiate: an `Instance`, or None (reason logged)."""
    folder = Path(resources)
    try:
        digest, problem = verified(folder)
        if problem:
            problem = f"the FMU is damaged, unpack it again: {problem}"
        else:
            modules = load(folder, digest)
            return modules["maglev_fmi"].instantiate(resources, name, guid, log_address,
                                                     instance_address, visible, logging_on,
                                                     contract, modules["slave"])
    except ImportError as error:
        problem = missing_package(error, folder)
    except Exception as error:
        problem = f"cannot load the FMU's Python code: {type(error).__name__}: {error}"
    logger = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p,
                              ctypes.c_char_p)(log_address)
    logger(instance_address, ERROR, b"logStatusError",
           f"fmi2Instantiate: {problem}".encode("utf-8", "replace"))
    return None
