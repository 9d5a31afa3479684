"""The parameter record: units, sources, validation and the shared operating point."""
import dataclasses
import math

import pytest

from plant import ParameterError, PlantParameters
from plant.parameters import describe


def test_every_field_has_unit_and_source() -> None:
    for name, _, unit, source in describe(PlantParameters()):
        assert unit, name
        assert source.startswith(("paper", "estimate", "standard")), name


def test_derived_magnet_constants_match_the_design_estimates() -> None:
    p = PlantParameters()
    # src/plant/README.md: k_d = -2 F0/(d0 + d_pm) = -1.07e5 N/m
    assert p.k_d == pytest.approx(-1.066e5, rel=1e-3)
    assert p.pm_mmf == pytest.approx(2 * 245.25 / 0.16)
    assert 4 * p.magnet_force_nominal == pytest.approx(p.vehicle_mass * p.gravity)
    assert p.position_resolution == pytest.approx(0.01)


def test_unbalanced_mass_is_on_by_default() -> None:
    p = PlantParameters()
    assert p.cog_offset_x != 0.0 and p.cog_offset_y != 0.0


@pytest.mark.parametrize("name, value, message", [
    ("body_mass", -1.0, r"body_mass must be > 0"),
    ("coil_turns", 0.0, r"coil_turns must be > 0"),
    ("k_theta", math.nan, r"k_theta must be finite"),
    ("torsion_stiffness", math.inf, r"torsion_stiffness must be finite"),
    ("magnet_model", "quadratic", r"magnet_model must be 'linear' or 'nonlinear'"),
    ("skid_gap", 2e-3, r"skid_gap .* must exceed nominal_gap"),
])
def test_bad_parameters_are_rejected_by_name(name: str, value: object, message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        PlantParameters(**{name: value})


def test_replace_rejects_unknown_names() -> None:
    with pytest.raises(ParameterError, match="unknown plant parameter.*body_mas"):
        PlantParameters().replace(body_mas=3.0)


def test_record_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        PlantParameters().body_mass = 3.0  # type: ignore[misc]
