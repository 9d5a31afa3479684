"""The co-simulation tools' errors: one base, `CosimError`, and beneath it

- `UsageError` (also a ValueError): a file, name or value given to the tools is wrong
  (system and scenario files, studies, metrics, the run's configuration, a result
  folder); the message names what and where. The command line reports it as one line
  with exit code 2.
- `cosim.fmu.FmuError` (also a RuntimeError): an FMU answered discard, error or fatal,
  or could not be loaded; it carries the FMI function, the status, the time and the
  FMU's last log lines.

The models have their own bases (`plant.errors.PlantError`,
`controller.errors.ControllerError`), since they import nothing of the tools; how bad
values are treated across all layers is one policy, written down in the README ("Bad
values").
"""
from __future__ import annotations


class CosimError(Exception):
    """Base of every error the co-simulation tools raise."""


class UsageError(CosimError, ValueError):
    """Something given to the tools is wrong; the message names it."""
