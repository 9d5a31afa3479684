"""The co-simulation tools' errors: one base, `CosimError`, and beneath it

- `UsageError` (also a ValueError): a file, name or value given to the tools is wrong
  (system and scenario files, studies, metrics, the run's configuration, a result
  folder); the message names what and where. The command line reports it as one line
  with exit code 2.
- `cosim.fmu.FmuError` (also a RuntimeError): an FMU answered discard, error or fatal,
  or could not be loaded; it carries the FMI function, the status, the time and the
  FMU's last log lines.
- `RunFailed` (also a RuntimeError): `cosim.run` stopped before the stop time (an FMU
  failed, Ctrl-C); it carries the partial result.
- `MissingDependency` (also an ImportError): an optional dependency (matplotlib, dask,
  pandas) is not installed; the message names the pip command.

The models have their own bases (`plant.errors.PlantError`,
`controller.errors.ControllerError`), since they import nothing of the tools; how bad
values are treated across all layers is one policy, written down in the README ("Bad
values").
"""
from __future__ import annotations

import importlib
from typing import Any


class CosimError(Exception):
    """Base of every error the co-simulation tools raise."""


class UsageError(CosimError, ValueError):
    """Something given to the tools is wrong; the message names it."""


class RunFailed(CosimError, RuntimeError):
    """A run stopped before its stop time; ``result`` holds the rows up to there and its
    ``status`` says why (the FMI status that stopped it, or "interrupted")."""

    def __init__(self, message: str, result: Any) -> None:
        super().__init__(message)
        self.result = result


class MissingDependency(CosimError, ImportError):
    """An optional dependency is not installed; the message says what needs it and how to
    install it."""


def require(module: str, needed_by: str, extra: str | None = None,
            package: str | None = None) -> Any:
    """The imported ``module``, or `MissingDependency` naming ``needed_by`` and the pip
    command that installs it (the project's ``extra``, else the ``package``)."""
    try:
        return importlib.import_module(module)
    except ImportError:
        package = package or module.partition(".")[0]
        how = f"pip install 'maglev-cosim[{extra}]'" if extra else f"pip install {package}"
        raise MissingDependency(f"{needed_by} needs {package}, which is not installed "
                                f"({how})") from None
