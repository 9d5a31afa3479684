"""The design model equals the plant's nominal values; bad parameters are named."""
import math

import numpy as np
import pytest

from controller import ControllerParameterError, ControllerParameters
from controller.design import J_lev_AB
from plant import Payload, PlantParameters
from plant.mechanics import mass_matrix
from plant.transforms import J_lev_AB as plant_J_lev_AB


def test_design_model_defaults_are_the_plant_nominal_values() -> None:
    c, p = ControllerParameters(), PlantParameters()
    centred = p.replace(cog_offset_x=0.0, cog_offset_y=0.0)  # the design ignores the unbalance
    m = mass_matrix(centred, Payload())
    assert c.mass == pytest.approx(m[2, 2])
    assert c.inertia_roll == pytest.approx(m[3, 3])
    assert c.inertia_pitch == pytest.approx(m[4, 4])
    assert c.inertia_torsion == pytest.approx(m[6, 6])
    for name in ("torsion_stiffness", "torsion_damping", "magnet_spacing_lateral",
                 "magnet_spacing_longitudinal", "nominal_gap", "k_theta", "coil_turns",
                 "converter_gain", "coil_time_constant", "electrical_period",
                 "thrust_constant", "rear_drive_ratio", "cogging_fundamental",
                 "cogging_second_harmonic", "drive_turns", "drive_converter_gain",
                 "drive_time_constant", "gap_noise_std"):
        assert getattr(c, name) == pytest.approx(getattr(p, name)), name
    assert c.k_d == pytest.approx(p.k_d)
    assert c.eddy_damping == pytest.approx(p.magnet_eddy_damping)
    np.testing.assert_allclose(J_lev_AB(c), plant_J_lev_AB(p), atol=1e-15)


@pytest.mark.parametrize("name, value, message", [
    ("Ts", 0.0, "Ts must be > 0"),
    ("mass", -100.0, "mass must be > 0"),
    ("coil_turns", math.nan, "coil_turns must be finite"),
    ("k_d", 1e5, "k_d must be negative"),
    ("delay_steps", 2, "delay_steps must be 0 or 1"),
    ("fast_zeta", 1.2, r"fast_zeta must be in \(0, 1\)"),
    ("landing_voltage", 1.0, "landing_voltage must be <= 0"),
])
def test_bad_parameters_are_named(name: str, value: float, message: str) -> None:
    with pytest.raises(ControllerParameterError, match=message):
        ControllerParameters(**{name: value})


def test_unknown_parameter_is_named() -> None:
    with pytest.raises(ControllerParameterError, match="unknown controller parameter.*tss"):
        ControllerParameters().replace(tss=1e-3)
