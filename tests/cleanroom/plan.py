"""Run in the clean room's building environment (the installed package): the 2 m move
through our master, saved exactly, and the plan of its FMI calls for `fmpy_loop.py`.

    python plan.py SYSTEM.ssp OUT_FOLDER
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from cosim.master import load_components, release_components, simulate
from cosim.scenario import load_scenario
from cosim.system import load_system
from cosim.wiring import start_values

system_path, out = Path(sys.argv[1]), Path(sys.argv[2])
system, scenario = load_system(system_path), load_scenario("feed-2m")
result = simulate(system, scenario)
assert result.completed, result.message
np.save(out / "master.npy", result.data)
components = load_components(system, None)
try:
    starts = start_values(system, scenario, {}, components)
finally:
    release_components(components, None)
plan = {"order": [c.name for c in system.components],
        "fmus": {c.name: c.source.name for c in system.components},
        "start": starts, "names": result.names,
        "links": [[c.start_component, c.start_variable, c.end_component, c.end_variable]
                  for c in system.connections],
        "tables": [[t.variable, list(t.time), list(t.value), t.interpolation]
                   for t in scenario.inputs],
        "t0": scenario.start_time, "stop": scenario.stop_time, "step": scenario.step}
(out / "plan.json").write_text(json.dumps(plan))
