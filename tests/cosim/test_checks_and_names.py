"""Values checked against the model descriptions before any FMU runs (`cosim.checks`),
names found (`maglev info`, `cosim.catalog`) and suggested for a typo."""
from __future__ import annotations

import json

import numpy as np
import pytest
from fmpy import read_model_description

from cosim import cli
from cosim.catalog import nearest
from cosim.checks import ValueCheckError, check_sampling, checked_value, choices
from cosim.master import simulate
from cosim.wiring import ConfigurationError
from cosim.results import load_result
from cosim.scenario import load_scenario
from cosim.system import load_system
from tests.cosim.conftest import write_scenario
from tests.cosim.test_cli import SHORT, maglev


@pytest.fixture
def plant(product_system) -> dict:
    path = product_system / "resources" / "MaglevPlant.fmu"
    return {v.name: v for v in read_model_description(str(path)).modelVariables}


def test_an_integer_choice_takes_its_names_and_lists_only_them(plant) -> None:
    magnet_model = plant["magnet_model"]
    assert choices(magnet_model) == {"linear": 0, "nonlinear": 1}
    assert checked_value(magnet_model, "nonlinear", "m") == 1
    assert checked_value(magnet_model, "0", "m") == 0
    with pytest.raises(ValueCheckError, match="^m: '3' is not one of its choices 0 = linear, "
                                              "1 = nonlinear$"):
        checked_value(magnet_model, "3", "m")


@pytest.mark.parametrize("name, value, match", [
    ("payload_mass", "1e9", "is above its maximum 200 kg"),
    ("payload_mass", -1.0, "is below its minimum 0 kg"),
    ("body_mass", "heavy", "'heavy' is not a valid Real value"),
    ("body_mass", "inf", "'inf' is not a valid Real value"),
    ("sensor_seed", 1.5, "1.5 is not a valid Integer value"),
])
def test_a_value_outside_the_type_or_range_is_named(plant, name, value, match) -> None:
    with pytest.raises(ValueCheckError, match=f"^plant.{name}: .*{match}"):
        checked_value(plant[name], value, f"plant.{name}")


def test_the_sample_time_must_be_a_whole_multiple_of_the_step(product_system) -> None:
    class Controller:  # what check_sampling reads of a component: no instance
        description = read_model_description(
            str(product_system / "resources" / "MaglevController.fmu"))
        variables = {v.name: v for v in description.modelVariables}
    components = {"controller": Controller()}
    check_sampling(components, {"controller": {}}, 0.001)  # its start value, 1 ms
    check_sampling(components, {"controller": {"Ts": 0.003}}, 0.001)
    check_sampling(components, {"controller": {"Ts": 0.001}}, 0.001 / 3 * 3)
    for ts, step in ((0.0015, 0.001), (0.001, 0.0004), (0.0005, 0.001)):
        with pytest.raises(ValueCheckError, match=f"controller.Ts = {ts:g} s is not a whole "
                                                  f"multiple of the communication step"):
            check_sampling(components, {"controller": {"Ts": ts}}, step)


@pytest.mark.parametrize("typo, expected", [
    ("plant.mass", "plant.body_mass"), ("plant.body_mas", "plant.body_mass"), ("z", "plant.z"),
    ("plnt.z_ref", "controller.z_ref"), ("plant.Ts", "controller.Ts"),
])
def test_a_typo_gets_the_nearest_names(plant, typo, expected) -> None:
    known = [f"plant.{name}" for name in plant] + ["controller.z_ref", "controller.Ts"]
    assert expected in nearest(typo, known)


