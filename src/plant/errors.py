"""The plant's errors: one base, `PlantError` (a ValueError), for every input, parameter,
payload or step the model refuses; the model is unchanged when one is raised."""
from __future__ import annotations


class PlantError(ValueError):
    """Base of the plant's errors."""
