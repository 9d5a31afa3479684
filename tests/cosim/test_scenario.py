"""Scenario files: parsing, inheritance, input tables, and errors that name the problem."""
import pytest

from cosim.scenario import InputTable, ScenarioError, list_scenarios, load_scenario
from tests.cosim.conftest import write_scenario


def test_every_shipped_scenario_loads() -> None:
    names = [name for name, _ in list_scenarios()]
    for base in ("liftoff", "z-step", "delta-step", "suitcase", "feed-2m", "cruise-10"):
        assert base in names and f"{base}-nonlinear" in names
    for name in names:
        s = load_scenario(name)
        assert s.description and s.stop_time > 0 and s.plot


def test_nonlinear_variant_inherits_its_base() -> None:
    base, variant = load_scenario("z-step"), load_scenario("z-step-nonlinear")
    assert variant.inputs == base.inputs and variant.stop_time == base.stop_time
    assert variant.parameters == {**base.parameters, "plant.magnet_model": 1}


@pytest.mark.parametrize("interpolation, t, value", [
    ("hold", -1.0, 0.0), ("hold", 0.5, 0.0), ("hold", 1.0, 10.0), ("hold", 1.5, 10.0),
    ("hold", 9.0, 20.0), ("linear", 1.5, 15.0), ("linear", 0.5, 0.0), ("linear", 3.0, 20.0)])
def test_input_tables_hold_or_interpolate(interpolation: str, t: float, value: float) -> None:
    table = InputTable("c.u", (0.0, 1.0, 2.0), (0.0, 10.0, 20.0), interpolation)
    if interpolation == "linear" and t == 0.5:
        value = 5.0
    assert table.at(t) == pytest.approx(value)


@pytest.mark.parametrize("text, message", [
    ("stop_time = 1.0\n", "missing step"),
    ("stop_time = 1.0\nstep = 0.001\nfoo = 1\n", "unknown key.*foo"),
    ("stop_time = -1.0\nstep = 0.001\n", "stop_time must be > 0"),
    ("stop_time = 1.0\nstep = 0.001\nalgorithm = 'newton'\n", "algorithm must be one of"),
    ("stop_time = 1.0\nstep = 0.001\n[[inputs]]\nvariable = 'c.u'\ntime = [0.0, 0.0]\n"
     "value = [1.0, 2.0]\n", "times must increase"),
    ("stop_time = 1.0\nstep = 0.001\n[[inputs]]\nvariable = 'c.u'\ntime = [0.0]\n"
     "value = [1.0, 2.0]\n", "same, non-zero length"),
    ("stop_time = 1.0\nstep = [\n", "not valid TOML"),
])
def test_malformed_scenarios_are_named(tmp_path, text: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_scenario(write_scenario(tmp_path, "bad", text))


def test_unknown_scenario_lists_the_known_ones() -> None:
    with pytest.raises(ScenarioError, match="unknown scenario 'z-stpe'; known: .*z-step"):
        load_scenario("z-stpe")