def test_info_lists_a_components_matching_variables_with_unit_and_range(product_system,
                                                                        capsys) -> None:
    assert cli.main(["info", "plant", "body"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:6] == ["name", "causality", "type", "unit", "range", "start"]
    (mass,) = [line for line in lines if line.startswith("plant.body_mass ")]
    assert mass.split()[1:6] == ["parameter", "Real", "kg", "[0,", "10000]"]
    assert all(line.startswith("plant.") for line in lines[1:])
    assert cli.main(["info", "plant", "magnet_model"]) == 0
    assert "0 = linear, 1 = nonlinear" in capsys.readouterr().out


def test_info_of_an_unknown_name_exits_2_with_a_suggestion(product_system, capsys) -> None:
    assert cli.main(["info", "plnt"]) == 2
    assert "did you mean 'plant'" in capsys.readouterr().err
    assert cli.main(["info", "plant", "no-such-thing"]) == 2
    assert "no variable of plant matches 'no-such-thing'" in capsys.readouterr().err


def test_an_unknown_scenario_gets_a_suggestion(capsys) -> None:
    assert cli.main(["run", "z-stpe"]) == 2
    assert "did you mean 'z-step'" in capsys.readouterr().err


BAD_CSV = "time,plant.payload_mass\n0,0\n0.05,1e9\n"
BAD_SSV = ('<?xml version="1.0"?>\n<ssv:ParameterSet version="1.0" name="s" xmlns:ssv='
           '"http://ssp-standard.org/SSP1/SystemStructureParameterValues"><ssv:Parameters>\n'
           '<ssv:Parameter name="plant.magnet_model"><ssv:Integer value="3"/></ssv:Parameter>\n'
           '</ssv:Parameters></ssv:ParameterSet>\n')


@pytest.mark.slow  # other processes, FMUs loaded
@pytest.mark.parametrize("args, message", [
    (["--param", "plant.magnet_model=3"],
     "override plant.magnet_model: '3' is not one of its choices 0 = linear, 1 = nonlinear"),
    (["--param", "plant.payload_mass=1e9"],
     "override plant.payload_mass: '1e9' is above its maximum 200 kg"),
    (["--param", "controller.Ts=0.0015"],
     "controller.Ts = 0.0015 s is not a whole multiple of the communication step 0.001 s"),
    (["--step", "0.0004"], "controller.Ts = 0.001 s is not a whole multiple of the "
                           "communication step 0.0004 s"),
    (["--input-file", "{csv}"], "signals.csv line 3, plant.payload_mass: 1000000000.0 is above "
                                "its maximum 200 kg"),
    (["--parameters", "{ssv}"], "set.ssv line 3: plant.magnet_model: '3' is not one of its "
                                "choices"),
    (["--param", "plant.mass=3"], "plant has no variable 'mass' (did you mean "),
    (["--record", "plant.zz"], "plant has no variable 'zz' (did you mean 'plant.z'"),
])
def test_values_the_fmus_would_refuse_late_exit_2_before_the_run(product_system, tmp_path, args,
                                                                 message) -> None:
    short = write_scenario(tmp_path, "short", SHORT)
    (tmp_path / "signals.csv").write_text(BAD_CSV)
    (tmp_path / "set.ssv").write_text(BAD_SSV)
    out = tmp_path / "out"
    done = maglev("run", short, "--out", out, "--stop", "0.2",
                  *[a.format(csv=tmp_path / "signals.csv", ssv=tmp_path / "set.ssv")
                    for a in args])
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert not out.exists()


@pytest.mark.slow  # FMUs
def test_a_choice_by_name_runs_as_its_number(product_system, tmp_path) -> None:
    system = load_system(product_system)
    scenario = load_scenario(write_scenario(tmp_path, "short", SHORT))
    by_name = simulate(system, scenario, stop_time=0.05,
                       overrides={"plant.magnet_model": "nonlinear"})
    by_number = simulate(system, scenario, stop_time=0.05, overrides={"plant.magnet_model": 1})
    linear = simulate(system, scenario, stop_time=0.05)
    assert by_name.completed
    np.testing.assert_array_equal(by_name.data, by_number.data)
    assert not np.array_equal(by_name.data, linear.data)


@pytest.mark.slow  # other processes, FMUs
def test_run_plot_and_record_replace_the_scenarios_output(product_system, tmp_path) -> None:
    short = write_scenario(tmp_path, "short", SHORT)
    out = tmp_path / "out"
    done = maglev("run", short, "--out", out, "--record", "plant.x,plant.z",
                  "--plot", "plant.alpha", "--plot", "plant.z")
    assert done.returncode == 0, done.stderr
    result = load_result(out / "short.csv")
    assert list(result.names) == ["time", "plant.x", "plant.z", "plant.alpha"]
    assert json.loads((out / "short.json").read_text())["plot"] == ["plant.alpha", "plant.z"]
    assert (out / "short.png").is_file()
    typo = maglev("plot", out / "short.csv", "--variables", "z", "--out", tmp_path / "p.png")
    assert typo.returncode == 2 and "did you mean 'plant.z'" in typo.stderr, typo.stderr


@pytest.mark.slow  # FMUs loaded
def test_a_parameter_file_value_of_another_type_is_refused(product_system, tmp_path) -> None:
    (tmp_path / "set.ssv").write_text(BAD_SSV.replace('<ssv:Integer value="3"/>',
                                                      '<ssv:Real value="1"/>'))
    scenario = load_scenario(write_scenario(tmp_path, "short", SHORT)).with_files(
        parameters_file=tmp_path / "set.ssv")
    with pytest.raises(ConfigurationError, match=r"set.ssv line 3: plant.magnet_model: "
                                                 r"ssv:Real given for the Integer variable"):
        simulate(load_system(product_system), scenario, stop_time=0.05)


@pytest.mark.slow  # FMUs loaded
def test_a_parameter_file_unit_must_be_the_variables(product_system, tmp_path) -> None:
    (tmp_path / "set.ssv").write_text(BAD_SSV.replace("magnet_model", "body_mass").replace(
        '<ssv:Integer value="3"/>', '<ssv:Real value="40000" unit="g"/>'))
    scenario = load_scenario(write_scenario(tmp_path, "short", SHORT)).with_files(
        parameters_file=tmp_path / "set.ssv")
    with pytest.raises(ConfigurationError, match=r"set.ssv line 3: plant.body_mass: unit 'g' "
                                                 r"given, the variable's is 'kg'"):
        simulate(load_system(product_system), scenario, stop_time=0.05)


@pytest.mark.slow  # FMUs loaded
def test_the_api_refuses_a_sample_time_off_the_step_as_a_configuration_error(
        product_system, tmp_path) -> None:
    scenario = load_scenario(write_scenario(tmp_path, "short", SHORT))
    with pytest.raises(ConfigurationError, match=r"^controller.Ts = 0.0025 s is not a whole "
                                                 r"multiple of the communication step 0.001 s"):
        simulate(load_system(product_system), scenario, overrides={"controller.Ts": 0.0025})
