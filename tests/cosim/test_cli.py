"""The `maglev` command: results and plots on success, exit 2 with one line for bad input
(nothing written), exit 1 with flagged partial results (STEM.partial.*) when an FMU stops
the run. Unwritable --out, unknown plot/record variables, reruns and Ctrl-C:
test_cli_nothing_lost.py."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cosim.results import load_result
from tests.cosim.conftest import interface_links, write_scenario

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

SHORT = """
description = "short"
stop_time = 0.1
step = 0.001
[parameters]
"controller.prop_on" = false
[[inputs]]
variable = "controller.z_ref"
time = [0.0, 0.05]
value = [0.0, 0.0005]
[output]
plot = ["plant.z", "plant.d[1]", "plant.i_meas[1]"]
"""


def maglev(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_run_writes_result_metadata_and_plot(product_system, tmp_path) -> None:
    scenario = write_scenario(tmp_path, "short", SHORT)
    done = maglev("run", scenario, "--out", tmp_path / "out", "--param", "plant.magnet_model=1")
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no progress bar when stderr is not a terminal
    csv, meta, png = (tmp_path / "out" / f"short.{ext}" for ext in ("csv", "json", "png"))
    assert all(p.is_file() for p in (csv, meta, png))
    assert str(csv) in done.stdout and str(png) in done.stdout
    result = load_result(csv)
    assert result.units["plant.d[1]"] == "m" and result.units["time"] == "s"
    assert len(result["time"]) == 101 and result["time"][-1] == pytest.approx(0.1)
    assert 0.1e-3 < result["plant.z"][-1] < 0.6e-3  # the 0.5 mm step is under way
    info = json.loads(meta.read_text())
    assert info["status"] == "completed" and not info["partial"]
    assert info["overrides"] == {"plant.magnet_model": "1"}
    assert set(info["fmus"]) == {"plant", "controller"}
    assert info["fmus"]["plant"]["guid"] and info["step"] == 0.001 and info["wall_seconds"] > 0


def test_output_interval_keeps_every_nth_point_and_no_plot_writes_no_png(product_system,
                                                                        tmp_path) -> None:
    scenario = write_scenario(tmp_path, "short", SHORT)
    every = maglev("run", scenario, "--out", tmp_path / "all", "--no-plot")
    sparse = maglev("run", scenario, "--out", tmp_path / "sparse", "--output-interval", "0.01",
                    "--no-plot")
    assert every.returncode == sparse.returncode == 0, every.stderr + sparse.stderr
    assert "plot" not in sparse.stdout and not list((tmp_path / "sparse").glob("*.png"))
    full, thin = (load_result(tmp_path / d / "short.csv") for d in ("all", "sparse"))
    assert len(full["time"]) == 101 and len(thin["time"]) == 11
    np.testing.assert_allclose(thin["time"], np.arange(11) * 0.01, rtol=0, atol=1e-12)
    for name in ("plant.z", "plant.d[1]", "controller.u_lev[1]"):
        np.testing.assert_array_equal(thin[name], full[name][::10])
    info = json.loads((tmp_path / "sparse" / "short.json").read_text())
    assert info["output_interval"] == pytest.approx(0.01) and info["rows"] == 11


@pytest.mark.parametrize("args, message", [
    (["run", "no-such-scenario"], "unknown scenario 'no-such-scenario'"),
    (["run", "{short}", "--param", "plant.body_mas=3"], "plant has no variable 'body_mas'"),
    (["run", "{short}", "--param", "plant.body_mass=heavy"], "'heavy' is not a valid Real value"),
    (["run", "{short}", "--param", "plant.magnet_model=cubic"],
     "'cubic' is not one of its choices 0 = linear, 1 = nonlinear"),  # the choices only
    (["run", "{short}", "--param", "nonsense"], "expected component.name=value"),
    (["run", "{short}", "--step", "0.0003"], "does not divide the run"),
    (["run", "{short}", "--output-interval", "0.0015"],
     "must be a positive integer multiple of the communication step"),
    (["run", "{broken}"], "not valid TOML"),
    (["run", "{short}", "--system", "{nowhere}"], "is not a system folder"),
    (["plot", "{nowhere}.csv"], "no result at"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(product_system, tmp_path,
                                                             args: list, message: str) -> None:
    short = write_scenario(tmp_path, "short", SHORT)
    broken = write_scenario(tmp_path, "broken", "stop_time = [\n")
    out = tmp_path / "out"
    done = maglev(*[a.format(short=short, broken=broken, nowhere=tmp_path / "nowhere")
                    for a in args], *(["--out", out] if args[0] == "run" else []))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert not out.exists()


#: a run that an FMU stops at t = 0.04 s (a load off the platform: the plant discards)
FAILING = SHORT + """
[[inputs]]
variable = "plant.payload_mass"
time = [0.0, 0.04]
value = [0.0, 10.0]
[[inputs]]
variable = "plant.payload_y"
time = [0.0]
value = [3.0]
"""


def test_fmu_failure_mid_run_exits_1_with_flagged_partial_results(product_system,
                                                                   tmp_path) -> None:
    scenario = write_scenario(tmp_path, "failing", FAILING)
    done = maglev("run", scenario, "--out", tmp_path / "out")
    assert done.returncode == 1
    assert "plant: fmi2DoStep returned discard at t=0.04 s" in done.stderr
    assert "off the platform" in done.stderr
    assert "maglev: run stopped at t=0.04 s (discard)" in done.stderr
    assert not (tmp_path / "out" / "failing.csv").exists()  # only complete runs get STEM.csv
    info = json.loads((tmp_path / "out" / "failing.partial.json").read_text())
    assert info["partial"] and info["status"] == "discard"
    assert info["reached_time"] == pytest.approx(0.04)
    result = load_result(tmp_path / "out" / "failing.partial.csv")
    assert len(result["time"]) == 41 and np.isfinite(result["plant.z"]).all()


def test_list_validate_and_plot(product_system, tmp_path) -> None:
    listed = maglev("list")
    assert listed.returncode == 0 and "feed-2m" in listed.stdout and "z-step" in listed.stdout
    validated = maglev("validate")
    assert (validated.returncode == 0
            and f"{len(interface_links())} connections" in validated.stdout)
    scenario = write_scenario(tmp_path, "short", SHORT)
    assert maglev("run", scenario, "--out", tmp_path / "out", "--quiet").returncode == 0
    png = tmp_path / "again.png"
    plotted = maglev("plot", tmp_path / "out" / "short.csv", "--variables", "plant.x",
                     "plant.v_x", "--out", png)
    assert plotted.returncode == 0 and png.stat().st_size > 10_000
    bad = maglev("plot", tmp_path / "out" / "short.csv", "--variables", "plant.nothing")
    assert bad.returncode == 2 and "not in the result: plant.nothing" in bad.stderr


def test_a_reader_that_goes_away_gets_no_traceback() -> None:
    """`maglev list | head -1` with head already gone: a pipe whose reader is closed."""
    import os

    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run([sys.executable, "-m", "cosim.cli", "list"], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    finally:
        os.close(write_end)
    assert done.returncode == 141 and done.stderr == "", done.stderr
