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

from tests.fmus.conftest import cache_without_ahead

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


@pytest.mark.parametrize("stop_time, numba_cache_only", [(None, False), (None, True),
                                                     (0.3, False)],
                         ids=["compiled ahead of time", "numba's cache", "plain Python"])
def test_fuzz_subset_finds_nothing(stop_time: float | None, numba_cache_only: bool,
                                   tmp_path, monkeypatch) -> None:
    """Each way the FMUs step: a long experiment (no stop time) takes native doSteps,
    compiled ahead of time (`make fmus`), or from numba's cache where there is no such
    module (a copy of the builds' folders without them); a short one (fewer than 400
    steps ahead) runs the kernels as plain Python."""
    if numba_cache_only:  # the cases' processes inherit the environment
        copies = [cache_without_ahead(fmu, tmp_path) for fmu in fuzz.DEFAULT_FMUS]
        monkeypatch.setenv("MAGLEV_CACHE_DIR", copies[0]["MAGLEV_CACHE_DIR"])
    missing = [str(f) for f in fuzz.DEFAULT_FMUS if not f.exists()]
    assert not missing, f"FMUs not built (run `make fmus`): {missing}"
    summary = fuzz.run(fuzz.DEFAULT_FMUS, subset=True, jobs=2, timeout=30.0,
                       stop_time=stop_time)
    counts = summary["total"]
    assert summary["cases"] > 0
    assert not any(counts.values()), (
        f"fuzz subset: {counts}\n" + fuzz.format_table(summary) + "\n"
        + fuzz.format_failures(summary["failures"]))
