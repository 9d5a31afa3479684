"""`maglev run` loses nothing and misreports nothing: an unwritable --out and unknown
variables to plot or record are refused before any FMU work; a run that stops early never
replaces a complete result; Ctrl-C at any moment is exit 130, status "interrupted", the rows
so far in a valid CSV, no traceback and no FMU blamed."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim import cli, fmu, plot, results
from cosim.results import load_result
from tests.cosim.conftest import ROOT, write_scenario
from tests.cosim.test_cli import FAILING, SHORT, maglev

pytestmark = pytest.mark.slow  # FMUs, other processes or long co-simulations

#: runs `maglev run ...` with a marker on stderr when the FMU work reaches a phase, so a
#: test can send SIGINT in that phase rather than after a guessed delay
DRIVER = """
import sys
from cosim import cli

phase, argv = sys.argv[1], sys.argv[2:]
if phase == "start":  # in main(), which has yet to import numpy, fmpy, the FMUs
    dispatch = cli._dispatch

    def marked_dispatch(args):
        print("@phase", file=sys.stderr, flush=True)
        return dispatch(args)
    cli._dispatch = marked_dispatch
    cli.entry(argv)

from cosim import fmu
instantiate = fmu.Component.instantiate

def marked_instantiate(self):
    if phase == "instantiate" and self.name == "plant":
        print("@phase", file=sys.stderr, flush=True)
    instantiate(self)

fmu.Component.instantiate = marked_instantiate
if phase == "step":  # (importing it imports numba, which the FMUs would load later)
    from cosim import compiled_steps
    advance = compiled_steps.CompiledSteps.advance

    def marked_advance(self, k0, k1, time_base, interrupted):  # a chunk of the step loop
        if k0 <= round(0.2 / time_base[1]) < k1:
            print("@phase", file=sys.stderr, flush=True)
        advance(self, k0, k1, time_base, interrupted)
    compiled_steps.CompiledSteps.advance = marked_advance
