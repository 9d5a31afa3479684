"""Checks of every value given to a run against the FMUs' model descriptions, made before
any FMU is instantiated: the variable's type, its range (``min``/``max`` of a Real or an
Integer), the names of an Integer's choices, and the controller's sampling-time rule.

An Integer choice is a variable whose description ends with its list of choices, as
``plant.magnet_model`` does: "... (0 = linear, 1 = nonlinear)"; its value may be given
as the number or the name (``nonlinear`` means 1). An Enumeration takes the item names
of its declared type.
"""
from __future__ import annotations

import math
import re
from typing import Any

from .errors import UsageError


class ValueCheckError(UsageError):
    """A value given for a variable does not fit its type, its range or its choices."""


#: "(0 = linear, 1 = nonlinear)" at the end of a description
_CHOICES = re.compile(r"\(((?:\s*-?\d+\s*=\s*[\w-]+\s*,)*\s*-?\d+\s*=\s*[\w-]+\s*)\)\s*$")

#: sampled components: (modelName, its sample-time parameter). MaglevController samples
#: every n-th communication step, n = Ts / step a whole number (to 1e-6 of n), and refuses
#: any other step with fmi2Discard at its first doStep (README, "Using the FMUs elsewhere";
#: `fmus/MaglevController.py`, `advance`).
SAMPLED = {"MaglevController": "Ts"}
SAMPLE_TOLERANCE = 1e-6


def choices(variable: Any) -> dict[str, int]:
    """The named values of an Integer choice or an Enumeration ({} for any other)."""
    declared = getattr(variable, "declaredType", None)
    if variable.type == "Enumeration" and declared is not None:
        return {item.name: int(item.value) for item in declared.items}
    match = _CHOICES.search(variable.description or "") if variable.type == "Integer" else None
    if not match:
        return {}
    pairs = (part.split("=") for part in match.group(1).split(","))
    return {name.strip(): int(number) for number, name in pairs}


def describe_choices(named: dict[str, int]) -> str:
    """"0 = linear, 1 = nonlinear"."""
    return ", ".join(f"{number} = {name}" for name, number in named.items())


def value_range(variable: Any) -> tuple[float | None, float | None]:
    """(min, max) of a Real or Integer variable, from it or its declared type (None: open)."""
    declared = getattr(variable, "declaredType", None)
    bounds = []
    for key in ("min", "max"):
        bound = getattr(variable, key, None)
        if bound is None and declared is not None:
            bound = getattr(declared, key, None)
        bounds.append(None if bound is None else float(bound))
    return bounds[0], bounds[1]


def checked_value(variable: Any, given: Any, where: str) -> Any:
    """``given`` (text, or a TOML/CSV value) as a value of the FMI variable, checked
    against its type, range and choices; ``where`` names the variable in the error."""
    named = choices(variable)
    if named:
        return choice_value(named, given, where)
    try:
        value = _typed(variable.type, given)
    except (TypeError, ValueError):
        raise ValueCheckError(f"{where}: {given!r} is not a valid {variable.type} value"
                              ) from None
    if variable.type in ("Real", "Integer"):  # the wording of `cosim.sweep.check_study`
        low, high = value_range(variable)
        unit = f" {variable.unit}" if getattr(variable, "unit", None) else ""
        if low is not None and value < low:
            raise ValueCheckError(f"{where}: {given!r} is below its minimum {low:g}{unit}")
        if high is not None and value > high:
            raise ValueCheckError(f"{where}: {given!r} is above its maximum {high:g}{unit}")
    return value


def _typed(type_: str, given: Any) -> Any:
    if type_ == "Real":
        value = float(given)
        if isinstance(given, bool) or not math.isfinite(value):
            raise ValueError(given)
        return value
    if type_ == "Integer":
        if isinstance(given, bool) or (isinstance(given, float) and not given.is_integer()):
            raise ValueError(given)
        return int(given)
    if type_ == "Boolean":
        if isinstance(given, bool):
            return given
        lowered = str(given).strip().lower()
        if lowered in ("true", "1", "1.0", "false", "0", "0.0"):
            return lowered in ("true", "1", "1.0")
        raise ValueError(given)
    return str(given)


def choice_value(named: dict[str, int], given: Any, where: str) -> int:
    """The number of a choice given by its name or its number."""
    text = str(given).strip()
    if text in named:
        return named[text]
    try:
        number = float(text) if not isinstance(given, bool) else math.nan
    except ValueError:
        number = math.nan
    if number in named.values():
        return int(number)
    raise ValueCheckError(f"{where}: {given!r} is not one of its choices "
                          f"{describe_choices(named)}")


def check_sampling(components: dict[str, Any], starts: dict[str, dict[str, Any]],
                   step: float) -> None:
    """Each sampled component's sample time (its value to be set, else its start value)
    is a whole multiple of the communication ``step`` (s), as it requires."""
    for name, component in components.items():
        parameter = SAMPLED.get(component.description.modelName)
        if parameter is None or parameter not in component.variables:
            continue
        sample = starts.get(name, {}).get(parameter, component.variables[parameter].start)
        check_sample_time(f"{name}.{parameter}", float(sample), step)


def check_sample_time(name: str, sample: float, step: float) -> None:
    """``sample`` (s) of the sample-time parameter ``name`` is n >= 1 whole ``step``s."""
    ratio = sample / step
    n = round(ratio) if math.isfinite(ratio) else 0
    if n < 1 or abs(ratio - n) > SAMPLE_TOLERANCE * ratio:
        raise ValueCheckError(f"{name} = {sample:g} s is not a whole multiple of the "
                              f"communication step {step:g} s (it samples every n-th step, "
                              f"n >= 1)")
