"""`maglev sweep` as a hostile user meets it: damaged tables resumed to the serial
reference bit for bit, an edited study refused, mistakes refused before any run, designs
over the cap, a sweep in which every run failed, and a full disk (a small tmpfs, and a
simulated ENOSPC) that `--resume` finishes."""
from __future__ import annotations

import csv
import errno
import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim import sweep as sweeping
from cosim.study import StudyError, load_study
from cosim.sweep import SweepWriteError, check_table, columns_of, sweep

pytestmark = pytest.mark.slow  # FMUs, other processes

STUDY = """scenario = "z-step"
stop_time = {stop}
[factors]
"plant.payload_mass" = {payloads}
"plant.magnet_model" = [0, 1]
[metrics]
overshoot = {{ metric = "overshoot", variable = "plant.z", start = 0.0, target = 0.001 }}
min_gap = {{ metric = "min_gap" }}
peak_current = {{ metric = "peak_coil_current" }}
"""


def maglev(*args: object, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def cells(path: Path) -> list[list[str]]:
    """The table's text without its wall times (the only cells that differ between runs)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][-1] == "wall_seconds"
    return [row[:-1] for row in rows]


def reference_of(folder: Path, name: str, payloads: str, stop: float) -> tuple[Path, Path]:
    """A study file and its table from a serial sweep in this process."""
    path = folder / f"{name}.toml"
    path.write_text(STUDY.format(stop=stop, payloads=payloads))
    out = folder / f"{name}-reference"
    sweep(load_study(path), out, serial=True)
    return path, out


@pytest.fixture(scope="module")
def six(product_system, tmp_path_factory) -> tuple[Path, Path]:
    return reference_of(tmp_path_factory.mktemp("six"), "six", "[0.0, 10.0, 20.0]", 0.3)


def test_damaged_rows_are_run_again_to_the_serial_reference(six, tmp_path) -> None:
    study, reference = six
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    lines = (out / "runs.csv").read_bytes().split(b"\r\n")[:-1]
    assert len(lines) == 7
    bad = lines[1].split(b",")
    lines[1] = b",".join(bad[:6] + [b"abc"] + bad[7:])  # a bad cell: the overshoot
    lines[2] = lines[2].replace(b"completed", b"comp\x00eted")  # NUL bytes
    lines[3] = lines[3].replace(b"completed", b"finished")  # an unknown status
    lines[6] = lines[6][:lines[6].rindex(b",", 0, lines[6].rindex(b","))]  # torn, as a full disk
    lines[4:4] = [b"garbage, not a row", bytes(range(200, 256))]  # a garbage line, random bytes
    (out / "runs.csv").write_bytes(b"\r\n".join(lines))
    done = maglev("sweep", study, "--out", out, "--resume", "--serial", "--quiet")
    assert done.returncode == 0, done.stderr
    assert "6 of 6 runs in the table: 6 completed, 0 failed (4 run now, 2 finished before)" \
        in done.stdout
    assert ("6 row(s) of the table found were set aside into runs.set-aside.txt and run again: "
            "1 NUL bytes, 1 not UTF-8 text, 1 not a number, 2 torn, 1 unknown status"
            in done.stdout), done.stdout
    assert cells(out / "runs.csv") == cells(reference / "runs.csv")
    aside = (out / "runs.set-aside.txt").read_bytes()
    assert bytes(range(200, 256)) in aside and b"garbage, not a row" in aside


def test_an_edited_study_resumed_into_the_same_folder_exits_2_and_changes_nothing(
        six, tmp_path) -> None:
    study, reference = six
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    edited = tmp_path / "six.toml"
    edited.write_text(study.read_text().replace("stop_time = 0.3", "stop_time = 0.4"))
    done = maglev("sweep", edited, "--out", out, "--resume", "--serial", "--quiet")
    assert done.returncode == 2 and done.stdout == ""
    assert re.fullmatch(r"maglev: error: \S+runs.csv holds 6 run\(s\) of another study \(run id "
                        r"[0-9a-f]{16} is not in this design: the study, its scenario or the "
                        r"system changed\); the table is left as it was: choose another --out\n",
                        done.stderr), done.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_second_sweep_into_a_folder_being_written_exits_2_and_changes_nothing(
        six, tmp_path) -> None:
    """This process holds the folder's lock as a running sweep does; a `maglev sweep` into
    the same folder is refused with one line before it reads or writes anything."""
    study, reference = six
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    (out / "runs.csv").write_bytes((out / "runs.csv").read_bytes()[:-20])  # a torn row
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    fd = os.open(out / ".sweep.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        done = maglev("sweep", study, "--out", out, "--resume", "--serial", "--quiet")
    finally:
        os.close(fd)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr == f"maglev: error: another sweep is writing into {out}\n"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_sweep_holds_its_folder_locked_until_it_ends(six, tmp_path) -> None:
    study, _ = six
    out = tmp_path / "out"
    refused: list[bool] = []

    def try_the_lock(row: dict) -> None:
        fd = os.open(out / ".sweep.lock", os.O_RDWR | os.O_CREAT)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            refused.append(False)
        except BlockingIOError:
            refused.append(True)
        finally:
            os.close(fd)
    sweep(load_study(study), out, serial=True, on_row=try_the_lock)
    assert refused == [True] * 6
    with pytest.raises(sweeping.SweepBusyError, match="another sweep is writing into"):
        with sweeping._locked(out):
            sweep(load_study(study), out, serial=True, resume=True)
    fd = os.open(out / ".sweep.lock", os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # let go after the sweep
    os.close(fd)


def test_a_scheduler_that_cannot_be_reached_is_refused_before_the_folder_is_made(
        six, tmp_path, monkeypatch) -> None:
    import distributed

    def unreachable(address, timeout):
        raise OSError(f"Timed out trying to connect to {address} after {timeout} s")
    monkeypatch.setattr(distributed, "Client", unreachable)
    with pytest.raises(StudyError, match="cannot reach the Dask scheduler at tcp://10.0.0.5:8786: "
                                         "Timed out"):
        sweep(load_study(six[0]), tmp_path / "out", scheduler="tcp://10.0.0.5:8786")
    assert not (tmp_path / "out").exists()


def test_an_error_that_stops_the_loop_leaves_the_state_failed(six, tmp_path,
                                                               monkeypatch) -> None:
    """Neither Ctrl-C nor a failed write: study.json says the sweep failed (not "finished"),
    the table keeps the rows so far, and --resume finishes it."""
    study, reference = six
    out, real = tmp_path / "out", sweeping._serial

    def broken(study, system, pending, keep_series, finish, bar) -> None:
        real(study, system, pending[:2], keep_series, finish, bar)
        raise RuntimeError("a bug in the loop\nits second line")
    monkeypatch.setattr(sweeping, "_serial", broken)
    with pytest.raises(RuntimeError, match="a bug in the loop"):
        sweep(load_study(study), out, serial=True)
    meta = json.loads((out / "study.json").read_text())
    assert meta["state"] == "failed: RuntimeError: a bug in the loop" and meta["ran"] == 2
    monkeypatch.setattr(sweeping, "_serial", real)
    summary = sweep(load_study(study), out, serial=True, resume=True)
    assert (summary.ran, summary.skipped) == (4, 2)
    assert json.loads((out / "study.json").read_text())["state"] == "finished"
    assert cells(out / "runs.csv") == cells(reference / "runs.csv")


@pytest.mark.parametrize("lines, message", [
    ('"plant.nothing" = [1.0]', "factor plant.nothing: plant has no variable 'nothing'"),
    ('"plunt.k_theta" = [0.16]', "factor plunt.k_theta: the system has no component 'plunt'"),
    ('"plant.z" = [0.001]', "factor plant.z: plant.z is an output; only parameters and inputs"),
    ('"plant.k_theta" = ["0.16"]', "factor plant.k_theta: '0.16' is not a Real value"),
    ('"plant.magnet_model" = [0, 0.5]', "factor plant.magnet_model: 0.5 is not one of its "
                                        "choices 0 = linear, 1 = nonlinear"),
    ('"plant.k_theta" = [0.16]\n[metrics]\nx = { metric = "min_gap", start = "0.1" }',
     "metric x: option start takes a number, got '0.1'"),
    ('"plant.k_theta" = [0.16]', "step 0.0007 s does not divide the run from 0.0 s to 0.3 s"),
    ('"plant.k_theta" = [0.15, 0.16, 0.17]\n"plant.magnet_model" = [0, 1]',
     "the grid has 3 x 2 = 6 runs, more than the cap of 4 (--max-runs)"),
])
def test_mistakes_exit_2_before_any_run_with_nothing_written(product_system, tmp_path, lines,
                                                             message) -> None:
    path = tmp_path / "bad.toml"
    head = 'scenario = "z-step"\n' + ("stop_time = 0.3\nstep = 0.0007\n" if "0.0007" in message
                                      else "")
    metrics = "" if "[metrics]" in lines else '[metrics]\nm = { metric = "min_gap" }\n'
    path.write_text(head + "[factors]\n" + lines + "\n" + metrics)
    done = maglev("sweep", path, "--out", tmp_path / "out", "--max-runs", 4, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith("maglev: error: bad.toml: ") and message in done.stderr
    assert len(done.stderr.splitlines()) == 1, done.stderr
    assert not (tmp_path / "out").exists()


def test_a_design_over_the_default_cap_exits_2_at_once(tmp_path) -> None:
    path = tmp_path / "huge.toml"
    path.write_text('scenario = "z-step"\n[factors]\n' + "".join(
        f'"plant.p{k}" = {{ range = [0.0, 1.0], num = 100 }}\n' for k in range(5))
        + '[metrics]\nm = { metric = "min_gap" }\n')
    started = time.perf_counter()
    done = maglev("sweep", path, "--out", tmp_path / "out", timeout=60)
    print(f"refused a 1e10-run grid in {time.perf_counter() - started:.2f} s (a whole process)")
    assert done.returncode == 2 and done.stderr == (
        "maglev: error: huge.toml: the grid has 100 x 100 x 100 x 100 x 100 = 10000000000 "
        "runs, more than the cap of 1000000 (--max-runs)\n")
    assert not (tmp_path / "out").exists()


def test_a_sweep_in_which_every_run_failed_exits_1(product_system, tmp_path) -> None:
    path = tmp_path / "refused.toml"
    path.write_text(STUDY.format(stop=0.1, payloads="[0.0]").replace(
        "[metrics]", '"plant.skid_gap" = [0.002]\n[metrics]'))
    done = maglev("sweep", path, "--out", tmp_path / "out", "--serial", "--quiet")
    assert done.returncode == 1
    assert "2 of 2 runs in the table: 0 completed, 2 failed" in done.stdout
    assert done.stderr == "maglev: no run of the sweep completed (the table's messages say why)\n"


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of 8 KiB (two pages), remounted larger by calling the fixture's value."""
    folder = tmp_path / "small"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8k", "tmpfs", str(folder)],
                             capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({mounted.stderr.decode().strip()})")
    try:
        yield folder, lambda: subprocess.run(["mount", "-o", "remount,size=1m", str(folder)],
                                             check=True)
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def test_a_full_disk_ends_with_one_line_and_resume_finishes(product_system, tmp_path,
                                                            small_disk) -> None:
    folder, make_room = small_disk
    study, reference = reference_of(tmp_path, "many", "{ range = [0.0, 20.0], num = 20 }", 0.1)
    out = folder / "out"
    done = maglev("sweep", study, "--out", out, "--serial", "--quiet")
    assert done.returncode == 3 and done.stdout == ""
    found = re.fullmatch(r"maglev: error: cannot write \S+/out/runs.csv \(No space left on "
                         r"device\): the sweep stopped; runs.csv keeps (\d+) of 40 runs, each "
                         r"row whole, --resume runs the rest once it can write\n", done.stderr)
    assert found, done.stderr
    kept = int(found.group(1))
    table = check_table((out / "runs.csv").read_bytes(), columns_of(load_study(study)),
                        {r.run_id: r for r in load_study(study).runs(_digest())})
    assert 0 < kept < 40 and len(table.rows) == kept and not table.set_aside and table.clean_end
    make_room()
    again = maglev("sweep", study, "--out", out, "--serial", "--quiet", "--resume")
    assert again.returncode == 0, again.stderr
    assert f"({40 - kept} run now, {kept} finished before)" in again.stdout
    assert cells(out / "runs.csv") == cells(reference / "runs.csv")


def _digest() -> str:
    from cosim.sweep import bundle
    from cosim.system import load_system
    return bundle(load_system()).digest


def test_a_simulated_full_disk_stops_the_sweep_and_resume_finishes(six, tmp_path,
                                                                   monkeypatch) -> None:
    """ENOSPC from the fourth row on (os.write takes half of it, then fails)."""
    study, reference = six
    out = tmp_path / "out"
    real, rows = os.write, []

    def full(fd: int, data) -> int:
        if os.readlink(f"/proc/self/fd/{fd}").endswith("runs.csv"):
            rows.append(fd)
            if len(rows) > 3:
                real(fd, bytes(data[:len(data) // 2]))
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)
    monkeypatch.setattr(sweeping.os, "write", full)
    with pytest.raises(SweepWriteError, match=r"runs.csv \(No space left on device\): the sweep "
                                              r"stopped; runs.csv keeps 3 of 6 runs, each row "
                                              r"whole, resume=True runs the rest"):
        sweep(load_study(study), out, serial=True)
    monkeypatch.setattr(sweeping.os, "write", real)
    summary = sweep(load_study(study), out, serial=True, resume=True)
    assert (summary.ran, summary.skipped, summary.set_aside) == (3, 3, {})
    assert cells(out / "runs.csv") == cells(reference / "runs.csv")


def test_maglev_run_on_a_full_disk_exits_3_with_one_line(product_system, small_disk) -> None:
    folder, _ = small_disk
    done = maglev("run", "z-step", "--stop", "0.5", "--no-plot", "--quiet", "--out",
                  folder / "run")
    assert done.returncode == 3, done.stderr
    assert re.fullmatch(r"maglev: error: cannot write the result into \S+/run: .*No space left "
                        r"on device.*\n", done.stderr), done.stderr


def test_a_figure_that_cannot_be_written_is_one_error_with_the_table_whole(six, tmp_path,
                                                                          monkeypatch) -> None:
    import cosim.plot

    study, reference = six
    out = tmp_path / "out"
    shutil.copytree(reference, out)

    def full(study, rows, path, units=None):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    monkeypatch.setattr(cosim.plot, "plot_study", full)
    with pytest.raises(SweepWriteError, match=r"cannot write \S+summary.png \(No space left on "
                                              r"device\); runs.csv and study.json are complete$"):
        sweep(load_study(study), out, serial=True, resume=True)
    assert cells(out / "runs.csv") == cells(reference / "runs.csv")
