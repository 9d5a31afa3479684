"""The controller's interface: one table of variables."""
from __future__ import annotations

from maglev_interface import Variable, record_variables
from maglev_interface import corners as _corners

from .parameters import ControllerParameters

INPUTS: list[Variable] = [
    *_corners("d_meas", "input", "Real", "m", "measured air gap", 3e-3),
    *_corners("i_meas", "input", "Real", "A", "measured coil current", 0.0),
    Variable("x_meas", "input", "Real", "m", "incremental feed position (1 cm steps)", 0.0),
    Variable("x_edge_age", "input", "Real", "s", "time since the newest edge of the "
             "incremental position (its capture timer)", 0.0, 0.0),
    Variable("z_ref", "input", "Real", "m", "reference of z (down, = mean gap deviation)", 0.0),
    Variable("alpha_ref", "input", "Real", "rad", "reference of the roll alpha", 0.0),
    Variable("beta_ref", "input", "Real", "rad", "reference of the pitch beta", 0.0),
    Variable("delta_ref", "input", "Real", "rad", "reference of the torsion delta", 0.0),
    Variable("x_ref", "input", "Real", "m", "feed position reference (quantized to 6 cm)", 0.0),
    Variable("lev_on", "input", "Boolean", "", "levitation on", True),
    Variable("prop_on", "input", "Boolean", "", "propulsion on", True),
    Variable("zero_power", "input", "Boolean", "", "zero-power mode: integral on coil "
             "current instead of gap (VI.B)", False),
]

OUTPUTS: list[Variable] = [
    *_corners("u_lev", "output", "Real", "V", "converter command of the levitation magnet"),
    *_corners("u_prop", "output", "Real", "V", "converter command of the linear drive"),
    *_corners("comm", "output", "Integer", "", "commutation advance 0..5 (sectors) for the "
              "drive electronics (0: the phase pair of the light barrier's sector)"),
    Variable("z_est", "output", "Real", "m", "estimated z"),
    Variable("alpha_est", "output", "Real", "rad", "estimated roll"),
    Variable("beta_est", "output", "Real", "rad", "estimated pitch"),
    Variable("delta_est", "output", "Real", "rad", "estimated torsion"),
    Variable("x_est", "output", "Real", "m", "estimated feed position"),
    Variable("v_x_est", "output", "Real", "m/s", "estimated feed speed"),
    Variable("x_target", "output", "Real", "m", "target: rest position nearest x_ref"),
    Variable("fault", "output", "Boolean", "", "an input was invalid or the vehicle was "
             "landed after a persistent sensor fault"),
    Variable("fault_message", "output", "String", "", "what the fault is ('' without fault)"),
]


def parameter_variables(defaults: ControllerParameters = ControllerParameters()
                        ) -> list[Variable]:
    """Every field of the parameter record."""
    return record_variables(defaults)
