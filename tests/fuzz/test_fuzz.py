"""The fuzz subset (tests/fuzz/fuzz.py --subset) finds no hang, crash, non-finite output
read back as valid, wrong status or leak in either FMU.

Each variable once, in phase stepping, with nan and 1e300, plus the sequence cases;
the cases run in subprocesses, two at a time (a few minutes).
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

HERE = Path(__file__).resolve().parent


def _load_fuzz() -> ModuleType:
    """tests/fuzz/fuzz.py by path (pytest runs with --import-mode=importlib)."""
    spec = importlib.util.spec_from_file_location("maglev_fuzz", HERE / "fuzz.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve annotations through it
    spec.loader.exec_module(module)
    return module


fuzz = _load_fuzz()


@pytest.mark.parametrize("native", [True, False], ids=["native steps", "plain Python"])
def test_fuzz_subset_finds_nothing(native: bool, monkeypatch) -> None:
    """Both ways the FMUs step: the binary's native doSteps (compiled when the FMUs were
    built), and every doStep in Python (MAGLEV_NATIVE_STEPS=0, as on a Python the FMUs
    carry no native step for)."""
    if not native:  # the cases' processes inherit the environment
        monkeypatch.setenv("MAGLEV_NATIVE_STEPS", "0")
    missing = [str(f) for f in fuzz.DEFAULT_FMUS if not f.exists()]
    assert not missing, f"FMUs not built (run `make fmus`): {missing}"
    summary = fuzz.run(fuzz.DEFAULT_FMUS, subset=True, jobs=2, timeout=30.0)
    counts = summary["total"]
    assert summary["cases"] > 0
    assert not any(counts.values()), (
        f"fuzz subset: {counts}\n" + fuzz.format_table(summary) + "\n"
        + fuzz.format_failures(summary["failures"]))
