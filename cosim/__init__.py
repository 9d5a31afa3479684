"""maglev-cosim's Python API: run scenarios and studies on the FMUs and read results.

    import cosim
    result = cosim.run("z-step", parameters={"plant.body_mass": 40.0}, stop_time=0.5)
    result.column("plant.z")           # numpy, in result.units["plant.z"] (m)
    frame = result.to_pandas()          # index "time", a column per variable

`run`, `run_study`, `load_result`, `load_sweep`, `load_scenario`, `load_study`, `load_system`,
a paced run that takes changes while it goes on (`LiveSession`, with its `Pacer` and
`Manipulator`), the loop analysis of the levitation design (`design_loops`) and of any
loop through the co-simulation (`measure_loops`), the result
classes and the errors (`CosimError` and beneath it) are imported on first use:
``import cosim`` itself loads neither numpy nor fmpy (the command line starts from it).
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .errors import CosimError, MissingDependency, RunFailed, UsageError

if TYPE_CHECKING:
    from .api import SweepResult, load_study, load_sweep, measure_loops, run, run_study
    from .design import design_loops
    from .fmu import FmuError
    from .results import Result, ResultFileError, load_result
    from .scenario import Scenario, ScenarioError, load_scenario
    from .study import Study, StudyError
    from .system import SystemFileError, SystemSpec, load_system
    from .realtime import LiveSession, ManipulationError, Manipulator, Pacer
    from .wiring import ConfigurationError

#: public name -> the module it is imported from on first use
_LAZY = {
    "run": "api", "run_study": "api", "load_sweep": "api", "load_study": "api",
    "SweepResult": "api", "Result": "results", "load_result": "results",
    "ResultFileError": "results", "Scenario": "scenario", "load_scenario": "scenario",
    "ScenarioError": "scenario", "Study": "study", "StudyError": "study",
    "SystemSpec": "system", "load_system": "system", "SystemFileError": "system",
    "ConfigurationError": "wiring", "FmuError": "fmu", "LiveSession": "realtime",
    "Pacer": "realtime", "Manipulator": "realtime", "ManipulationError": "realtime",
    "design_loops": "design", "measure_loops": "api",
}

# (the studies' runner is `run_study`, not `sweep`: `cosim.sweep` is the module of the
# sweeps, which would replace a function of that name once it is imported)
__all__ = [
    "run", "run_study", "load_result", "load_sweep", "load_scenario", "load_study", "load_system",
    "Result", "SweepResult", "Scenario", "Study", "SystemSpec", "LiveSession", "Pacer",
    "Manipulator", "ManipulationError", "design_loops", "measure_loops",
    "CosimError", "UsageError", "RunFailed", "MissingDependency", "ConfigurationError",
    "ScenarioError", "StudyError", "SystemFileError", "ResultFileError", "FmuError",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cosim' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
