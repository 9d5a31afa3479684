"""What the plant's and the controller's interfaces and parameter records share: one
interface variable (`Variable`), a quantity's variables at the four corners (`corners`),
a parameter field with unit, source and bounds (`param`), the check of a record's fields
against them (`check_fields`) and the record's fields as parameter variables
(`record_variables`). Bundled into both FMUs, beside the model's own package."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

#: corner i = 1..4 (the corner convention of plant.transforms)
CORNERS = ("front-left", "front-right", "rear-right", "rear-left")


@dataclass(frozen=True)
class Variable:
    """One interface variable: FMI name, causality, type, unit, description, start and
    the declared range (modelDescription min/max; values outside are refused). An Integer
    with ``choices`` selects one of those names by its index (FMI tools and SSP masters
    all set Integers; several cannot set Strings)."""

    name: str
    causality: str  # "input", "output" or "parameter"
    type: str  # "Real", "Integer", "Boolean" or "String"
    unit: str
    description: str
    start: Any = None
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] | None = None


def corners(stem: str, causality: str, type_: str, unit: str, text: str,
            start: Any = None) -> list[Variable]:
    """The variables ``stem[1]`` .. ``stem[4]`` of a quantity at each corner."""
    return [Variable(f"{stem}[{i}]", causality, type_, unit, f"{text}, corner {i} ({where})",
                     start) for i, where in enumerate(CORNERS, start=1)]


def param(default: Any, unit: str, source: str, *, minimum: float | None = None,
          exclusive: bool = True, maximum: float | None = None,
          choices: tuple[str, ...] | None = None) -> Any:
    """Dataclass field with unit, source and the bounds checked by `check_fields` (the
    lower one exclusive unless said otherwise, the upper one inclusive); a field with
    ``choices`` takes one of those names (an Integer, their index, in the FMU)."""
    return dataclasses.field(default=default, metadata={
        "unit": unit, "source": source, "minimum": minimum, "exclusive": exclusive,
        "maximum": maximum, "choices": choices})


def check_fields(record: Any, error: type[Exception]) -> None:
    """Raise ``error`` naming the first field of ``record`` (made with `param`) that is
    not one of its choices, not a finite number, or out of its bounds."""
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        choices = f.metadata["choices"]
        if choices is not None:
            if value not in choices:
                raise error(f"{f.name} must be {' or '.join(map(repr, choices))}, got {value!r}")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(f"{f.name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise error(f"{f.name} must be finite, got {value!r}")
        low, high = f.metadata["minimum"], f.metadata["maximum"]
        if low is not None and (value < low or (f.metadata["exclusive"] and value == low)):
            bound = ">" if f.metadata["exclusive"] else ">="
            raise error(f"{f.name} must be {bound} {low} {f.metadata['unit']}, got {value!r}")
        if high is not None and value > high:
            raise error(f"{f.name} must be <= {high} {f.metadata['unit']}, got {value!r}")


def choice(name: str, description: str, choices: tuple[str, ...], default: str) -> Variable:
    """An Integer parameter selecting one of ``choices`` by index, the values documented."""
    listed = ", ".join(f"{i} = {c}" for i, c in enumerate(choices))
    return Variable(name, "parameter", "Integer", "", f"{description} ({listed})",
                    choices.index(default), 0, len(choices) - 1, choices)


def record_variables(defaults: Any) -> list[Variable]:
    """A parameter variable per field of the record ``defaults`` (made with `param`):
    an Integer for an int or a field with choices, else a Real of the field's unit
    ("-" written "1")."""
    out = []
    for f in dataclasses.fields(defaults):
        value, source = getattr(defaults, f.name), f.metadata["source"]
        if f.metadata["choices"] is not None:
            out.append(choice(f.name, source, f.metadata["choices"], value))
            continue
        type_ = "Integer" if isinstance(value, int) else "Real"
        unit = "" if type_ != "Real" else "1" if f.metadata["unit"] == "-" else f.metadata["unit"]
        out.append(Variable(f.name, "parameter", type_, unit, source, value,
                            f.metadata["minimum"], f.metadata["maximum"]))
    return out
