"""The compiled step loop (cosim.compiled_steps) against the Python algorithms: the same
FMI calls with the same values, so whole runs are bitwise equal, failures end with the
same status, message and rows, and a Ctrl-C flag stops it before the next step."""
from __future__ import annotations

import _ctypes
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from cosim import compiled_steps
from cosim.master import load_components, release_components, simulate
from cosim.algorithms import Exchange, initialize
from cosim.observers import Observer, Recorder
from cosim.scenario import load_scenario
from cosim.system import load_system
from cosim.wiring import Plan, default_record, start_values
from tests.cosim.conftest import LOAD_OFF_THE_PLATFORM, write_scenario

pytestmark = [pytest.mark.slow,  # FMUs
              pytest.mark.skipif(not compiled_steps.COMPILED, reason="numba does not compile")]

# scenario tables: a Boolean (lev_on: the lift-off from the skids) and a Real interpolated;
# the connections pass Reals and Integers (comm); Booleans are recorded (contact, fault)
SCENARIO = """
description = "lift-off, then a z step"
stop_time = 0.25
step = 0.001
algorithm = "{algorithm}"
[parameters]
"plant.initial_condition" = 1
[[inputs]]
variable = "controller.lev_on"
time = [0.0, 0.02]
value = [false, true]
[[inputs]]
variable = "controller.z_ref"
time = [0.0, 0.1, 0.2]
value = [0.0, 0.001, 0.0]
interpolation = "linear"
"""


@pytest.fixture(autouse=True)
def compiled_on_short_runs(monkeypatch) -> None:
    """These runs are shorter than what pays for loading the compiled loop."""
    monkeypatch.setattr(compiled_steps, "MIN_STEPS", 1)


def python_loop() -> list[Observer]:
    """Observers that make the master run the Python algorithms (any beside the recorder)."""
    return [Observer()]


def both_loops(product_system, scenario_text: str, tmp_path, **kwargs) -> tuple:
    """The runs of a scenario with the compiled loop and with the Python one."""
    scenario = load_scenario(write_scenario(tmp_path, "s", scenario_text))
    system = load_system(product_system)
    return (simulate(system, scenario, **kwargs),
            simulate(system, scenario, observers=python_loop(), **kwargs))


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("output_interval", [None, 0.007])
def test_whole_runs_are_bitwise_those_of_the_python_loop(product_system, tmp_path, algorithm,
                                                          output_interval) -> None:
    compiled, python = both_loops(product_system, SCENARIO.format(algorithm=algorithm),
                                  tmp_path, output_interval=output_interval)
    assert compiled.completed and python.completed
    assert compiled.names == python.names and len(compiled.names) > 60
    np.testing.assert_array_equal(compiled.data, python.data)
    z = compiled.column("plant.z")
    assert z[0] - z.min() > 5e-4  # lev_on reached the controller: it lifted off


def test_a_failure_ends_with_the_python_loops_status_message_and_rows(product_system,
                                                                      tmp_path) -> None:
    compiled, python = both_loops(product_system, SCENARIO.format(algorithm="gauss-seidel")
                                  + LOAD_OFF_THE_PLATFORM, tmp_path, record=["plant.z"])
    assert compiled.status == python.status == "discard"
    assert compiled.message == python.message
    assert "plant: fmi2DoStep returned discard at t=0.05 s" in compiled.message
    np.testing.assert_array_equal(compiled.data, python.data)
    assert len(compiled.data) == 51


def test_a_refused_set_ends_with_the_python_loops_status_message_and_rows(product_system,
                                                                         tmp_path) -> None:
    """A scenario table leaves the input's declared range at 0.03 s: the plant refuses
    the fmi2SetReal of that step (before its doStep)."""
    text = SCENARIO.format(algorithm="jacobi") + """
[[inputs]]
variable = "plant.payload_mass"
time = [0.0, 0.03]
value = [0.0, 250.0]
"""
    compiled, python = both_loops(product_system, text, tmp_path, record=["plant.z"])
    assert compiled.status == python.status == "error"
    assert compiled.message == python.message
    assert "plant: fmi2SetReal returned error at t=0.03 s" in compiled.message
    assert "payload_mass = 250.0 is outside its range" in compiled.message
    np.testing.assert_array_equal(compiled.data, python.data)
    assert len(compiled.data) == 31


def test_a_ctrl_c_flag_stops_the_loop_before_the_next_step(product_system, tmp_path) -> None:
    scenario = load_scenario(write_scenario(tmp_path, "s", SCENARIO.format(
        algorithm="gauss-seidel")))
    system = load_system(product_system)
    components = load_components(system, None)
    try:
        order = [spec.name for spec in system.components]
        plan = Plan(order, components, system, scenario, default_record(order, components))
        exchange = Exchange(plan, components)
        initialize(exchange, start_values(system, scenario, {}, components), 0.0, 0.25,
                   lambda: None)
        recorder = Recorder(plan, exchange.values, 250, 1)
        recorder.record(0.0)
        steps = compiled_steps.CompiledSteps(plan, components, exchange.values, recorder,
                                             "gauss-seidel")
        flag = np.zeros(1, dtype=np.uint8)
        steps.advance(0, 10, (0.0, 0.001, 250, 0.25), flag)
        assert recorder.rows == 11 and recorder.table[-1, 0] == pytest.approx(0.010)
        flag[0] = 1
        with pytest.raises(KeyboardInterrupt):
            steps.advance(10, 20, (0.0, 0.001, 250, 0.25), flag)
        assert recorder.rows == 11  # no step was taken
        assert all(c.time == pytest.approx(0.010) for c in components.values())
    finally:
        release_components(components, None)


