"""Each FMU runs its own bundled code: two builds in one process, and a host whose own
modules are named like the FMU's (`plant`, `controller`, `maglev_fmi`)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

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
                    str(folder / "out")], check=True, capture_output=True,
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
    done = subprocess.run([sys.executable, "-c", HOST, str(host), str(plant_fmu), str(changed),
                           str(controller_fmu)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.splitlines()[-1])
    assert result["product"] == [130.0, 130.0] and result["again"] == [130.0, 130.0]
    assert result["changed"] == [140.0, 140.0]
    assert abs(result["u_lev"]) < 10.0  # the controller ran its own package
    assert result["host_modules"] == ["host plant", "host controller", "host maglev_fmi"]