cli.entry(argv)
"""


def no_fmu_work(monkeypatch) -> list:
    """Make loading an FMU a recorded failure; returns the record."""
    calls = []

    def refuse(self, *args, **kwargs):
        calls.append(args)
        raise AssertionError("an FMU was loaded")
    monkeypatch.setattr(fmu.Component, "__init__", refuse)
    return calls


# ----- 1. an unwritable --out is refused before the run -----

@pytest.mark.parametrize("where, reason", [
    ("{file}/sub", "{file} is a file, not a folder"),
    ("{file}", "{file} is a file, not a folder"),
    ("/proc/maglev-out", "cannot create files in /proc"),
])
def test_unwritable_out_is_refused_before_any_fmu_work(product_system, tmp_path, monkeypatch,
                                                       capsys, where: str, reason: str) -> None:
    file = tmp_path / "a-file"
    file.write_text("not a folder")
    short = write_scenario(tmp_path, "short", SHORT)
    calls = no_fmu_work(monkeypatch)
    out = where.format(file=file)
    assert cli.main(["run", str(short), "--out", out]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"maglev: error: --out {out}: ")
    assert reason.format(file=file) in lines[0]
    assert calls == [] and file.read_text() == "not a folder"


def test_unwritable_out_in_a_subprocess_is_one_line_without_traceback(product_system,
                                                                      tmp_path) -> None:
    (tmp_path / "a-file").write_text("")
    done = maglev("run", write_scenario(tmp_path, "short", SHORT),
                  "--out", tmp_path / "a-file" / "out")
    assert done.returncode == 2
    assert done.stderr.strip() == (f"maglev: error: --out {tmp_path}/a-file/out: "
                                   f"{tmp_path}/a-file is a file, not a folder")
    assert done.stdout == ""


# ----- 4. unknown variables to plot or record -----

@pytest.mark.parametrize("output, message", [
    ('plot = ["plant.z", "plant.nothing"]',
     "plot variable plant.nothing: plant has no variable 'nothing'"),
    ('plot = [["plant.x", "pump.x"]]', "plot variable pump.x: 'pump.x' is not "),
    ('plot = ["controller.z_ref"]',
     "plot variable controller.z_ref is a Real input; only numeric outputs are recorded"),
    ('plot = ["plant.z", "plant.d[1]"]\nrecord = ["plant.z"]',
     "plot variable plant.d[1] is not in the record list"),
    ('record = ["plant.z", "plant.zz"]',
     "recorded variable plant.zz: plant has no variable 'zz'"),
])
def test_unknown_plot_or_record_variable_is_exit_2_before_the_run(
        product_system, tmp_path, monkeypatch, capsys, output: str, message: str) -> None:
    text = SHORT.replace('plot = ["plant.z", "plant.d[1]", "plant.i_meas[1]"]', output)
    short = write_scenario(tmp_path, "short", text)
    instantiated = []

    def refuse(self) -> None:
        instantiated.append(self)
        raise AssertionError("an FMU was instantiated")
    monkeypatch.setattr(fmu.Component, "instantiate", refuse)
    out = tmp_path / "out"
    assert cli.main(["run", str(short), "--out", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert instantiated == [] and not out.exists()


# ----- 2. a run that stops early never replaces a complete result -----

def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_a_failing_rerun_keeps_the_complete_result_and_writes_beside_it(product_system,
                                                                         tmp_path) -> None:
    (tmp_path / "ok").mkdir()
    (tmp_path / "bad").mkdir()
    good = write_scenario(tmp_path / "ok", "short", SHORT)
    bad = write_scenario(tmp_path / "bad", "short", FAILING)  # same name: same files
    out = tmp_path / "out"
    assert maglev("run", good, "--out", out).returncode == 0
    complete = snapshot(out)
    assert set(complete) == {"short.csv", "short.json", "short.png"}

    failed = maglev("run", bad, "--out", out)
    assert failed.returncode == 1
    assert "plant: fmi2DoStep returned discard at t=0.04 s" in failed.stderr
    assert str(out / "short.partial.csv") in failed.stdout
    after = snapshot(out)
    assert {name: after[name] for name in complete} == complete  # byte for byte
    assert set(after) - set(complete) == {"short.partial.csv", "short.partial.json",
                                          "short.partial.png"}
    info = json.loads((out / "short.partial.json").read_text())
    assert info["status"] == "discard" and info["partial"] and info["csv"] == "short.partial.csv"
    partial = load_result(out / "short.partial.csv")
    assert len(partial["time"]) == 41 and partial["time"][-1] == pytest.approx(0.04)
    assert json.loads((out / "short.json").read_text())["status"] == "completed"

    assert maglev("run", good, "--out", out, "--param", "plant.body_mass=40").returncode == 0
    assert set(snapshot(out)) == {"short.csv", "short.json", "short.png"}  # stale partial gone
    assert json.loads((out / "short.json").read_text())["overrides"] == {
        "plant.body_mass": "40"}
    assert not list(out.glob(".*"))  # no temporary files


def test_write_result_names_and_cleans_up(tmp_path) -> None:
    """Library level: completed -> STEM.*, stopped early -> STEM.partial.*; an error while
    writing renames nothing and leaves no temporary file."""
    from tests.cosim.test_results import result

    write_result = results.write_result
    paths = write_result(result(), tmp_path, "run", plot=lambda p: p.write_bytes(b"png"))
    assert sorted(p.name for p in paths.values()) == ["run.csv", "run.json", "run.png"]
    complete = snapshot(tmp_path)
    partial = write_result(result("error"), tmp_path, "run")
    assert partial == {"csv": tmp_path / "run.partial.csv", "json": tmp_path / "run.partial.json"}
    assert {n: b for n, b in snapshot(tmp_path).items() if n in complete} == complete

    def broken_plot(path: Path) -> None:
        path.write_bytes(b"half")
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        write_result(result(), tmp_path, "run", plot=broken_plot)
    assert snapshot(tmp_path) == {**complete, "run.partial.csv": partial["csv"].read_bytes(),
                                  "run.partial.json": partial["json"].read_bytes()}
    with pytest.raises(results.ResultFolderError, match="is a file, not a folder"):
        results.check_folder(tmp_path / "run.csv" / "deeper")


# ----- 3. Ctrl-C: exit 130, status "interrupted", the rows so far, no traceback -----

def interrupt_at(phase: str, out: Path, signals: int = 1, apart: float = 0.03
                 ) -> subprocess.CompletedProcess:
    """Run z-step for long under DRIVER and send SIGINT once it reports ``phase`` (and
    ``signals - 1`` more, ``apart`` seconds after each other)."""
    process = subprocess.Popen(
        [sys.executable, "-c", DRIVER, phase, "run", "z-step", "--stop", "60", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        first = process.stderr.readline()
        assert first == "@phase\n", first + process.stderr.read()
        for k in range(signals):
            if k:
                time.sleep(apart)
            process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def assert_interrupted(done: subprocess.CompletedProcess, out: Path) -> tuple[dict, dict]:
    assert done.returncode == 130, done.stderr
    assert "Traceback" not in done.stderr and "fatal" not in done.stderr, done.stderr
    assert "maglev: interrupted by the user" in done.stderr
    assert not (out / "z-step.csv").exists()  # a stopped run is never the complete result
    info = json.loads((out / "z-step.partial.json").read_text())
    assert info["status"] == "interrupted" and info["partial"], info
    loaded = load_result(out / "z-step.partial.csv")
    assert len(loaded["time"]) == info["rows"]
    assert not list(out.glob(".*"))
    return info, loaded.columns


def test_ctrl_c_inside_an_fmu_callback_is_a_request_not_a_traceback(monkeypatch) -> None:
    """A Ctrl-C inside the FMU logger callback cannot propagate through ctypes. Raised by
    the handler inside a C function (``dict.get``), it comes out as SystemError with the
    KeyboardInterrupt as its context: both are taken as the request (seen in CI at 0.03 s
    between two Ctrl-C), and any other error in a callback is still reported."""
    import ctypes
    from cosim.interrupts import held_interrupts

    def wrapped() -> None:
        error = SystemError("<method 'get' of 'dict' objects> returned a result with an "
                            "exception set")
        error.__context__ = KeyboardInterrupt()
        raise error

    def other() -> None:
        raise ValueError("not a Ctrl-C")
    reported: list[BaseException] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda info: reported.append(info.exc_value))
    for body in (lambda: (_ for _ in ()).throw(KeyboardInterrupt), wrapped):
        with held_interrupts() as interrupt:
            ctypes.CFUNCTYPE(None)(body)()
            assert interrupt.requested
    assert reported == []
    with held_interrupts() as interrupt:
        ctypes.CFUNCTYPE(None)(other)()
        assert not interrupt.requested
    assert [str(e) for e in reported] == ["not a Ctrl-C"]


def test_ctrl_c_right_after_start(product_system, tmp_path) -> None:
    done = interrupt_at("start", tmp_path / "out")
    assert done.returncode == 130, done.stderr
    assert "Traceback" not in done.stderr and "fatal" not in done.stderr, done.stderr
    if not (tmp_path / "out").exists():  # the usual case: still importing, nothing written
        assert done.stderr == "maglev: interrupted\n"
    else:
        assert_interrupted(done, tmp_path / "out")


def test_ctrl_c_during_instantiation(product_system, tmp_path) -> None:
    done = interrupt_at("instantiate", tmp_path / "out")
    info, _ = assert_interrupted(done, tmp_path / "out")
    assert info["rows"] == 0 and info["reached_time"] is None
    assert "before the first communication point" in done.stderr


@pytest.mark.parametrize("apart", [0.03, 0.15, 0.2])
def test_a_second_ctrl_c_is_still_interrupted_not_fatal(product_system, tmp_path,
                                                        apart: float) -> None:
    """The first Ctrl-C comes while the plant instantiates; the second inside the FMU's
    instantiation (which takes about 0.1 s), or later, as the run ends and its result is
    written: each time the run's own message and exit code 130. On this machine the
    second at 0.15 s gave "maglev: interrupted" (it came while the plot worker ended) and
    at 0.2 s an end by SIGINT (the interpreter shutting down), before those were held."""
    done = interrupt_at("instantiate", tmp_path / "out", signals=2, apart=apart)
    info, _ = assert_interrupted(done, tmp_path / "out")
    assert info["rows"] == 0 and "fatal" not in info["message"]


def test_ctrl_c_while_stepping_keeps_the_rows_so_far(product_system, tmp_path) -> None:
    done = interrupt_at("step", tmp_path / "out")
    info, columns = assert_interrupted(done, tmp_path / "out")
    t = columns["time"]
    assert info["rows"] > 200 and t[-1] == pytest.approx(info["reached_time"]) and t[-1] < 60
    np.testing.assert_allclose(np.diff(t), 0.001, rtol=1e-9)
    assert np.isfinite(columns["plant.z"]).all()
    assert f"reached t={info['reached_time']:.9g} s" in done.stderr


@pytest.mark.parametrize("target", ["plot", "write"])
def test_ctrl_c_while_writing_or_plotting(product_system, tmp_path, monkeypatch, capsys,
                                          target: str) -> None:
    short = write_scenario(tmp_path, "short", SHORT)
    out = tmp_path / "out"
    assert cli.main(["run", str(short), "--out", str(out)]) == 0
    complete = snapshot(out)
    capsys.readouterr()

    calls = []

    def interrupt_first(original):
        def patched(*args, **kwargs):
            calls.append(args)
            if len(calls) == 1:
                raise KeyboardInterrupt
            return original(*args, **kwargs)
        return patched
    if target == "plot":  # drawn by the plot worker, while this process waits for it
        monkeypatch.setattr(subprocess.Popen, "communicate",
                            interrupt_first(subprocess.Popen.communicate))
        monkeypatch.setattr(plot, "plot_result", interrupt_first(plot.plot_result))
    else:
        monkeypatch.setattr(results, "write_result", interrupt_first(results.write_result))
    assert cli.main(["run", str(short), "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "Traceback" not in err and "while the result was written" in err
    if target == "plot":  # the Ctrl-C came while waiting for the worker, not in-process
        assert isinstance(calls[0][0], subprocess.Popen)
    after = snapshot(out)
    assert {n: after[n] for n in complete} == complete
    assert set(after) - set(complete) == {"short.partial.csv", "short.partial.json"}
    info = json.loads((out / "short.partial.json").read_text())
    assert info["status"] == "interrupted" and info["rows"] == 101
    assert len(load_result(out / "short.partial.csv")["time"]) == 101


def test_ctrl_c_again_while_the_partial_result_is_written(product_system, tmp_path,
                                                          monkeypatch, capsys) -> None:
    short = write_scenario(tmp_path, "short", SHORT)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(results, "write_result", interrupted)
    assert cli.main(["run", str(short), "--out", str(tmp_path / "out")]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["maglev: interrupted again while the partial result was written; "
                   "nothing of this run was written"]
