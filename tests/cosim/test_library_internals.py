"""The two places our glue relies on library attributes that are not documented API, for
speed: fmpy's FMU2Slave.dll and .component (cosim.fmu's readers, writers and steppers),
and pythonfmu's Fmi2Slave.vars (the value tables our FMU binary serves). fmpy and
pythonfmu are pinned (pyproject.toml); these tests fail first if an upgrade moves them."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
from fmpy import read_model_description

from cosim.fmu import Component

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["MaglevPlant", "MaglevController"])
def test_fast_calls_through_fmpys_dll_equal_fmpys_own_getters_and_setters(
        name: str, product_system: Path) -> None:
    c = Component(product_system / "resources" / f"{name}.fmu", name)
    try:
        c.instantiate()
        assert c._slave.component and callable(c._slave.dll.fmi2DoStep)
        c.setup(0.0, 1.0)
        c.exit_initialization()
        real_inputs = [v for v in c.variables.values()
                       if v.causality == "input" and v.type == "Real"][:4]
        refs = [v.valueReference for v in real_inputs]
        values = [float(v.start) + 0.001 * k for k, v in enumerate(real_inputs)]
        c.writer("Real", refs)(values)
        assert c._slave.getReal(refs) == values
        outputs = [v.valueReference for v in c.variables.values()
                   if v.causality == "output" and v.type == "Real"]
        c.stepper()(0.0, 1e-3)
        assert c.reader("Real", outputs)() == c._slave.getReal(outputs)
    finally:
        c.terminate_and_free()


@pytest.mark.parametrize("name", ["MaglevPlant", "MaglevController"])
def test_pythonfmus_vars_are_the_model_descriptions_value_references(name: str) -> None:
    sys.path.insert(0, str(ROOT / "fmus"))
    try:
        slave = getattr(__import__(name), name)(instance_name="test")
    finally:
        sys.path.remove(str(ROOT / "fmus"))
    described = read_model_description(str(ROOT / "fmus" / f"{name}.fmu"))
    assert len(described.modelVariables) == len(slave.vars) > 20
    for v in described.modelVariables:
        registered = slave.vars[v.valueReference]
        assert (registered.name, type(registered).__name__) == (v.name, v.type)
