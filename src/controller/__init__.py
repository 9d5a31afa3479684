"""Pure-Python control design and sampled control law (paper section IV); no FMI here."""
from .controller import Controller, ControllerInputs, ControllerOutputs
from .design import DesignError
from .parameters import ControllerParameterError, ControllerParameters

__all__ = ["Controller", "ControllerInputs", "ControllerOutputs", "ControllerParameterError",
           "ControllerParameters", "DesignError"]
