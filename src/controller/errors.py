"""The controller's errors: one base, `ControllerError` (a ValueError), for parameters
and design weights the controller refuses. Bad measurements are not errors: the
controller rides them out (see `controller.controller`)."""
from __future__ import annotations


class ControllerError(ValueError):
    """Base of the controller's errors."""
