"""`maglev run`'s result files in the usual tools: the CSV as FMPy and pandas read it,
`--format mat` round trip, `maglev plot` of either; the optional parts (matplotlib, dask)
missing and the FMUs not built, each told in one line."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import cosim
from tests.cosim.conftest import write_scenario
from tests.cosim.test_cli import SHORT, maglev

pytestmark = pytest.mark.slow  # FMUs and other processes


def test_a_real_runs_csv_reads_as_floats_in_fmpy_and_pandas(product_system, tmp_path) -> None:
    from fmpy.util import read_csv
    pandas = pytest.importorskip("pandas")
    done = maglev("run", write_scenario(tmp_path, "short", SHORT), "--out", tmp_path, "--no-plot")
    assert done.returncode == 0, done.stderr
    rows = read_csv(tmp_path / "short.csv")
    frame = pandas.read_csv(tmp_path / "short.csv")
    assert len(rows) == len(frame) == 101 and rows.dtype.names[:2] == ("time", "plant.d_meas[1]")
    meta = json.loads((tmp_path / "short.json").read_text())
    dtypes = {name: str(frame[name].dtype) for name in frame.columns}
    assert {name for name, dtype in dtypes.items() if dtype != "float64"} == {
        name for name, unit in meta["columns"].items() if unit == ""}  # Integers, Booleans
    assert set(dtypes.values()) == {"float64", "int64"} and dtypes["plant.x"] == "float64"
    np.testing.assert_array_equal(frame["plant.z"].to_numpy(), rows["plant.z"])
    assert meta["columns"]["plant.z"] == "m" and meta["descriptions"]["plant.z"]


def test_the_mat_format_round_trips_the_run_bit_for_bit_and_plots(product_system,
                                                                  tmp_path) -> None:
    scenario = write_scenario(tmp_path, "short", SHORT)
    done = maglev("run", scenario, "--out", tmp_path / "out", "--format", "mat")
    assert done.returncode == 0, done.stderr
    assert f"result  {tmp_path / 'out' / 'short.mat'}" in done.stdout
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["short.json", "short.mat",
                                                                    "short.png"]
    loaded = cosim.load_result(tmp_path / "out" / "short.mat")
    here = cosim.run(scenario)  # the same run in this process, at full precision
    assert loaded.names == here.names and loaded.units == here.units
    for name in here.names:
        assert np.array_equal(loaded[name], here[name]), name
    plotted = maglev("plot", tmp_path / "out" / "short.json", "--variables", "plant.z",
                     "--out", tmp_path / "z.png")
    assert plotted.returncode == 0 and (tmp_path / "z.png").stat().st_size > 10_000


def cli_without(module: str, *args: str) -> subprocess.CompletedProcess:
    """`maglev ARGS` in a process where ``module`` cannot be imported."""
    code = (f"import sys; sys.modules[{module!r}] = None; from cosim.cli import main; "
            f"sys.exit(main({list(map(str, args))!r}))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)


def test_without_matplotlib_run_writes_no_png_and_says_so_once(product_system, tmp_path) -> None:
    done = cli_without("matplotlib", "run", write_scenario(tmp_path, "short", SHORT), "--out",
                       tmp_path / "out")
    assert done.returncode == 0, done.stderr
    assert done.stderr.splitlines() == [
        "maglev: no plot: matplotlib is not installed (pip install 'maglev-cosim[plot]'; "
        "--no-plot skips the plot without this line)"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["short.csv", "short.json"]
    plot = cli_without("matplotlib", "plot", tmp_path / "out" / "short.csv")
    assert plot.returncode == 2 and plot.stderr == (
        "maglev: error: maglev plot needs matplotlib, which is not installed "
        "(pip install 'maglev-cosim[plot]')\n")


def test_without_dask_sweep_names_the_extra(tmp_path) -> None:
    done = cli_without("distributed", "sweep", "payload", "--out", tmp_path / "out")
    assert done.returncode == 2 and done.stderr == (
        "maglev: error: maglev sweep needs dask, which is not installed "
        "(pip install 'maglev-cosim[sweep]')\n")
    assert not (tmp_path / "out").exists()


def test_run_without_built_fmus_names_make_fmus(tmp_path) -> None:
    from tests.cosim.test_api import ROOT
    folder = tmp_path / "system"
    folder.mkdir()
    (folder / "SystemStructure.ssd").write_bytes(
        (ROOT / "cosim" / "system" / "SystemStructure.ssd").read_bytes())
    done = maglev("run", "z-step", "--system", folder, "--out", tmp_path / "out")
    assert done.returncode == 2 and done.stderr == (
        f"maglev: error: component plant: no FMU at {folder / 'resources' / 'MaglevPlant.fmu'} "
        "(build the FMUs: `make fmus` or `maglev build-fmus`)\n")
    assert not (tmp_path / "out").exists()
