"""The product's system in other masters, and a component swapped through the system file."""
from __future__ import annotations

import csv
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cosim.master import simulate
from cosim.other_masters import packed
from cosim.scenario import load_scenario
from cosim.system import load_system
from tests.cosim.conftest import write_scenario

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

GAPS = [f"plant.d[{i}]" for i in range(1, 5)]


def run_other_master(master: str, tmp_path: Path) -> np.ndarray:
    """The 2 m feed move (drives, rail joints) for 1.5 s in another master, as a process."""
    out = tmp_path / f"{master}.npz"
    done = subprocess.run([sys.executable, "-m", "cosim.other_masters", master, "feed-2m",
                           "--stop", "1.5", "--out", str(out)], capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return np.load(out)["rows"]


@pytest.fixture(scope="module")
def ours_jacobi(product_system) -> Any:
    ours = simulate(load_system(product_system), load_scenario("feed-2m"), stop_time=1.5,
                    algorithm="jacobi", record=GAPS + ["plant.x"])
    assert ours.completed
    assert ours.column("plant.x")[-1] > 0.3  # it did move
    assert np.ptp(ours.data[:, 1:5]) > 1e-6  # and the gaps did move
    return ours


def test_same_system_in_libcosim_gives_the_same_gaps(ours_jacobi, tmp_path) -> None:
    theirs = run_other_master("libcosim", tmp_path)[1:]  # its first row is not observed
    assert theirs.shape == (1500, 4)
    np.testing.assert_allclose(theirs, ours_jacobi.data[1:, 1:5], rtol=0, atol=1e-9)


def test_same_system_zipped_in_ecos_gives_the_same_gaps(ours_jacobi, tmp_path) -> None:
    """Ecos steps in floating-point time (t = 0.10000000000000007 after 100 steps), which
    the FMUs accept (round-off tolerance); it then equals our Jacobi master."""
    theirs = run_other_master("ecos", tmp_path)
    assert theirs.shape == (1501, 4)
    np.testing.assert_allclose(theirs, ours_jacobi.data[:, 1:5], rtol=0, atol=1e-12)


BUILD_REPLAY = """
import sys, zipfile
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import build_fmu  # fmus/build_fmu.py: its post-processing gives the replay the same units
from controller.interface import INPUTS, OUTPUTS, parameter_variables
from pythonfmu.builder import FmuBuilder
folder = Path(sys.argv[2])
raw = FmuBuilder.build_FMU(sys.argv[3], dest=folder / "raw", project_files=[folder / "commands.csv"])
table = INPUTS + OUTPUTS + parameter_variables()
with zipfile.ZipFile(raw) as src, zipfile.ZipFile(folder / "ReplayController.fmu", "w") as dst:
    for info in src.infolist():
        data = src.read(info.filename)
        if info.filename == "modelDescription.xml":
            data = build_fmu.postprocess(data, table)
        dst.writestr(info, data)
"""


def build_replay(commands: list[dict], folder: Path) -> Path:
    """Build the replay FMU in a fresh process, with the controller's units."""
    with open(folder / "commands.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(commands[0]))
        writer.writeheader()
        writer.writerows(commands)
    root = Path(__file__).resolve().parents[2]
    script = Path(__file__).with_name("ReplayController.py")
    subprocess.run([sys.executable, "-c", BUILD_REPLAY, str(root / "fmus"), str(folder),
                    str(script)], check=True, capture_output=True)
    return folder / "ReplayController.fmu"


def test_controller_swapped_for_a_replay_fmu_through_the_system_file(system_copy,
                                                                     tmp_path) -> None:
    scenario = load_scenario(write_scenario(tmp_path, "s", """
description = "z step, recorded"
stop_time = 0.4
step = 0.001
[[inputs]]
variable = "controller.z_ref"
time = [0.0, 0.1]
value = [0.0, 0.001]
"""))
    commands = [f"controller.{s}[{i}]" for s in ("u_lev", "u_prop", "comm") for i in range(1, 5)]
    original = simulate(load_system(), scenario, record=GAPS + commands)
    rows = [{name.partition(".")[2]: repr(float(value)) if "comm" not in name else str(int(value))
             for name, value in zip(original.names[5:], row[5:])} for row in original.data]
    replay = build_replay(rows, tmp_path)
    folder = system_copy(('source="resources/MaglevController.fmu"',
                          'source="resources/ReplayController.fmu"'),
                         fmus={"ReplayController.fmu": replay})
    replayed = load_scenario(write_scenario(tmp_path, "r", """
description = "replayed commands"
stop_time = 0.4
step = 0.001
"""))
    swapped = simulate(load_system(folder), replayed, record=GAPS)
    assert swapped.completed, swapped.message
    np.testing.assert_allclose(swapped.data[:, 1:], original.data[:, 1:5], rtol=0, atol=1e-15)
    assert original.data[-1, 1] > 3.9e-3  # the recorded run did step by 1 mm


def test_ecos_command_line_runs_the_zipped_system_from_an_empty_environment(
        product_system, tmp_path) -> None:
    """Ecos's own executable, with nothing of Python in its environment (only the loader
    path to libtbb and Ecos's libraries): the FMUs find their Python from
    resources/python.txt. Its CSV (6 decimals) equals our Jacobi run to rounding."""
    spec = importlib.util.find_spec("ecospy")  # not imported: it needs libtbb loaded first
    binaries = Path(spec.origin).parent / "binaries"
    executable = tmp_path / "ecos"
    shutil.copy(binaries / "ecos", executable)  # pip installs it without the exec bit
    executable.chmod(0o755)
    archive = packed(product_system, tmp_path / "system.ssp")
    library_path = f"{Path(sys.prefix) / 'lib'}:{binaries}"
    done = subprocess.run([str(executable), "simulate", "--path", str(archive), "--stopTime",
                           "0.5", "--stepSize", "0.001", "--logLevel", "warn"],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path,
                          env={"LD_LIBRARY_PATH": library_path})
    assert done.returncode == 0, (done.stdout + done.stderr)[-2000:]
    assert "error" not in (done.stdout + done.stderr).lower()
    with open(tmp_path / "system.csv", newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    header = [name.removesuffix("[REAL]") for name in rows[0]]
    commands = [f"controller.u_lev[{i}]" for i in range(1, 5)]
    columns = [header.index(name.replace(".", "::")) for name in commands]
    times = np.array([float(row[1]) for row in rows[1:]])
    theirs = np.array([[float(row[c]) for c in columns] for row in rows[1:]])
    scenario = load_scenario(write_scenario(tmp_path, "plain", """
description = "the system as it is"
stop_time = 0.5
step = 0.001
"""))
    ours = simulate(load_system(product_system), scenario, algorithm="jacobi", record=commands)
    n = len(times)  # its floating-point clock stops at 0.4999...: 500 rows, t0 included
    assert n >= 500 and np.allclose(times, ours.data[:n, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(theirs, ours.data[:n, 1:], rtol=0, atol=5.1e-7)
    assert np.ptp(ours.data[:n, 1:]) > 1e-3  # the rail joints move the commands


def omsimulator() -> str | None:
    return os.environ.get("OMSIMULATOR") or shutil.which("OMSimulator")


@pytest.mark.skipif(omsimulator() is None,
                    reason="no OMSimulator executable on PATH or in $OMSIMULATOR")
def test_omsimulator_command_line_runs_the_zipped_system(product_system, tmp_path) -> None:
    """The product .ssd zipped unchanged, from OMSimulator's command line: no error line,
    and its fixed-step master (Jacobi) equals ours within the precision of its CSV."""
    archive = packed(product_system, tmp_path / "system.ssp")
    done = subprocess.run([omsimulator(), str(archive), "--mode=cs", "--stopTime=2",
                           "--stepSize=0.001", "--resultFile=result.csv",
                           f"--tempDir={tmp_path / 'oms'}"], capture_output=True, text=True,
                          timeout=900, cwd=tmp_path)
    output = done.stdout + done.stderr
    assert done.returncode == 0, output[-3000:]
    assert not [line for line in output.splitlines() if line.lstrip().startswith("error")]
    with open(tmp_path / "result.csv", newline="") as f:
        rows = list(csv.reader(f))
    header = [name.strip() for name in rows[0]]
    columns = [next(i for i, name in enumerate(header) if name.endswith(f".{gap}"))
               for gap in GAPS]
    by_step = {round(float(row[0]) / 0.001): [float(row[c]) for c in columns]
               for row in rows[1:]}  # the last row of a time (after any event iteration)
    scenario = load_scenario(write_scenario(tmp_path, "plain", """
description = "the system as it is"
stop_time = 2.0
step = 0.001
"""))
    ours = simulate(load_system(product_system), scenario, algorithm="jacobi", record=GAPS)
    assert ours.completed, ours.message
    steps = sorted(k for k in by_step if 0 <= k < len(ours.data))
    assert steps[-1] == 2000
    theirs = np.array([by_step[k] for k in steps])
    np.testing.assert_allclose(theirs, ours.data[steps, 1:], rtol=1e-9, atol=1e-12)


def test_fmpy_simulate_ssp_runs_the_system_and_converges_to_ours(product_system,
                                                                 tmp_path) -> None:
    """FMPy's simulate_ssp (fmpy 0.3.x) starts every connection at 0, not at the FMUs'
    initial outputs: the controller's first samples see zero gaps and command the -10 V
    limit. The vehicle rides that out and joins our Jacobi run."""
    from cosim.other_masters import run_fmpy_ssp

    scenario = load_scenario(write_scenario(tmp_path, "plain", """
description = "the system as it is"
stop_time = 1.0
step = 0.001
"""))
    theirs = run_fmpy_ssp(product_system, scenario, scratch=tmp_path)["result"]
    ours = simulate(load_system(product_system), scenario, algorithm="jacobi",
                    record=["controller.u_lev[1]", "plant.d_meas[1]"])
    assert len(theirs) == 1000 and theirs["plant.u_lev[1]"][0] == -10.0  # the zero start
    assert ours.data[1, 1] > -1.0
    # its row k holds the values after step k, our row k + 1
    np.testing.assert_allclose(theirs["plant.u_lev[1]"][-100:], ours.data[-100:, 1], atol=1e-4)
    np.testing.assert_allclose(theirs["controller.d_meas[1]"][-100:], ours.data[-100:, 2],
                               atol=1e-8)


@pytest.mark.parametrize("name", ["MaglevPlant", "MaglevController"])
def test_fmpy_simulate_fmu_runs_each_fmu_alone(name: str) -> None:
    """`fmpy simulate FMU` (and FMPy's GUI): each FMU alone, its DefaultExperiment, its
    inputs at their start values; every output finite, the gaps physical."""
    from fmpy import simulate_fmu

    from tests.cosim.conftest import ROOT

    result = simulate_fmu(str(ROOT / "fmus" / f"{name}.fmu"), stop_time=0.5)
    assert len(result) >= 500 and result["time"][-1] == pytest.approx(0.5)
    numeric = [n for n in result.dtype.names if result[n].dtype.kind == "f"]
    assert numeric and all(np.isfinite(result[n]).all() for n in numeric)
    if name == "MaglevPlant":  # no coil command: the magnets' equilibrium is unstable
        gap = result["d[1]"]
        assert ((0.0 <= gap) & (gap <= 6e-3)).all() and np.ptp(gap) > 1e-4
