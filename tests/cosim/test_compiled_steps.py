"""The compiled step loop (cosim.compiled_steps) against the Python algorithms: the same
FMI calls with the same values, so whole runs are bitwise equal, failures end with the
same status, message and rows, and a Ctrl-C flag stops it before the next step."""
from __future__ import annotations

import _ctypes
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim import compiled_steps
from maglev_kernels.ahead import digest
from cosim.master import load_components, release_components, simulate
from cosim.algorithms import Exchange, initialize
from cosim.observers import Observer, Recorder
from cosim.scenario import load_scenario
from cosim.system import load_system
from cosim.wiring import Plan, default_record, start_values
from tests.cosim.conftest import LOAD_OFF_THE_PLATFORM, write_scenario

pytestmark = pytest.mark.slow  # FMUs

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
    assert compiled_steps._module() is not None  # (the first run was the compiled loop's)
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
                                                                         tmp_path,
                                                                         monkeypatch) -> None:
    """A scenario table leaves the input's declared range at 0.03 s: the plant refuses
    the fmi2SetReal of that step (before its doStep). The master's own check of the
    range before the run (`cosim.checks`) is switched off to reach the FMU's."""
    monkeypatch.setattr("cosim.checks.value_range", lambda variable: (None, None))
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
        assert compiled_steps.usable(components, [Recorder.__new__(Recorder)])
        assert not compiled_steps.usable(components, [Observer()])
        assert not compiled_steps.usable({**components, "fake": object()}, [])
    finally:
        release_components(components, None)


FRESH_RUN = """
import json, logging, sys
import numpy as np
from cosim import compiled_steps
from maglev_kernels.ahead import digest
from cosim.master import simulate
from cosim.observers import Observer
from cosim.scenario import load_scenario
from cosim.system import load_system
if len(sys.argv) > 3:  # the module at another place
    compiled_steps.module_path = lambda: __import__("pathlib").Path(sys.argv[3])
warnings = []
logging.getLogger("cosim").addHandler(type("H", (logging.Handler,), {
    "emit": lambda self, record: warnings.append(record.getMessage())})())
scenario, system = load_scenario(sys.argv[1]), load_system(sys.argv[2])
compiled = simulate(system, scenario)
loaded, numba = compiled_steps._module() is not None, "numba" in sys.modules
python = simulate(system, scenario, observers=[Observer()])
print(json.dumps({"loaded": loaded, "numba": numba, "rows": len(compiled.data),
                  "warnings": warnings,
                  "equal": bool(np.array_equal(compiled.data, python.data, equal_nan=True))}))
"""


def fresh_run(product_system, tmp_path, *module: Path) -> dict:
    """A run in a fresh process (the loop's module at ``module``, if given), and one of
    the Python loop: what it loaded, whether it imported numba, what it warned."""
    scenario = write_scenario(tmp_path, "s", SCENARIO.format(algorithm="jacobi"))
    done = subprocess.run([sys.executable, "-c", FRESH_RUN, str(scenario), str(product_system),
                           *map(str, module)], capture_output=True, text=True, timeout=300,
                          check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_run_loads_the_loop_compiled_with_the_fmus_without_numba(product_system,
                                                                  tmp_path) -> None:
    """`maglev build-fmus` compiles the loop: a fresh process's run loads its module
    (numba is never imported) and records the bits of the Python loop."""
    assert compiled_steps.module_path().is_file()
    result = fresh_run(product_system, tmp_path)
    assert result == {"loaded": True, "numba": False, "rows": 251, "warnings": [],
                      "equal": True}


def _truncated(path: Path, built: Path) -> None:
    path.write_bytes(built.read_bytes()[:len(built.read_bytes()) // 3])
    shutil.copy(built.with_suffix(".json"), path.with_suffix(".json"))


def _foreign(path: Path, built: Path) -> None:  # an extension module of another name,
    shutil.copy(_ctypes.__file__, path)  # with a check that agrees
    path.with_suffix(".json").write_text(json.dumps(digest(path.read_bytes())))


def _missing(path: Path, built: Path) -> None:
    pass


@pytest.mark.parametrize("damage, reason", [(_truncated, "cut short"),
                                            (_foreign, "does not load here"),
                                            (_missing, "not compiled for this Python")],
                         ids=["truncated", "foreign", "missing"])
def test_a_loop_module_that_does_not_fit_gives_the_python_loop_and_one_line(
        product_system, tmp_path, damage, reason) -> None:
    """Cut short (dlopen would die of SIGBUS: it is never loaded), another extension
    module, or none: the Python loop runs, with one warning naming the reason, and the
    same bits."""
    path = tmp_path / "loop" / compiled_steps.module_path().name
    path.parent.mkdir()
    damage(path, compiled_steps.module_path())
    result = fresh_run(product_system, tmp_path, path)
    assert not result["loaded"] and result["equal"] and result["rows"] == 251
    assert len(result["warnings"]) == 1 and reason in result["warnings"][0], result["warnings"]
    assert "the Python step loop runs" in result["warnings"][0]
