"""DoSteps the FMUs' binary takes without Python (fmus/native_memory.py): the same results
as the Python steps, bit for bit, whatever calls reach Python in between."""
from __future__ import annotations

import hashlib
import json
import zipfile
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path
from typing import Callable

import pytest

from tests.fmus import test_controller_fmu, test_plant_fmu
from tests.fmus.conftest import drive, rewritten

pytestmark = pytest.mark.slow  # FMUs in other processes

H = 1e-3
#: calls that reach the FMU's Python between native steps, before these steps
CALLS = {250: "get parameter", 300: "state", 350: "refused set", 351: "refused set",
         420: "step off the point", 421: "state", 422: "get parameter"}


@pytest.fixture(params=["plant", "controller"])
def case(request, plant_fmu, controller_fmu) -> dict:
    """A driver spec of a closed-loop input sequence for one FMU, recording all outputs."""
    if request.param == "plant":
        steps = [{"h": H, "inputs": test_plant_fmu.as_fmi(u)}
                 for u in test_plant_fmu.recorded_inputs(800)]
        return {"fmu": plant_fmu, "parameters": test_plant_fmu.PARAMS, "steps": steps,
                "record": test_plant_fmu.RECORD, "parameter": "body_mass", "input": "u_lev[2]"}
    sequence = test_controller_fmu.recorded_inputs(600)
    return {"fmu": controller_fmu, "start_inputs": test_controller_fmu.as_fmi(sequence[0]),
            "steps": [{"h": H, "inputs": test_controller_fmu.as_fmi(u)} for u in sequence[1:]],
            "record": test_controller_fmu.RECORD, "parameter": "mass", "input": "z_ref"}


def test_native_steps_equal_python_steps_bitwise(case, tmp_path) -> None:
    native = drive("interleaved", case, tmp_path)
    python = drive("interleaved", case, tmp_path, env={"MAGLEV_NATIVE_STEPS": "0"})
    assert native["rows"] == python["rows"]
    assert python["native"] == 0
    # all but the steps Python takes: the first, lift-off from the skids and contacts
    # (plant), lift-off and the mode switches (controller)
    assert native["native"] > 0.5 * len(case["steps"]), native["native"]


def test_calls_reaching_python_between_native_steps_change_nothing(case, tmp_path) -> None:
    """State round trips, refused values and steps, parameter gets: each makes Python take
    over the native steps' results (and the next step, after a state is set)."""
    plain = drive("interleaved", case, tmp_path)
    interleaved = drive("interleaved", {**case, "calls": CALLS}, tmp_path)
    assert interleaved["rows"] == plain["rows"]
    assert 0 < interleaved["native"] <= plain["native"]


def test_every_experiment_takes_native_steps_and_imports_no_numba(case, tmp_path) -> None:
    """A native step is taken whenever its module loaded and the step qualifies: with a
    stop time 300 steps ahead as without one. numba is never imported, and a short and
    a long experiment of the same inputs give the same rows."""
    steps = case["steps"]
    short = drive("interleaved", {**case, "steps": steps[:300], "stop": 300 * H}, tmp_path)
    long = drive("interleaved", case, tmp_path)
    assert short["native"] > 0 and long["native"] > 0.5 * len(steps)  # (the plant's first
    # 300 steps lift it off the skids, in contact: most of those run in Python)
    assert not short["numba"] and not long["numba"]
    assert short["warnings"] == [] == long["warnings"]
    assert short["rows"] == long["rows"][:300]


def test_a_later_instance_runs_natively_after_the_first_instance_s_folder_is_gone(
        case, tmp_path) -> None:
    """The FMU's modules are shared by the instances of a build in a process, and a host
    removes an instance's unpack folder when it frees it: the next instance still loads
    the native step (from its own folder), and the controller still starts from the
    design of its default parameters read at import (no python-control)."""
    after = drive("after_a_freed_instance", case, tmp_path)
    plain = drive("interleaved", case, tmp_path)
    assert after["first folder gone"]
    assert after["native"] == plain["native"] > 0.5 * len(case["steps"])
    assert after["warnings"] == [] and after["rows"] == plain["rows"]
    assert "control" not in after["imported"]


def _module_entry(fmu: Path) -> str:
    """The zip entry of the FMU's native step for this Python."""
    stem = "plant_native" if "Plant" in fmu.name else "controller_native"
    return f"binaries/linux64/{stem}_ahead{EXTENSION_SUFFIXES[0]}"


def _damaged(fmu: Path, other: Path, damage: str) -> Callable[[dict[str, bytes]], None]:
    """What ``damage`` does to the entries of ``fmu`` (``other``: the other FMU)."""
    entry = _module_entry(fmu)

    def change(entries: dict[str, bytes]) -> None:
        module = entries[entry]
        manifest = json.loads(entries["resources/manifest.json"])
        if damage == "truncated":
            entries[entry] = module[:len(module) // 2]
        elif damage == "bit-flipped":
            middle = len(module) // 2
            entries[entry] = module[:middle] + bytes([module[middle] ^ 0x04]) + module[middle + 1:]
        elif damage.startswith("foreign"):  # the other FMU's module at this one's place
            with zipfile.ZipFile(other) as archive:
                entries[entry] = archive.read(_module_entry(other))
            if damage == "foreign, with a manifest that agrees":
                manifest["files"][entry] = {"size": len(entries[entry]), "sha256":
                                            hashlib.sha256(entries[entry]).hexdigest()}
        else:  # "for another Python": the FMU carries a module for CPython 3.99 only
            renamed = entry.replace(EXTENSION_SUFFIXES[0], ".cpython-399-x86_64-linux-gnu.so")
            entries[renamed] = entries.pop(entry)
            manifest["files"][renamed] = manifest["files"].pop(entry)
        entries["resources/manifest.json"] = json.dumps(manifest).encode()
    return change


DAMAGES = {"truncated": "cut short", "bit-flipped": "SHA-256 differs", "foreign": "replaced",
           "foreign, with a manifest that agrees": "does not load here",
           "for another Python": "cpython-399-x86_64-linux-gnu Python, not for this one"}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_native_step_that_does_not_fit_gives_plain_python_one_warning_and_the_same_bits(
        case, damage, plant_fmu, controller_fmu, tmp_path) -> None:
    """The module of the native step inside the FMU is cut short, has a flipped bit, is
    the other FMU's (with the manifest unchanged, or made to agree), or is there only
    for another Python: the FMU runs every doStep in plain Python, logs one warning
    naming the reason, and gives the native run's bits. No crash: a truncated module is
    never handed to dlopen (it would die of SIGBUS)."""
    other = controller_fmu if case["fmu"] == plant_fmu else plant_fmu
    damaged = rewritten(case["fmu"], tmp_path / case["fmu"].name,
                        _damaged(case["fmu"], other, damage))
    plain = drive("interleaved", {**case, "fmu": damaged}, tmp_path)
    native = drive("interleaved", case, tmp_path)
    assert plain["native"] == 0 and native["native"] > 0.5 * len(case["steps"])
    assert plain["rows"] == native["rows"]
    assert len(plain["warnings"]) == 1, plain["warnings"]
    assert "doSteps run in plain Python" in plain["warnings"][0]
    assert DAMAGES[damage] in plain["warnings"][0], plain["warnings"][0]
