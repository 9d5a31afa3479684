"""The master: time grid, initialization, both algorithms against the pure-Python twin,
status handling with partial results, and configuration errors before anything runs."""
import numpy as np
import pytest

from cosim.master import ConfigurationError, simulate
from cosim.scenario import load_scenario
from cosim.system import load_system
from verification.twin import run
from tests.cosim.conftest import LOAD_OFF_THE_PLATFORM, write_scenario

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

STEP = """
description = "short z step"
stop_time = 0.3
step = 0.001
algorithm = "{algorithm}"
[parameters]
"controller.prop_on" = false
[[inputs]]
variable = "controller.z_ref"
time = [0.0, 0.1]
value = [0.0, 0.001]
"""
RECORD = ["plant.z", "plant.d[1]", "plant.d[4]", "plant.i_meas[2]", "controller.u_lev[3]"]


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_cosimulation_equals_the_pure_python_twin(product_system, tmp_path, algorithm) -> None:
    """Same equations, same wiring: the FMUs under our master reproduce the twin loop."""
    scenario = load_scenario(write_scenario(tmp_path, "s", STEP.format(algorithm=algorithm)))
    result = simulate(load_system(product_system), scenario, record=RECORD)
    assert result.completed
    twin = run(0.3, lambda t: {"prop_on": False, "z_ref": 1e-3 if t >= 0.1 - 1e-12 else 0.0},
               algorithm=algorithm, controller_params=None)
    for name, key in (("plant.z", "z"), ("plant.d[1]", "d[1]"), ("plant.d[4]", "d[4]"),
                      ("plant.i_meas[2]", "i_meas[2]"), ("controller.u_lev[3]", "u_lev[3]")):
        np.testing.assert_allclose(result.column(name), twin[key], rtol=1e-12, atol=1e-15,
                                   err_msg=name)
    assert result.column("plant.z")[-1] > 0.9e-3  # the step happened


def test_time_is_an_integer_step_counter_with_a_row_at_start(product_system, tmp_path) -> None:
    text = STEP.format(algorithm="jacobi").replace("stop_time = 0.3", "stop_time = 0.03") \
        .replace("step = 0.001", "step = 0.0001")
    scenario = load_scenario(write_scenario(tmp_path, "s", text))
    result = simulate(load_system(product_system), scenario, record=["plant.z"])
    t = result.column("time")
    assert len(t) == 301 and t[0] == 0.0 and t[-1] == 0.03
    np.testing.assert_array_equal(t[:-1], np.arange(300) * (0.03 / 300))


def test_initial_outputs_reach_the_inputs_before_the_first_step(product_system, tmp_path) -> None:
    """The plant starts levitating with static coil currents; the controller's first
    command (row 0) already holds them, so the first step is bumpless."""
    scenario = load_scenario(write_scenario(tmp_path, "s", STEP.format(algorithm="gauss-seidel")))
    result = simulate(load_system(product_system), scenario,
                      record=["plant.i_meas[2]", "controller.u_lev[2]"],
                      overrides={"plant.gap_noise_std": "0"})
    i0, u0 = result.data[0, 1], result.data[0, 2]
    assert abs(i0) > 0.1 and u0 == pytest.approx(i0, rel=1e-9)  # K = 1 A/V


def test_fmu_failure_stops_at_the_last_good_time_with_partial_results(product_system,
                                                                      tmp_path) -> None:
    text = STEP.format(algorithm="gauss-seidel") + LOAD_OFF_THE_PLATFORM
    scenario = load_scenario(write_scenario(tmp_path, "s", text))
    result = simulate(load_system(product_system), scenario, record=["plant.z"])
    assert result.status == "discard"
    assert "plant: fmi2DoStep returned discard at t=0.05 s" in result.message
    assert "off the platform" in result.message  # the FMU's own log line
    assert result.column("time")[-1] == pytest.approx(0.05)
    assert len(result.data) == 51 and np.isfinite(result.data).all()
    assert result.metadata["reached_time"] == pytest.approx(0.05)


@pytest.mark.parametrize("kwargs, message", [
    ({"step": 0.0007}, "does not divide the run"),
    ({"stop_time": -1.0}, "must lie after the start time"),
    ({"overrides": {"plant.body_mas": "3"}}, "plant has no variable 'body_mas'"),
    ({"overrides": {"plant.body_mass": "heavy"}}, "'heavy' is not a valid Real value"),
    ({"overrides": {"plant.z": "0"}}, "plant.z is a output; only parameters and inputs"),
    ({"overrides": {"tram.body_mass": "3"}}, "is not 'component.variable' of the system"),
    ({"overrides": {"controller.delay_steps": "1.5"}}, "not a valid Integer value"),
    ({"algorithm": "newton"}, "algorithm must be one of"),
    ({"record": ["plant.u_lev[1]"]}, "must be a numeric output"),
])
def test_configuration_errors_are_named_before_anything_runs(product_system, tmp_path,
                                                             kwargs: dict, message: str) -> None:
    scenario = load_scenario(write_scenario(tmp_path, "s", STEP.format(algorithm="jacobi")))
    with pytest.raises(ConfigurationError, match=message):
        simulate(load_system(product_system), scenario, **kwargs)


def test_scenario_input_on_a_connected_input_is_refused(product_system, tmp_path) -> None:
    text = STEP.format(algorithm="jacobi") + """
[[inputs]]
variable = "controller.d_meas[1]"
time = [0.0]
value = [0.003]
"""
    with pytest.raises(ConfigurationError, match="already fed by a connection"):
        simulate(load_system(product_system), load_scenario(write_scenario(tmp_path, "s", text)))


def test_missing_and_corrupt_fmus_are_configuration_errors(system_copy, tmp_path) -> None:
    scenario = load_scenario(write_scenario(tmp_path, "s", STEP.format(algorithm="jacobi")))
    folder = system_copy(('source="resources/MaglevPlant.fmu"', 'source="resources/Gone.fmu"'))
    with pytest.raises(ConfigurationError, match="no FMU at .*Gone.fmu"):
        simulate(load_system(folder), scenario)

def test_a_corrupt_fmu_is_a_configuration_error(system_copy, tmp_path) -> None:
    scenario = load_scenario(write_scenario(tmp_path, "s", STEP.format(algorithm="jacobi")))
    corrupt = tmp_path / "corrupt.fmu"
    corrupt.write_bytes(b"not a zip file")
    folder = system_copy(fmus={"MaglevController.fmu": corrupt})
    with pytest.raises(ConfigurationError, match="is not a readable FMU"):
        simulate(load_system(folder), scenario)
