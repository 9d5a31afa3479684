"""The plant's interface: one table of variables .

The same table names the pure-Python `Plant`'s inputs and outputs and drives the
FMU adapter and its modelDescription. Index i = 1..4 is the corner convention of
`transforms` (front-left, front-right, rear-right, rear-left).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from .parameters import PlantParameters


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


def _corners(stem: str, causality: str, type_: str, unit: str, text: str,
             start: Any = None) -> list[Variable]:
    names = ("front-left", "front-right", "rear-right", "rear-left")
    return [Variable(f"{stem}[{i}]", causality, type_, unit, f"{text}, corner {i} ({where})",
                     start) for i, where in enumerate(names, start=1)]


DOFS = ("x", "y", "z", "alpha", "beta", "gamma", "delta")
DOF_UNITS = ("m", "m", "m", "rad", "rad", "rad", "rad")
DOF_TEXT = ("feed position", "lateral position", "vertical position (down, = mean gap "
            "deviation)", "roll about x", "pitch about y", "yaw about z",
            "torsion of the frame (front relative to rear half)")

INPUTS: list[Variable] = [
    *_corners("u_lev", "input", "Real", "V", "converter command of the levitation magnet (eq. 10)",
              0.0),
    *_corners("u_prop", "input", "Real", "V", "converter command of the linear drive", 0.0),
    *[Variable(v.name, v.causality, v.type, v.unit, v.description, v.start, 0, 5)
      for v in _corners("comm", "input", "Integer", "",
                        "commutation advance 0..5 (sectors) of the drive electronics, which "
                        "switch the phase pair at every light-barrier edge (0: the pair of "
                        "the sector)", 0)],
    # 200 kg: at the converters' 10 A limit the magnets carry about 290 kg at 3 mm
    Variable("payload_mass", "input", "Real", "kg", "mass of the load on the platform", 0.0,
             0.0, 200.0),
    # +-5 m: half the largest magnet spacing the parameters allow; the platform's own
    # edges are checked against the spacings at each step
    Variable("payload_x", "input", "Real", "m", "load position forward of the centre", 0.0,
             -5.0, 5.0),
    Variable("payload_y", "input", "Real", "m", "load position right of the centre", 0.0,
             -5.0, 5.0),
]

REAL_OUTPUTS: list[Variable] = [
    *_corners("d_meas", "output", "Real", "m", "gap sensor reading incl. noise and rail-joint "
              "error"),
    *_corners("i_meas", "output", "Real", "A", "coil current reported by the converter"),
    Variable("x_meas", "output", "Real", "m", "optical incremental position (1 cm steps)"),
    Variable("x_edge_age", "output", "Real", "s", "time since the newest edge of the "
             "incremental position (its capture timer)"),
    *_corners("d", "output", "Real", "m", "true air gap"),
    *[Variable(n, "output", "Real", u, t) for n, u, t in zip(DOFS, DOF_UNITS, DOF_TEXT)],
    *[Variable(f"v_{n}", "output", "Real", f"{u}/s", f"rate of {n}")
      for n, u in zip(DOFS, DOF_UNITS)],
    *_corners("F_mag", "output", "Real", "N", "levitation magnet force (attraction)"),
    Variable("F_prop", "output", "Real", "N", "net thrust of the four drives incl. cogging"),
    Variable("F_prop_avg", "output", "Real", "N", "net thrust averaged over the last step "
             "(free of the aliasing of the 1 cm ripple)"),
    Variable("F_drag", "output", "Real", "N", "iron-loss drag F = P_fe/v"),
    Variable("P_cu_lev", "output", "Real", "W", "copper loss of the levitation coils"),
    Variable("P_electronics", "output", "Real", "W", "static levitation electronics"),
    Variable("P_lev", "output", "Real", "W", "levitation input power (electronics + coils, "
             "Fig. 9)"),
    Variable("P_fe_lev", "output", "Real", "W", "iron (eddy-current) loss of the magnets"),
    Variable("P_cu_prop", "output", "Real", "W", "copper loss of the drives"),
    Variable("P_fe_prop", "output", "Real", "W", "iron loss of the drives"),
    Variable("P_periphery", "output", "Real", "W", "electronic periphery"),
    Variable("P_total", "output", "Real", "W", "total power consumption"),
]
INTEGER_OUTPUTS: list[Variable] = _corners("sector", "output", "Integer", "",
                                           "light-barrier sector 0..5 of the drive")
BOOLEAN_OUTPUTS: list[Variable] = [
    Variable("contact", "output", "Boolean", "", "a corner touches the rail or rests on its skid")]
OUTPUTS = REAL_OUTPUTS + INTEGER_OUTPUTS + BOOLEAN_OUTPUTS

INITIAL_CONDITIONS = ("levitating", "skids")


def choice(name: str, description: str, choices: tuple[str, ...], default: str) -> Variable:
    """An Integer parameter selecting one of ``choices`` by index, the values documented."""
    listed = ", ".join(f"{i} = {c}" for i, c in enumerate(choices))
    return Variable(name, "parameter", "Integer", "", f"{description} ({listed})",
                    choices.index(default), 0, len(choices) - 1, choices)


def parameter_variables(defaults: PlantParameters = PlantParameters()) -> list[Variable]:
    """Every field of the parameter record, plus the initial condition."""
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
    out.append(choice("initial_condition", "the state at initialization: at the operating point "
                      "or resting on the skids", INITIAL_CONDITIONS, "levitating"))
    out.append(Variable("initial_x", "parameter", "Real", "m", "initial feed position", 0.0,
                        -1e4, 1e4))
    out.append(Variable("initial_speed", "parameter", "Real", "m/s", "initial feed speed "
                        "(the conveyor runs up to 10 m/s, paper VI.B)", 0.0, -20.0, 20.0))
    return out
