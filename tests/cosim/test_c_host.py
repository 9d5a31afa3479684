"""The product system under a C host of our own (tests/fmus/cosim_host.c, built with cc,
started with an empty environment): Gauss-Seidel in C equals our
master bit for bit, also for FMUs built elsewhere, with the environment `maglev fmu-env`
prints."""
from __future__ import annotations

import re
import shlex
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import pytest
from fmpy import read_model_description

from cosim.master import simulate
from cosim.scenario import load_scenario
from cosim.system import PRODUCT_SYSTEM, load_system
from tests.cosim.conftest import ROOT, write_scenario

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

SCENARIO = """
description = "z step in C"
stop_time = 0.3
step = 0.001
[parameters]
"controller.prop_on" = false
"controller.z_ref" = 0.0005
"""
TYPES = {"Real": "R", "Integer": "I", "Boolean": "B"}


def c_host_run(tmp_path: Path, python_txt: str | None = None) -> tuple[Any, Path, Path]:
    """Our master's run of SCENARIO, the C host and its plan (FMUs unpacked into
    tmp_path; with ``python_txt``, that replaces the FMUs' resources/python.txt)."""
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
        if python_txt is not None:
            (folder / "resources" / "python.txt").write_text(python_txt)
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
    lines.append(f"steps {len(ours.data) - 1} {ours.metadata['step']!r}")
    plan = tmp_path / "plan.txt"
    plan.write_text("\n".join(lines) + "\n")
    return ours, host, plan


def assert_equal_to_ours(done: subprocess.CompletedProcess, ours: Any) -> None:
    assert done.returncode == 0, done.stderr[-2000:]
    theirs = [[float(x) for x in row.split()] for row in done.stdout.splitlines()]
    assert len(theirs) == len(ours.data) - 1
    assert theirs == ours.data[1:, 1:].tolist()
    assert max(abs(r[0]) for r in theirs) > 1e-4  # the z step really moved the vehicle


def test_a_c_host_running_both_fmus_equals_our_master_bitwise(product_system,
                                                              tmp_path) -> None:
    ours, host, plan = c_host_run(tmp_path)
    done = subprocess.run([str(host), str(plan)], capture_output=True, text=True, timeout=300,
                          env={})
    assert_equal_to_ours(done, ours)


def test_fmus_built_elsewhere_run_with_the_environment_fmu_env_prints(product_system,
                                                                      tmp_path) -> None:
    """python.txt names a Python this machine does not have: the host fails, and the log
    names each place the binary tried (MAGLEV_LIBPYTHON, then the build's hint) and the
    variables to set; with `maglev fmu-env`'s variables it runs, equal to our master."""
    elsewhere = "/opt/elsewhere/lib/libpython3.99.so\n/opt/elsewhere\n/opt/elsewhere/site\n"
    ours, host, plan = c_host_run(tmp_path, python_txt=elsewhere)
    for env, tried in (({}, "MAGLEV_LIBPYTHON: not set"),
                       ({"MAGLEV_LIBPYTHON": "/opt/other/libpython3.98.so"},
                        "MAGLEV_LIBPYTHON=/opt/other/libpython3.98.so: /opt/other/libpython3.98.so")):
        failed = subprocess.run([str(host), str(plan)], capture_output=True, text=True,
                                timeout=300, env=env)
        assert failed.returncode != 0
        assert tried in failed.stderr, failed.stderr
        assert ("the build's libpython (resources/python.txt) "
                "/opt/elsewhere/lib/libpython3.99.so: ") in failed.stderr
        assert "Set MAGLEV_LIBPYTHON" in failed.stderr and "maglev fmu-env" in failed.stderr

    printed = subprocess.run([sys.executable, "-m", "cosim.cli", "fmu-env"], check=True,
                             capture_output=True, text=True).stdout
    env = dict(shlex.split(line)[1].split("=", 1) for line in printed.splitlines())
    assert set(env) == {"MAGLEV_LIBPYTHON", "PYTHONHOME", "PYTHONPATH"}
    done = subprocess.run([str(host), str(plan)], capture_output=True, text=True, timeout=300,
                          env=env)
    assert_equal_to_ours(done, ours)
    # a home with no standard library is refused (Python would abort the host); without
    # PYTHONHOME, the prefix beside the library is its home
    wrong = subprocess.run([str(host), str(plan)], capture_output=True, text=True,
                           timeout=300, env={**env, "PYTHONHOME": str(tmp_path)})
    assert wrong.returncode != 0
    assert f"no standard library of its Python in {tmp_path}" in wrong.stderr, wrong.stderr
    beside = {k: v for k, v in env.items() if k != "PYTHONHOME"}
    assert_equal_to_ours(subprocess.run([str(host), str(plan)], capture_output=True, text=True,
                                        timeout=300, env=beside), ours)
