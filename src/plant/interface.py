"""The plant's interface: one table of variables.

The same table names the pure-Python `Plant`'s inputs and outputs and drives the
FMU adapter and its modelDescription. Index i = 1..4 is the corner convention of
`transforms` (front-left, front-right, rear-right, rear-left).
"""
from __future__ import annotations

from maglev_interface import Variable, choice, record_variables
from maglev_interface import corners as _corners

from .parameters import PlantParameters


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


def parameter_variables(defaults: PlantParameters = PlantParameters()) -> list[Variable]:
    """Every field of the parameter record, plus the initial condition."""
    out = record_variables(defaults)
    out.append(choice("initial_condition", "the state at initialization: at the operating point "
                      "or resting on the skids", INITIAL_CONDITIONS, "levitating"))
    out.append(Variable("initial_x", "parameter", "Real", "m", "initial feed position", 0.0,
                        -1e4, 1e4))
    out.append(Variable("initial_speed", "parameter", "Real", "m/s", "initial feed speed "
                        "(the conveyor runs up to 10 m/s, paper VI.B)", 0.0, -20.0, 20.0))
    return out
