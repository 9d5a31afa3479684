"""The environment a host without Python needs for the FMUs: `maglev fmu-env`.

The FMUs' binary runs their Python code in the host's Python. In a host without one (a
C program, fmusim, the FMU Compliance Checker) it loads a libpython itself: the one
recorded at build time in the FMU's `resources/python.txt` (libpython, home, then
site-packages folders). That is all a host needs on the machine that built the FMUs.
Elsewhere, or to run the FMUs with another Python, these variables name the Python to
use; they win over python.txt:

- ``MAGLEV_LIBPYTHON``: the libpython to load;
- ``PYTHONHOME``: its standard library (without it, a system python3 first on PATH
  makes the embedded interpreter load another standard library: numpy then fails with
  'PyCapsule_Import could not import module "datetime"');
- ``PYTHONPATH``: the site-packages holding the FMUs' requirements (numpy, scipy, ...).
"""
from __future__ import annotations

import shlex
import site
import sys
import sysconfig
from pathlib import Path


def python_environment() -> tuple[Path, str, list[str]]:
    """libpython, home and site-packages folders of the running interpreter."""
    library = Path(sysconfig.get_config_var("LIBDIR") or "") / (
        sysconfig.get_config_var("LDLIBRARY") or "")
    sites = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"],
             *site.getsitepackages()]
    return library, sys.base_prefix, list(dict.fromkeys(sites))


def python_txt() -> str:
    """The FMUs' resources/python.txt for the running interpreter."""
    library, home, sites = python_environment()
    return "\n".join([str(library), home, *sites]) + "\n"


def exports() -> str:
    """`export` lines (POSIX shell) for the running interpreter."""
    library, home, sites = python_environment()
    if not library.is_file():
        raise FileNotFoundError(f"this Python ({sys.executable}) has no shared libpython "
                                f"({library}); build it with --enable-shared")
    values = {"MAGLEV_LIBPYTHON": str(library), "PYTHONHOME": home,
              "PYTHONPATH": ":".join(sites)}
    return "".join(f"export {name}={shlex.quote(value)}\n" for name, value in values.items())
