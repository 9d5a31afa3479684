"""Pure-Python model of the maglev conveyor vehicle (paper sections II-III); no FMI here."""
from .mechanics import Payload, PayloadError
from .model import InputError, Plant, PlantInputs, PlantOutputs
from .parameters import ParameterError, PlantParameters

__all__ = ["InputError", "ParameterError", "Payload", "PayloadError", "Plant", "PlantInputs",
           "PlantOutputs", "PlantParameters"]
