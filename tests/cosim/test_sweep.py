"""`maglev sweep` on Dask: the same metrics as serial runs, bitwise; a real scheduler and
workers; a worker killed mid-sweep; Ctrl-C (to the whole process group, as a terminal
sends it) and --resume; refused values recorded as failed."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from cosim import metrics
from cosim.fmu import KeptInstances
from cosim.master import simulate
from cosim.scenario import load_scenario
from cosim.results import load_result
from cosim.study import Study, load_study
from cosim.sweep import dask_processes, read_table, sweep
from cosim.system import load_system

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

ROOT = Path(__file__).resolve().parents[2]
METRICS = """
[metrics]
overshoot = { metric = "overshoot", variable = "plant.z", start = 0.2, target = 0.001 }
min_gap = { metric = "min_gap" }
peak_current = { metric = "peak_coil_current" }
"""


def write_study(folder: Path, name: str, payloads: str, stop: float, models: str = "[0, 1]",
                extra: str = "") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f'scenario = "z-step"\nstop_time = {stop}\n[factors]\n'
                    f'"plant.payload_mass" = {payloads}\n"plant.magnet_model" = {models}\n'
                    + extra + METRICS)
    return path


def serial_metrics(study: Study, factors: dict) -> dict[str, float]:
    """What one `maglev run` of these values gives: new instances, the same metrics."""
    result = simulate(load_system(), study.scenario, overrides={**study.parameters, **factors},
                      stop_time=study.stop_time)
    assert result.completed, result.message
    return {m.column: metrics.METRICS[m.metric](result, **m.options) for m in study.metrics}


def maglev(*args: object, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def test_kept_instances_give_the_results_of_new_ones(product_system) -> None:
    system, scenario = load_system(), load_scenario("z-step")
    fresh = simulate(system, scenario, stop_time=0.3)
    kept = KeptInstances()
    try:
        other = simulate(system, scenario, stop_time=0.3, overrides={"plant.k_theta": 0.17},
                         instances=kept)
        # within its declared range (the master's checks pass it), refused by the model
        refused = simulate(system, scenario, stop_time=0.3,
                           overrides={"plant.skid_gap": 0.002}, instances=kept)
        again = simulate(system, scenario, stop_time=0.3, instances=kept)
    finally:
        kept.close()
    assert other.completed and not np.array_equal(other.data, fresh.data)
    assert refused.status == "error" and "skid_gap" in refused.message
    # the plant that refused and the controller it left in initialization mode (where
    # fmi2Terminate is not allowed) were freed and loaded anew
    assert kept.loaded == 4
    assert again.metadata["warnings"] == fresh.metadata["warnings"]
    np.testing.assert_array_equal(again.data, fresh.data)


def test_local_cluster_equals_serial_runs_and_records_refused_values(product_system,
                                                                      tmp_path) -> None:
    # a skid gap below the nominal gap: within its declared range, refused by the model
    study = load_study(write_study(tmp_path, "quick", "[0.0, 20.0, 10.0]", 0.4, models="[1]",
                                   extra='"plant.skid_gap" = [0.006, 0.002]\n'))
    out = tmp_path / "out"
    summary = sweep(study, out, workers=2, keep_series=True)
    assert not summary.interrupted and summary.ran == 6
    header, rows = read_table(out / "runs.csv")
    assert header[:4] == ["run_id", "index", "plant.payload_mass", "plant.magnet_model"]
    assert [r["index"] for r in rows] == list(range(6))
    done = [r for r in rows if r["status"] == "completed"]
    assert len(done) == 3
    for row in done:
        factors = {f.variable: row[f.variable] for f in study.factors}
        expected = serial_metrics(study, factors)
        assert {m: row[m] for m in expected} == expected  # bitwise, through the CSV
        series = load_result(out / "series" / f"{row['run_id']}.csv")
        assert series.metadata["overrides"]["plant.payload_mass"] == str(row["plant.payload_mass"])
    refused = [r for r in rows if r["status"] != "completed"]
    assert [r["plant.skid_gap"] for r in refused] == [0.002, 0.002, 0.002]
    for row in refused:
        assert row["status"] == "error" and row["overshoot"] is None
        assert "skid_gap (0.002 m) must exceed nominal_gap" in row["message"]
    meta = json.loads((out / "study.json").read_text())
    assert meta["state"] == "finished" and meta["counts"] == {"completed": 3, "error": 3}
    assert meta["fmus"] == {c.name: read_model_description(str(c.source)).guid
                            for c in load_system().components}
    assert {"dask", "distributed", "fmpy", "numpy"} <= set(meta["versions"])
    assert (out / "summary.png").stat().st_size > 10_000


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> str:
    """A real `dask scheduler` and `dask worker` (2 processes, 1 thread each) on 127.0.0.1."""
    with dask_processes(tmp_path_factory.mktemp("dask")) as address:
        yield address


def test_sweep_through_a_running_scheduler(product_system, cluster, tmp_path) -> None:
    path = write_study(tmp_path, "two", "[0.0, 20.0]", 0.3, models="[1]")
    run = maglev("sweep", path, "--scheduler", cluster, "--out", tmp_path / "out", "--quiet")
    stdout, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stderr
    assert "2 of 2 runs in the table: 2 completed" in stdout
    _, rows = read_table(tmp_path / "out" / "runs.csv")
    assert [r["status"] for r in rows] == ["completed", "completed"]
    assert json.loads((tmp_path / "out" / "study.json").read_text())["where"] == cluster
    study = load_study(path)
    assert {m.column: rows[1][m.column] for m in study.metrics} == serial_metrics(
        study, {"plant.payload_mass": 20.0, "plant.magnet_model": 1})


def test_a_killed_worker_does_not_lose_runs(product_system, cluster, tmp_path) -> None:
    from distributed import Client

    study = load_study(write_study(tmp_path, "six", "[0.0, 10.0, 20.0]", 1.0))
    killed: dict = {}

    def kill_a_busy_worker(row: dict) -> None:
        if killed:
            return
        with Client(cluster, timeout=30) as client:
            busy = {w: keys for w, keys in client.processing().items() if keys}
            worker, keys = next(iter(busy.items()))
            pid = client.run(os.getpid, workers=[worker])[worker]
        os.kill(pid, signal.SIGKILL)
        killed.update(pid=pid, run=str(keys[0]).removeprefix("maglev-run-"))

    summary = sweep(study, tmp_path / "out", scheduler=cluster, on_row=kill_a_busy_worker)
    _, rows = read_table(tmp_path / "out" / "runs.csv")
    assert killed and len(rows) == 6 and summary.ran == 6
    assert all(r["status"] == "completed" for r in rows), [r["message"] for r in rows]
    assert killed["run"] in {r["run_id"] for r in rows}
    with pytest.raises(ProcessLookupError):
        os.kill(killed["pid"], 0)


def test_interrupted_sweep_resumes_with_only_the_missing_runs(product_system, tmp_path) -> None:
    path = write_study(tmp_path, "eight", "[0.0, 10.0, 20.0, 30.0]", 1.0)
    out = tmp_path / "out"
    run = maglev("sweep", path, "--workers", "2", "--out", out, "--quiet",
                 start_new_session=True)
    table = out / "runs.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        if table.exists() and len(table.read_text().splitlines()) >= 2:
            break
        time.sleep(0.02)
    os.killpg(run.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the workers get it too
    stdout, stderr = run.communicate(timeout=120)
    assert run.returncode == 130, stderr
    assert "--resume` runs the rest" in stderr and "Traceback" not in stderr
    _, before = read_table(table)
    assert 1 <= len(before) < 8
    assert json.loads((out / "study.json").read_text())["state"] == "interrupted"
    again = maglev("sweep", path, "--workers", "2", "--out", out, "--quiet", "--resume")
    stdout, stderr = again.communicate(timeout=300)
    assert again.returncode == 0, stderr
    k = len(before)
    assert f"({8 - k} run now, {k} finished before)" in stdout
    _, after = read_table(table)
    assert [r["index"] for r in after] == list(range(8))
    assert all(r["status"] == "completed" for r in after)
    kept = {r["run_id"]: r for r in after}
    for row in before:  # the finished runs were not run again
        assert kept[row["run_id"]] == row
    rerun = maglev("sweep", path, "--serial", "--out", out, "--quiet")
    _, stderr = rerun.communicate(timeout=120)
    assert rerun.returncode == 2 and "--resume finishes it, or choose another --out" in stderr


def test_a_sweep_quiets_dask_and_its_event_loop_until_it_ends(caplog) -> None:
    """The log lines of Dask's client, its tornado loop and asyncio are off while a sweep
    runs (a Ctrl-C once printed a tornado callback's traceback), and back afterwards."""
    import logging

    from cosim.sweep import quieted_logs

    with quieted_logs():
        for name in ("distributed.client", "tornado.application", "asyncio", "cosim.master"):
            logging.getLogger(name).error("noise from %s", name)
    logging.getLogger("tornado.application").error("after the sweep")
    assert [record.getMessage() for record in caplog.records] == ["after the sweep"]


def test_bad_sweeps_stop_before_any_run_with_one_line(product_system, tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('scenario = "z-step"\n[factors]\n"plant.k_theta" = [0.16]\n[metrics]\n'
                    'x = { metric = "mean", variable = "plant.nothing" }\n')
    write_study(tmp_path, "two", "[0.0]", 0.1)
    for args, message in (
            ((path, "--serial"), "metric x reads plant.nothing, which is not a numeric output"),
            (("nope",), "unknown study 'nope'; known: feed-robustness, margins, payload"),
            (("payload", "--workers", "0"), "--workers must be >= 1"),
            (("payload", "--scheduler", "tcp://127.0.0.1:1", "--serial"), "drop --workers"),
            ((path.with_name("two.toml"), "--scheduler", "tcp://127.0.0.1:9"),
             "cannot reach the Dask scheduler at tcp://127.0.0.1:9")):
        done = maglev("sweep", *args, "--out", tmp_path / "out")
        stdout, stderr = done.communicate(timeout=120)
        assert done.returncode == 2 and message in stderr, stderr
        assert len(stderr.strip().splitlines()) == 1 and stdout == ""
    assert not (tmp_path / "out").exists()  # the scheduler is reached before it is made


def test_a_choice_factor_by_name_runs_as_by_number(product_system, tmp_path) -> None:
    """``["linear", "nonlinear"]`` passes the checks, is kept by name in the table and its
    runs give the metrics of ``[0, 1]``; the heat map labels the names."""
    tables = {}
    for models in ('["linear", "nonlinear"]', "[0, 1]"):
        out = tmp_path / models[1:3]
        summary = sweep(load_study(write_study(tmp_path, "s", "[0.0, 20.0]", 0.2, models)),
                        out, serial=True)
        assert summary.ran == 4 and (out / "summary.png").is_file()
        tables[models] = read_table(out / "runs.csv")[1]
    by_name, by_number = tables.values()
    assert [r["plant.magnet_model"] for r in by_name] == ["linear", "nonlinear"] * 2
    assert [r["status"] for r in by_name] == ["completed"] * 4
    for named, numbered in zip(by_name, by_number):
        assert [named[m] for m in ("overshoot", "min_gap", "peak_current")] == \
            [numbered[m] for m in ("overshoot", "min_gap", "peak_current")]
    assert by_name[0]["min_gap"] != by_name[1]["min_gap"]  # the model did change the run