def test_only_fmpy_components_and_the_recorder_are_run_compiled(product_system) -> None:
    components = load_components(load_system(product_system), None)
    try:
        assert compiled_steps.usable(components, [Recorder.__new__(Recorder)], 10)
        assert not compiled_steps.usable(components, [Observer()], 10)
        assert not compiled_steps.usable({**components, "fake": object()}, [], 10)
    finally:
        release_components(components, None)


def test_short_runs_load_the_compiled_loop_only_where_it_pays(product_system, tmp_path,
                                                              monkeypatch) -> None:
    scenario = load_scenario(write_scenario(tmp_path, "s", SCENARIO.format(
        algorithm="jacobi")))
    simulate(load_system(product_system), scenario, stop_time=0.002)  # MIN_STEPS is 1 here
    assert compiled_steps.loaded()
    monkeypatch.setattr(compiled_steps, "MIN_STEPS", 4000)
    components = load_components(load_system(product_system), None)
    try:
        assert compiled_steps.usable(components, [], 1)  # loaded already: it costs nothing
        monkeypatch.setattr(compiled_steps, "loaded", lambda: False)
        assert compiled_steps.usable(components, [], 1)  # compiled ahead of time: a ms
        monkeypatch.setattr(compiled_steps, "_ahead_module", lambda: None)  # numba's cache only
        assert compiled_steps.usable(components, [], 4000)
        assert not compiled_steps.usable(components, [], 3999)
    finally:
        release_components(components, None)


def test_warming_up_compiles_what_a_run_of_the_product_system_calls(product_system,
                                                                    tmp_path) -> None:
    """`make fmus` warms the cache with `warm_up`: a run of the two FMUs must then find
    its compiled loop there, not compile another one for other argument types."""
    compiled_steps.warm_up(ahead=False)
    warmed = list(compiled_steps._run_chunk.signatures)
    scenario = load_scenario(write_scenario(tmp_path, "s", SCENARIO.format(
        algorithm="gauss-seidel")))
    result = simulate(load_system(product_system), scenario, stop_time=0.01)
    assert result.completed and len(result.data) == 11
    assert compiled_steps._run_chunk.signatures == warmed


AHEAD_RUN = """
import json, sys
import numpy as np
from cosim import compiled_steps
from cosim.master import simulate
from cosim.observers import Observer
from cosim.scenario import load_scenario
from cosim.system import load_system
scenario, system = load_scenario(sys.argv[1]), load_system(sys.argv[2])
compiled = simulate(system, scenario)
loaded, numba = list(compiled_steps._LOADED), "numba" in sys.modules
python = simulate(system, scenario, observers=[Observer()])
print(json.dumps({"loaded": loaded, "numba": numba, "rows": len(compiled.data),
                  "equal": bool(np.array_equal(compiled.data, python.data, equal_nan=True))}))
"""


def test_a_run_loads_the_loop_compiled_ahead_of_time_without_numba(product_system,
                                                                  tmp_path) -> None:
    """`make fmus` also compiles the loop ahead of time: a fresh process's run loads
    that (numba is never imported: the FMUs run this short scenario as plain Python),
    and it records the bits of the Python loop."""
    assert compiled_steps.ahead_path().is_file()
    scenario = write_scenario(tmp_path, "s", SCENARIO.format(algorithm="jacobi"))
    done = subprocess.run([sys.executable, "-c", AHEAD_RUN, str(scenario), str(product_system)],
                          capture_output=True, text=True, timeout=300, check=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result == {"loaded": ["ahead"], "numba": False, "rows": 251, "equal": True}


@pytest.mark.parametrize("content", ["garbage", "another module"])
def test_a_loop_module_that_does_not_load_is_not_used(content, tmp_path, monkeypatch) -> None:
    """Bytes that are no library, or a library without the loop's init function, are
    passed over (`_load_ahead` gives None): numba's cache serves instead, or the Python
    loop where numba is not there (`usable`)."""
    path = tmp_path / compiled_steps.ahead_path().name
    if content == "garbage":
        path.write_bytes(b"\x7fELF not a library" * 100)
    else:
        shutil.copy(_ctypes.__file__, path)  # an extension module of another name
    monkeypatch.setattr(compiled_steps, "ahead_path", lambda: path)
    assert compiled_steps.ahead()
    assert compiled_steps._load_ahead() is None
