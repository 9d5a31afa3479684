"""Input CSVs and SSP parameter sets (`cosim.inputs`): read as FMPy and the SSP standard
write them, refused with the file, line and variable when malformed; a run with them is
bitwise the run of the equivalent scenario TOML."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import cosim
from cosim.inputs import (InputFileError, read_input_file, read_parameter_file,
                          resolved)
from cosim.master import simulate
from cosim.scenario import load_scenario
from cosim.system import load_system
from tests.cosim.conftest import write_scenario

SSV_HEAD = ('<?xml version="1.0" encoding="UTF-8"?>\n<ssv:ParameterSet version="1.0" '
            'name="set" xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">'
            '\n<ssv:Parameters>\n')
SSV_TAIL = "</ssv:Parameters>\n</ssv:ParameterSet>\n"


def ssv(tmp_path, *parameters: str) -> str:
    path = tmp_path / "set.ssv"
    path.write_text(SSV_HEAD + "\n".join(parameters) + "\n" + SSV_TAIL)
    return str(path)


def test_an_input_csv_as_fmpy_writes_it_becomes_tables(tmp_path) -> None:
    path = tmp_path / "signals.csv"
    path.write_text('"time","controller.z_ref","controller.zero_power"\n'
                    "0,0,false\n0.2,0,false\n0.2,0.001,true\n")
    z_ref, zero_power = read_input_file(path)
    assert z_ref.variable == "controller.z_ref" and z_ref.time == (0.0, 0.2, 0.2)
    assert z_ref.value == (0.0, 0.0, 0.001) and zero_power.value == (False, False, True)
    assert z_ref.interpolation == "auto"  # linear or held by the variable, as in FMPy


def test_a_continuous_real_is_interpolated_others_held_and_a_repeated_time_steps(
        tmp_path) -> None:
    path = tmp_path / "signals.csv"
    path.write_text("time,controller.z_ref,controller.zero_power\n"
                    "0,0,0\n0.1,0.001,1\n0.2,0.001,1\n0.2,0.002,0\n")
    z_ref, zero_power = read_input_file(path)
    real = resolved(z_ref, SimpleNamespace(type="Real", variability="continuous"))
    boolean = resolved(zero_power, SimpleNamespace(type="Boolean", variability="discrete"))
    assert (real.interpolation, boolean.interpolation) == ("linear", "hold")
    assert real.at(0.05) == pytest.approx(0.0005) and real.at(0.15) == 0.001
    assert real.at(0.2) == real.at(0.3) == 0.002  # the row after the repeated time holds
    assert boolean.at(0.05) == 0 and boolean.at(0.1) == 1 and boolean.at(0.2) == 0


@pytest.mark.parametrize("text, match", [
    ("t,plant.payload_mass\n0,1\n", r"signals.csv line 1: the first column must be 'time'"),
    ("time,payload_mass\n0,1\n", r"line 1: column 'payload_mass' must be a unique "
                                 r"'component.variable'"),
    ("time,plant.payload_mass\n0,1\n0.5,heavy\n",
     r"signals.csv line 3, plant.payload_mass: 'heavy' is not a finite number"),
    ("time,plant.payload_mass\n0,1\n0.5,nan\n", r"line 3, plant.payload_mass: 'nan'"),
    ("time,plant.payload_mass\n0,1\n0.5\n", r"line 3: 1 values for 2 columns"),
    ("time,plant.payload_mass\n0.5,1\n0.2,1\n", r"line 3: time 0.2 lies before 0.5"),
    ("time,plant.payload_mass\n", r"signals.csv: no rows after the header"),
])
def test_a_malformed_input_csv_is_named_with_file_line_and_variable(tmp_path, text: str,
                                                                    match: str) -> None:
    path = tmp_path / "signals.csv"
    path.write_text(text)
    with pytest.raises(InputFileError, match=match):
        read_input_file(path)


def test_a_parameter_set_is_read_with_types_and_lines(tmp_path) -> None:
    path = ssv(tmp_path, '<ssv:Parameter name="plant.body_mass"><ssv:Real value="45" unit="kg"/>'
               '</ssv:Parameter>',
               '<ssv:Parameter name="plant.magnet_model"><ssv:Integer value="1"/></ssv:Parameter>')
    mass, model = read_parameter_file(path)
    assert (mass.name, mass.type, mass.value) == ("plant.body_mass", "Real", "45")
    assert (model.type, model.value) == ("Integer", "1")
    assert mass.where.endswith("set.ssv line 4") and model.where.endswith("set.ssv line 5")


@pytest.mark.parametrize("parameters, match", [
    (['<ssv:Parameter name="plant.body_mass"><ssv:Real value="45"/>'],
     r"set.ssv line 5: not well-formed XML"),
    (['<ssv:Parameter name="body_mass"><ssv:Real value="45"/></ssv:Parameter>'],
     r"set.ssv line 4: parameter name 'body_mass' must be 'component.variable'"),
    (['<ssv:Parameter name="plant.body_mass"><ssv:Real/></ssv:Parameter>'],
     r"set.ssv line 4: not a valid SSP 1.0 parameter set .*value"),
    (['<ssv:Parameter name="plant.body_mass"><ssv:Real value="1"/></ssv:Parameter>',
      '<ssv:Parameter name="plant.body_mass"><ssv:Real value="2"/></ssv:Parameter>'],
     r"set.ssv line 4: plant.body_mass is given more than once"),
])
def test_a_malformed_parameter_set_is_named_with_file_line_and_variable(
        tmp_path, parameters: list, match: str) -> None:
    with pytest.raises(InputFileError, match=match):
        read_parameter_file(ssv(tmp_path, *parameters))


def test_a_parameter_set_expands_no_entity_and_reads_no_other_file(tmp_path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("42")
    path = tmp_path / "set.ssv"
    path.write_text(f'<?xml version="1.0"?>\n<!DOCTYPE s [<!ENTITY e SYSTEM "{secret}">]>\n'
                    + SSV_HEAD.partition("\n")[2] + '<ssv:Parameter name="plant.body_mass">'
                    '<ssv:Real value="&e;"/></ssv:Parameter>\n' + SSV_TAIL)
    try:
        (parameter,) = read_parameter_file(path)
    except InputFileError:
        return  # refused: as good
    assert "42" not in parameter.value


def test_a_file_above_the_size_limit_is_refused_unread(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr("cosim.inputs.MAX_BYTES", 10)
    path = tmp_path / "signals.csv"
    path.write_text("time,plant.payload_mass\n0,1\n")
    with pytest.raises(InputFileError, match="signals.csv: larger than"):
        read_input_file(path)


def test_a_scenario_names_its_files_relative_to_itself(tmp_path) -> None:
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "signals.csv").write_text("time,controller.z_ref\n0,0\n")
    ssv(tmp_path / "data", '<ssv:Parameter name="plant.body_mass"><ssv:Real value="45"/>'
        '</ssv:Parameter>')
    path = write_scenario(tmp_path, "s", 'stop_time = 0.1\nstep = 0.001\n'
                          'input_file = "data/signals.csv"\nparameters_file = "data/set.ssv"\n')
    scenario = load_scenario(path)
    assert scenario.input_file == (tmp_path / "data" / "signals.csv").resolve()
    assert [t.variable for t in scenario.inputs] == ["controller.z_ref"]
    assert [p.name for p in scenario.file_parameters] == ["plant.body_mass"]


TOML = """
description = "as TOML"
stop_time = 0.3
step = 0.001
[parameters]
"controller.prop_on" = false
"plant.body_mass" = 45.0
"plant.magnet_model" = 1
[[inputs]]
variable = "controller.z_ref"
time = [0.0, 0.1, 0.2]
value = [0.0, 0.0005, 0.0005]
interpolation = "linear"
[[inputs]]
variable = "controller.zero_power"
time = [0.0, 0.15]
value = [false, true]
"""
CSV = ("time,controller.z_ref,controller.zero_power\n"
       "0.0,0.0,false\n0.1,0.0005,false\n0.15,0.0005,true\n0.2,0.0005,true\n")
SSV_SET = ('<ssv:Parameter name="plant.body_mass"><ssv:Real value="45.0"/></ssv:Parameter>',
           '<ssv:Parameter name="plant.magnet_model"><ssv:Enumeration value="nonlinear"/>'
           '</ssv:Parameter>')


@pytest.mark.slow  # FMUs
def test_an_input_csv_and_a_parameter_set_change_a_run_as_the_toml_does(product_system,
                                                                        tmp_path) -> None:
    """z_ref linear (a continuous Real: interpolated, as FMPy does), zero_power held (a
    Boolean), the mass and the magnet model from the .ssv: the same bits as the TOML."""
    system = load_system(product_system)
    as_toml = simulate(system, load_scenario(write_scenario(tmp_path, "toml", TOML)))
    (tmp_path / "signals.csv").write_text(CSV)
    bare = TOML.split("[[inputs]]")[0].replace('"plant.body_mass" = 45.0\n"plant.magnet_model"'
                                               ' = 1\n', "")
    scenario = load_scenario(write_scenario(tmp_path, "files", bare)).with_files(
        tmp_path / "signals.csv", ssv(tmp_path, *SSV_SET))
    with_files = simulate(system, scenario)
    assert with_files.metadata["input_file"] == str(tmp_path / "signals.csv")
    assert with_files.metadata["parameters_file"] == str(tmp_path / "set.ssv")
    assert as_toml.completed and with_files.completed
    assert as_toml.names == with_files.names
    np.testing.assert_array_equal(as_toml.data, with_files.data)
    plain = simulate(system, load_scenario(write_scenario(tmp_path, "plain", bare)))
    assert not np.array_equal(plain.data, as_toml.data)  # the files did change the run
    from_api = cosim.run(write_scenario(tmp_path, "api", bare), system=system,
                         input_file=tmp_path / "signals.csv", parameters_file=tmp_path / "set.ssv")
    assert from_api.metadata["parameters_file"] == str(tmp_path / "set.ssv")
    for index, name in enumerate(as_toml.names):
        np.testing.assert_array_equal(as_toml.data[:, index], from_api.column(name), name)
