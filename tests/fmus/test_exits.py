"""Clean process exits: 50 per FMU, half from fmpy and half from a C host
(`make exits` runs 500 per FMU)."""
from __future__ import annotations

import pytest

from tests.fmus.exits import run_exits

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations


def test_processes_exit_cleanly_from_python_and_c_hosts(plant_fmu, controller_fmu) -> None:
    counts = run_exits(50)
    for name, hosts in counts.items():
        assert set(hosts) == {"python", "c"}
        for kind, codes in hosts.items():
            assert dict(codes) == {0: 25}, f"{name} under the {kind} host: {dict(codes)}"
