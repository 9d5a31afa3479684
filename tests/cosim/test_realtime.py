"""The live run's master parts (`cosim.realtime`): the pacer keeps one schedule (a late
step is caught up, a pause is not), stops at a recorded point; the manipulator checks a
change at once and applies it at the next communication point; a paced session from
the API takes changes from another thread, and its replay scenario gives its rows bit for
bit; `maglev run --real-time` paces a run and says how well."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import cosim
from cosim.master import simulate
from cosim.observers import StopRun
from cosim.realtime import LiveSession, ManipulationError, Pacer, pacing_metadata
from cosim.scenario import ScenarioError, load_scenario
from cosim.system import load_system
from cosim.wiring import ConfigurationError
from tests.cosim.conftest import write_scenario

ROOT = Path(__file__).resolve().parents[2]

H = 0.002  # s, the step of the pacer's unit tests


def attached(pacer: Pacer, steps: int, every: int = 1) -> Pacer:
    """The pacer as a run of ``steps`` steps of H, a row every ``every`` steps, sees it."""
    recorder = SimpleNamespace(due=lambda k: (k + 1) % every == 0)
    pacer.attach(SimpleNamespace(time_base=(0.0, H, steps, steps * H), recorder=recorder,
                                 interrupted=lambda: False))
    return pacer


def paced(pacer: Pacer, steps: int) -> float:
    """Wall seconds for ``steps`` steps that cost nothing."""
    started = time.perf_counter()
    for k in range(steps):
        pacer.step_complete(k, (k + 1) * H)
    return time.perf_counter() - started


def test_a_late_step_is_caught_up_not_stretched_into_the_schedule() -> None:
    """100 steps of 2 ms at 1x, step 10 late by 100 ms: the run still ends about 0.2 s
    after its first step (a stretched schedule would take 0.3 s), the steps after the late
    one did not wait, and the lag and the overruns say it was late."""
    pacer = attached(Pacer(1.0), 100)
    started = time.perf_counter()
    paced(pacer, 10)
    time.sleep(0.1)
    pacer.step_complete(10, 11 * H)
    assert pacer.behind  # and says so
    for k in range(11, 100):
        pacer.step_complete(k, (k + 1) * H)
    assert 0.19 < time.perf_counter() - started < 0.26
    stats = pacer.stats()
    assert stats["paced_steps"] == 100 and stats["lag_max"] > 0.09
    assert 1 <= stats["overruns"] <= 60  # the late step and the ones catching up
    assert stats["lag_p50"] < 0.01


def test_the_factor_scales_the_schedule_and_inf_does_not_wait() -> None:
    assert 0.09 < paced(attached(Pacer(2.0), 100), 100) < 0.16  # 0.2 s simulated at 2x
    fast = attached(Pacer(math.inf), 1000)
    assert paced(fast, 1000) < 0.1 and fast.stats()["paced_steps"] == 0  # 2 s simulated


def test_a_pause_holds_the_run_and_is_not_caught_up_afterwards() -> None:
    pacer = attached(Pacer(1.0), 100)
    pacer.pause()
    threading.Timer(0.15, pacer.resume).start()
    wall = paced(pacer, 100)
    assert 0.33 < wall < 0.45  # 0.15 s held, then the 0.2 s of the run at its pace
    assert pacer.stats()["paused_seconds"] > 0.13 and pacer.stats()["lag_max"] < 0.05


def test_a_single_step_while_paused_lets_exactly_one_step_run() -> None:
    pacer = attached(Pacer(math.inf), 10)
    pacer.pause()
    done: list[int] = []

    def run() -> None:
        for k in range(10):
            pacer.step_complete(k, (k + 1) * H)
            done.append(k)
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    time.sleep(0.1)
    assert done == []  # held at the first point
    pacer.step_once()
    time.sleep(0.1)
    assert done == [0]
    pacer.resume()
    thread.join(2)
    assert done == list(range(10))


def test_a_stop_ends_the_run_at_the_next_recorded_point() -> None:
    pacer = attached(Pacer(math.inf), 100, every=10)
    for k in range(3):
        pacer.step_complete(k, (k + 1) * H)
    pacer.request_stop("stopped by the test")
    for k in range(3, 9):  # not recorded: on to the next recorded point
        pacer.step_complete(k, (k + 1) * H)
    with pytest.raises(StopRun, match=r"stopped by the test at t=0.02 s"):
        pacer.step_complete(9, 10 * H)


@pytest.mark.parametrize("factor", [0, -1.0, math.nan, True, "2"])
def test_a_factor_that_is_not_a_positive_number_is_refused(factor) -> None:
    with pytest.raises(ValueError, match="real-time factor must be a number > 0"):
        Pacer(factor)
    with pytest.raises(ValueError, match="real-time factor must be a number > 0"):
        Pacer(1.0).set_factor(factor)


@pytest.fixture(scope="module")
def session(product_system) -> LiveSession:
    return LiveSession("z-step", factor=math.inf, stop_time=0.5)


@pytest.mark.parametrize("variable, value, match", [
    ("plant.payload_mas", 20.0, r"plant.payload_mas: not an input that can change .*\(did "
                                r"you mean 'plant.payload_mass'"),
    ("plant.u_lev[1]", 1.0, r"plant.u_lev\[1\]: not an input that can change while the run "
                            r"goes on \(fed by the connection from controller.u_lev\[1\]\)"),
    ("plant.body_mass", 40.0, r"plant.body_mass: not an input .*\(fixed parameter: set it for "
                              r"the whole run"),
    ("plant.z", 0.0, r"plant.z: not an input .*\(an output\)"),
    ("plant.payload_mass", 500.0, "plant.payload_mass: 500.0 is above its maximum 200 kg"),
    ("plant.payload_mass", math.nan, "plant.payload_mass: nan is not a valid Real value"),
    ("controller.lev_on", "maybe", "controller.lev_on: 'maybe' is not a valid Boolean"),
])
def test_a_change_is_checked_when_it_is_asked_for(session, variable, value, match) -> None:
    with pytest.raises(ManipulationError, match=match):
        session.manipulator.request(variable, value)


def test_the_controllable_inputs_are_the_unconnected_ones(session) -> None:
    listed = {c["name"]: c for c in session.manipulator.controllable()}
    assert {"plant.payload_mass", "plant.payload_x", "controller.lev_on", "controller.x_ref",
            "controller.z_ref", "controller.zero_power"} <= set(listed)
    assert not any(name.startswith(("plant.u_lev", "controller.d_meas")) for name in listed)
    assert listed["plant.payload_mass"]["unit"] == "kg"
    assert listed["plant.payload_mass"]["max"] == 200.0


@pytest.mark.slow  # FMUs, about 1.5 s at 5x real time
def test_a_paced_session_takes_changes_from_code_and_its_replay_gives_its_rows(
        product_system, tmp_path) -> None:
    """A thread places a 20 kg load once the session is past 0.3 s and stops it after
    0.6 s: the result shows the load from the communication point after the request; the
    rows before it equal a run without it; `replay.toml` gives the rows bit for bit."""
    live = cosim.LiveSession("z-step", factor=5.0, stop_time=2.0)

    def operator() -> None:
        while live.snapshot()[0] < 31:  # rows every 10 ms: past t = 0.3 s
            time.sleep(0.005)
        live.manipulator.request("plant.payload_mass", 20.0, source="test")
        live.manipulator.request("plant.payload_x", 0.2, source="test")
        while live.snapshot()[0] < 61:
            time.sleep(0.005)
        live.stop("stopped by the test")
    threading.Thread(target=operator, daemon=True).start()
    result = live.run()
    assert result.status == "stopped" and "stopped by the test" in result.message
    placed = result.metadata["manipulations"]
    assert [(m["variable"], m["value"], m["source"]) for m in placed] == [
        ("plant.payload_mass", 20.0, "test"), ("plant.payload_x", 0.2, "test")]
    at = placed[0]["time"]
    assert 0.3 < at < 0.4 and 0.6 <= result.metadata["reached_time"] < 0.7
    assert result.metadata["pacing"]["factor"] == 5.0 and result.metadata["pacing"]["paced_steps"]
    time_ = result.column("time")
    without = simulate(load_system(), live.scenario, stop_time=2.0, record=live.record,
                       output_interval=live.output_interval)
    before = time_ <= at  # the load acts from the step that starts at `at`
    np.testing.assert_array_equal(result.data[before], without.data[:len(time_)][before])
    gap = result.names.index("plant.d[1]")
    assert not np.array_equal(result.data[~before, gap], without.data[:len(time_)][~before, gap])

    paths = live.write(tmp_path)
    assert paths["csv"].name == "z-step.csv"  # a whole session, not a partial result
    assert json.loads(paths["json"].read_text())["manipulations"] == placed
    replay = load_scenario(paths["replay"])
    assert replay.end_time == result.metadata["reached_time"]
    again = simulate(load_system(), replay)
    assert again.status == "completed" and again.names == result.names
    np.testing.assert_array_equal(again.data, result.data)


def test_manipulations_in_a_scenario_are_checked(product_system, tmp_path) -> None:
    head = 'stop_time = 0.1\nstep = 0.001\n'
    bad = {
        'manipulations = [{ time = 0.05, variable = "plant.payload_mass", value = 1.0 }, '
        '{ time = 0.02, variable = "plant.payload_mass", value = 2.0 }]':
            (ScenarioError, r"manipulations\[1\]: times must not decrease"),
        'manipulations = [{ time = 0.05, variable = "plant.payload_mass" }]':
            (ScenarioError, r"manipulations\[0\] needs time, variable and value"),
        'manipulations = [{ time = 0.05, variable = "plant.u_lev[1]", value = 1.0 }]':
            (ConfigurationError, r"manipulation of plant.u_lev\[1\] at t=0.05 s: not an "
                                 r"unconnected input"),
        'manipulations = [{ time = 0.05, variable = "plant.payload_mass", value = -1.0 }]':
            (ConfigurationError, "manipulation of plant.payload_mass at t=0.05 s: -1.0 is "
                                 "below its minimum 0 kg"),
        'end_time = 0.0455\nmanipulations = []':
            (ConfigurationError, "end_time 0.0455 s is not a recorded communication point"),
    }
    for i, (lines, (error, match)) in enumerate(bad.items()):
        path = write_scenario(tmp_path, f"bad{i}", head + lines + "\n")
        with pytest.raises(error, match=match):
            simulate(load_system(), load_scenario(path))


@pytest.mark.slow  # FMUs: one whole `maglev run` process of 0.5 s at 2x real time
def test_maglev_run_real_time_paces_the_run_and_reports_its_lag(product_system,
                                                                 tmp_path) -> None:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "z-step", "--stop",
                           "0.5", "--real-time", "2", "--no-plot", "--quiet", "--out",
                           str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert time.perf_counter() - started > 0.25  # 0.5 s simulated at 2x real time
    assert "paced   2x real time: lag p50" in done.stdout
    pacing = json.loads((tmp_path / "z-step.json").read_text())["pacing"]
    assert pacing["factor"] == 2.0 and pacing["paced_steps"] == 500


@pytest.mark.slow  # FMUs, 5 s of a paced session
def test_the_readme_example_of_a_paced_session_runs(product_system, tmp_path, monkeypatch,
                                                    capsys) -> None:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Paced runs that take changes"):]
    example = section[section.index("```python\n") + 10:section.index("```\n", 10)]
    monkeypatch.chdir(tmp_path)
    exec(compile(example, "README.md (paced session)", "exec"), {})
    status, _, rest = capsys.readouterr().out.partition(" ")
    assert status == "stopped"
    assert "'variable': 'plant.payload_mass', 'value': 20.0, 'source': 'api'" in rest
    written = sorted(p.name for p in (tmp_path / "results" / "live-z-step").iterdir())
    assert written == ["replay.toml", "z-step.csv", "z-step.json"]


@pytest.mark.slow  # FMUs
def test_a_manipulator_needs_a_run_that_takes_changes_and_a_session_runs_once(
        product_system) -> None:
    live = LiveSession("z-step", factor=math.inf, stop_time=0.05)
    plain = load_scenario("z-step")  # manipulations None: its inputs only from its tables
    with pytest.raises(cosim.UsageError, match="a Manipulator needs a run whose scenario "
                                               "takes manipulations"):
        simulate(load_system(), plain, stop_time=0.05, observers=[live.manipulator])
    assert live.run().status == "completed"
    with pytest.raises(cosim.UsageError, match="a LiveSession runs once"):
        live.run()


def test_the_pacing_in_a_result_is_strict_json_and_a_step_while_running_is_no_step() -> None:
    fast = attached(Pacer(math.inf), 10)
    fast.step_once()  # not paused: nothing to let through later
    paced(fast, 10)
    recorded = pacing_metadata(fast)
    assert recorded["factor"] == "inf" and recorded["lag_p99"] is None
    json.dumps(recorded, allow_nan=False)  # no NaN or Infinity for a strict reader
    fast.pause()
    threading.Timer(0.2, fast.resume).start()
    started = time.perf_counter()
    fast.step_complete(0, H)
    assert time.perf_counter() - started > 0.15  # held: the earlier step_once was dropped
