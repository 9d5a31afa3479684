"""Built FMUs for the FMU tests, driven through fmpy in fresh processes."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Callable

import pytest

ROOT = Path(__file__).resolve().parents[2]
DRIVER = Path(__file__).with_name("driver.py")


def fmu_path(name: str) -> Path:
    """The built FMU; `make test` builds it first, a bare pytest run builds it here."""
    path = ROOT / "fmus" / f"{name}.fmu"
    if not path.exists():
        subprocess.run([sys.executable, str(ROOT / "fmus" / "build_fmu.py"), name], check=True)
    return path


@pytest.fixture(scope="session")
def plant_fmu() -> Path:
    return fmu_path("MaglevPlant")


@pytest.fixture(scope="session")
def controller_fmu() -> Path:
    return fmu_path("MaglevController")


def rewritten(fmu: Path, target: Path, change: Callable[[dict[str, bytes]], None]) -> Path:
    """A copy of ``fmu`` at ``target`` whose entries (name: bytes) ``change`` changed."""
    with zipfile.ZipFile(fmu) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    change(entries)
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    return target


def drive(program: str, spec: dict, tmp_path: Path, env: dict | None = None) -> dict:
    """Run a driver program on a spec in a fresh Python process (with ``env`` added to
    the environment); its JSON result."""
    spec_file = tmp_path / f"{program}.json"
    spec_file.write_text(json.dumps({**spec, "fmu": str(spec["fmu"])}))
    done = subprocess.run([sys.executable, str(DRIVER), program, str(spec_file)],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})
    if done.returncode != 0:
        raise AssertionError(f"driver {program} exited {done.returncode}:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def assert_standard_clean(path: Path) -> None:
    """validate_fmu reports nothing; units and descriptions everywhere; state flags;
    outputs without direct feedthrough; a 1 ms DefaultExperiment."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert all(u.dependencies == [] for u in md.outputs)
    assert float(md.defaultExperiment.stepSize) == 1e-3


def assert_same_rows(result: dict, reference: list[dict], names: list[str]) -> None:
    """The FMU's initial row and step rows equal the pure-Python model's, output by
    output: Reals to 1e-12, Integers, Booleans and Strings exactly."""
    rows = [dict(zip(names, row)) for row in [result["initial"]] + result["rows"]]
    assert len(rows) == len(reference)
    for ours, theirs in zip(rows, reference):
        for name in names:
            if isinstance(theirs[name], float):
                assert ours[name] == pytest.approx(theirs[name], rel=1e-12, abs=1e-12), name
            else:
                assert ours[name] == theirs[name], name
