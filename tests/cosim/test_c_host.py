"""The product system under a C host of our own (tests/fmus/cosim_host.c, built with cc,
started with an empty environment): Gauss-Seidel in C equals our master bit for bit."""
from __future__ import annotations

import re
import subprocess
import zipfile
from pathlib import Path

from fmpy import read_model_description

from cosim.master import simulate
from cosim.scenario import load_scenario
from cosim.system import PRODUCT_SYSTEM, load_system
from tests.cosim.conftest import ROOT, write_scenario

SCENARIO = """
description = "z step in C"
stop_time = 0.3
step = 0.001
[parameters]
"controller.prop_on" = false
"controller.z_ref" = 0.0005
"""
TYPES = {"Real": "R", "Integer": "I", "Boolean": "B"}


def test_a_c_host_running_both_fmus_equals_our_master_bitwise(product_system,
                                                              tmp_path) -> None:
    system = load_system(PRODUCT_SYSTEM)
    scenario = load_scenario(write_scenario(tmp_path, "cz", SCENARIO))
    ours = simulate(system, scenario, record=["plant.z", "plant.d[1]", "plant.i_meas[3]"])
    assert ours.completed, ours.message

    host = tmp_path / "cosim_host"
    subprocess.run(["cc", "-O2", "-o", str(host), str(ROOT / "tests" / "fmus" / "cosim_host.c"),
                    "-ldl"], check=True)
    order = [c.name for c in system.components]
    refs, lines = {}, []
    for i, spec in enumerate(system.components):
        folder = tmp_path / spec.name
        with zipfile.ZipFile(spec.source) as archive:
            archive.extractall(folder)
        md = read_model_description(str(spec.source))
        refs[spec.name] = {v.name: v for v in md.modelVariables}
        guid = re.search(r'guid="([^"]*)"', (folder / "modelDescription.xml").read_text())[1]
        lines.append(f"fmu {i} {folder} {md.coSimulation.modelIdentifier} {guid}")
    for name, value in scenario.parameters.items():
        comp, var = name.split(".", 1)
        v = refs[comp][var]
        lines.append(f"start {order.index(comp)} {TYPES[v.type]} {v.valueReference} "
                     f"{float(value)!r}")
    for c in system.connections:
        start, end = refs[c.start_component][c.start_variable], refs[c.end_component][c.end_variable]
        lines.append(f"link {order.index(c.start_component)} {TYPES[start.type]} "
                     f"{start.valueReference} {end.valueReference}")
    for name in ("z", "d[1]", "i_meas[3]"):
        lines.append(f"record {refs['plant'][name].valueReference}")
    n = len(ours.data) - 1
    lines.append(f"steps {n} {ours.metadata['step']!r}")
    plan = tmp_path / "plan.txt"
    plan.write_text("\n".join(lines) + "\n")

    done = subprocess.run([str(host), str(plan)], capture_output=True, text=True, timeout=300,
                          env={})
    assert done.returncode == 0, done.stderr[-2000:]
    theirs = [[float(x) for x in row.split()] for row in done.stdout.splitlines()]
    assert len(theirs) == n
    assert theirs == ours.data[1:, 1:].tolist()
    assert max(abs(r[0]) for r in theirs) > 1e-4  # the z step really moved the vehicle
