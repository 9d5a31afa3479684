"""Each FMU runs its own bundled code: two builds in one process, and a host whose own
modules are named like the FMU's (`plant`, `controller`, `maglev_fmi`)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.fmus.conftest import cache_without_ahead

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

ROOT = Path(__file__).resolve().parents[2]

HOST = """
import json, sys
sys.path.insert(0, sys.argv[1])
import plant, controller, maglev_fmi  # the host's own modules of these names
from cosim.fmu import Component

def periphery_power(fmu, name):
    c = Component(fmu, name)
    c.instantiate(); c.setup(0.0); c.exit_initialization()
    before = c.get(["P_periphery"])["P_periphery"]
    c.do_step(0.0, 0.001)
    return c, [before, c.get(["P_periphery"])["P_periphery"]]

product, product_values = periphery_power(sys.argv[2], "product")
changed, changed_values = periphery_power(sys.argv[3], "changed")
again, again_values = periphery_power(sys.argv[2], "product-again")
control = Component(sys.argv[4], "controller")
control.instantiate(); control.setup(0.0); control.exit_initialization()
control.do_step(0.0, 0.001)
u_lev = control.get(["u_lev[1]"])["u_lev[1]"]
for c in (product, changed, again, control):
    c.terminate_and_free()
print(json.dumps({"product": product_values, "changed": changed_values,
                  "again": again_values, "u_lev": u_lev,
                  "host_modules": [plant.MARK, controller.MARK, maglev_fmi.MARK]}))
"""


def build_changed_plant(folder: Path) -> Path:
    """MaglevPlant built from a copy of the sources with another periphery power."""
    copy = folder / "project"
    for part in ("src", "fmus"):
        shutil.copytree(ROOT / part, copy / part,
                        ignore=shutil.ignore_patterns("*.fmu", "__pycache__"))
    parameters = copy / "src" / "plant" / "parameters.py"
    text = parameters.read_text()
    old = 'periphery_power: float = param(130.0, "W"'
    assert old in text
    parameters.write_text(text.replace(old, 'periphery_power: float = param(140.0, "W"'))
    subprocess.run([sys.executable, str(copy / "fmus" / "build_fmu.py"), "MaglevPlant", "--out",
                    str(folder / "out"), "--no-warm"], check=True, capture_output=True,
                   timeout=600)
    return folder / "out" / "MaglevPlant.fmu"


def test_two_builds_and_host_modules_of_the_same_names_stay_apart(plant_fmu, controller_fmu,
                                                                   tmp_path) -> None:
    changed = build_changed_plant(tmp_path)
    host = tmp_path / "host"
    for name in ("plant", "controller"):
        (host / name).mkdir(parents=True)
        (host / name / "__init__.py").write_text(f"MARK = 'host {name}'\n")
    (host / "maglev_fmi.py").write_text("MARK = 'host maglev_fmi'\n")
    # plain Python kernels: a new build would otherwise compile them first (about 35 s)
    done = subprocess.run([sys.executable, "-c", HOST, str(host), str(plant_fmu), str(changed),
                           str(controller_fmu)], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "NUMBA_DISABLE_JIT": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.splitlines()[-1])
    assert result["product"] == [130.0, 130.0] and result["again"] == [130.0, 130.0]
    assert result["changed"] == [140.0, 140.0]
    assert abs(result["u_lev"]) < 10.0  # the controller ran its own package
    assert result["host_modules"] == ["host plant", "host controller", "host maglev_fmi"]


KERNELS = """
import importlib, json, sys
sys.path.insert(0, sys.argv[1])
import plant  # the host's own module of this name
from cosim.fmu import Component

for path, name in ((sys.argv[2], "plant"), (sys.argv[3], "controller")):
    c = Component(path, name)
    c.instantiate(); c.setup(0.0); c.exit_initialization(); c.do_step(0.0, 0.001)
    c.terminate_and_free()
found = {}
for key, module in list(sys.modules.items()):
    if not key.startswith("_maglev_fmu_"):
        continue
    for value in vars(module).values():
        function = getattr(value, "py_func", None)
        if function is not None and getattr(value, "signatures", None):
            home = importlib.import_module(function.__module__)  # (where it is defined)
            found[f"{key}.{function.__name__}"] = (
                home.__name__.startswith("_maglev_fmu_")
                and getattr(home, function.__name__, None) is value)
print(json.dumps(found))
"""


def test_compiled_kernels_name_the_module_that_holds_them(plant_fmu, controller_fmu,
                                                         tmp_path) -> None:
    """numba stores a kernel's module name with the compiled code it caches and imports
    that module again when a later process loads the cache: the name must lead to the
    FMU's own module in any host (a host's own `plant`, or none at all). The FMUs find
    only numba's cache here: with their native steps compiled ahead of time, they would
    compile no kernel in so short a run."""
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "__init__.py").write_text("MARK = 'host plant'\n")
    env = {**os.environ, **cache_without_ahead(plant_fmu, tmp_path),
           **cache_without_ahead(controller_fmu, tmp_path)}
    done = subprocess.run([sys.executable, "-c", KERNELS, str(tmp_path), str(plant_fmu),
                           str(controller_fmu)], capture_output=True, text=True, timeout=600,
                          env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    found = json.loads(done.stdout.splitlines()[-1])
    assert any(".plant.model." in k for k in found) and any(".controller." in k for k in found)
    assert all(found.values()), [k for k, ok in found.items() if not ok]
