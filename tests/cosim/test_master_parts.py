"""The master's parts (wiring, exchange, algorithms, recorder, call timer) against fake
components: what each algorithm passes when, what is read when, what is recorded."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np
import pytest

from cosim import scenario as scenario_module
from cosim.algorithms import Exchange, Scheduled, initialize
from cosim.observers import CallTimer, Recorder
from cosim.scenario import InputTable, Scenario
from cosim.system import ComponentSpec, Connection, SystemSpec
from cosim.wiring import DO_STEP, GET, SET, ConfigurationError, Plan, schedule


def variable(name: str, ref: int, causality: str, type_: str = "Real") -> SimpleNamespace:
    return SimpleNamespace(name=name, valueReference=ref, causality=causality, type=type_,
                           unit="", description="")


class Counter:
    """A fake FMU: output ``y`` is the number of steps taken plus its input ``u`` at the
    last step; ``spare`` (an output no connection uses) is -y. Logs every call."""

    def __init__(self, name: str, calls: list[tuple]) -> None:
        self.name, self.calls = name, calls
        self.variables = {v.name: v for v in (variable("u", 0, "input"),
                                              variable("y", 1, "output"),
                                              variable("spare", 2, "output"))}
        self.steps, self.u, self.y, self.instantiated = 0, 0.0, 0.0, False

    def reader(self, type_: str, refs: list[int]) -> Callable[[], list]:
        def read() -> list:
            self.calls.append((self.name, "get", tuple(refs)))
            return [{1: self.y, 2: -self.y}[r] for r in refs]
        return read

    def writer(self, type_: str, refs: list[int]) -> Callable[[list], None]:
        def write(values: list) -> None:
            self.calls.append((self.name, "set", tuple(values)))
            self.u = values[0]
        return write

    def stepper(self) -> Callable[[float, float], None]:
        def step(t: float, h: float) -> None:
            self.calls.append((self.name, "doStep", t))
            self.steps += 1
            self.y = self.steps + self.u
        return step

    def set(self, values: dict[str, Any]) -> None:
        self.calls.append((self.name, "set", tuple(values.items())))
        if "u" in values:
            self.u = values["u"]

    def instantiate(self) -> None:
        self.instantiated = True

    def setup(self, t0: float, stop: float) -> None:
        self.calls.append((self.name, "setup", t0))

    def exit_initialization(self) -> None:
        self.calls.append((self.name, "exit", None))
        self.y = 100.0 + self.u  # initial output: from the initial input


def wired(record: list[str], tables: tuple = ()) -> tuple[Plan, dict[str, Counter], list]:
    """a.y -> b.u; a.u from ``tables``."""
    calls: list[tuple] = []
    components = {name: Counter(name, calls) for name in ("a", "b")}
    system = SystemSpec("fake", Path("fake.ssd"),
                        [ComponentSpec("a", Path("a.fmu")), ComponentSpec("b", Path("b.fmu"))],
                        [Connection("a", "y", "b", "u")])
    scenario = Scenario("fake", Path("fake.toml"), "", stop_time=1.0, step=0.1, inputs=tables)
    return Plan(["a", "b"], components, system, scenario, record), components, calls


def test_each_algorithm_is_one_table_of_calls_and_an_unknown_one_is_named() -> None:
    assert schedule("gauss-seidel", ["a", "b"]) == [
        ("a", SET), ("a", DO_STEP), ("a", GET), ("b", SET), ("b", DO_STEP), ("b", GET)]
    assert schedule("jacobi", ["a", "b"]) == [
        ("a", SET), ("b", SET), ("a", DO_STEP), ("b", DO_STEP), ("a", GET), ("b", GET)]
    assert set(scenario_module.ALGORITHMS) == {"gauss-seidel", "jacobi"}
    with pytest.raises(ConfigurationError, match="algorithm must be one of .* got 'newton'"):
        schedule("newton", ["a", "b"])


@pytest.mark.parametrize("algorithm, lag", [("gauss-seidel", 0), ("jacobi", 1)])
def test_gauss_seidel_passes_this_steps_outputs_and_jacobi_the_last_ones(
        algorithm: str, lag: int) -> None:
    plan, components, _ = wired(["a.y", "b.y"])
    exchange = Exchange(plan, components)
    initialize(exchange, {"a": {}, "b": {}}, 0.0, 1.0, lambda: None)
    assert components["b"].u == 100.0  # b starts from a's initial output
    step = Scheduled(exchange, algorithm)
    for k in range(5):
        step.step(0.1 * k, 0.1, recorded=True)
    a, b = components["a"], components["b"]
    assert a.y == 5.0
    # b's input at its k-th step is a.y after a's k-th step (Gauss-Seidel) or before it
    assert b.u == 5.0 - lag
    assert exchange.values["b"]["Real"] == [b.y]


def test_initialization_order_and_scenario_inputs_at_the_start_time() -> None:
    table = InputTable("a.u", (0.0, 0.5), (2.0, 7.0))
    plan, components, calls = wired(["b.y"], (table,))
    exchange = Exchange(plan, components)
    initialize(exchange, {"a": {}, "b": {}}, 0.0, 1.0, lambda: None)
    exits = [c[0] for c in calls if c[1] == "exit"]
    assert exits == ["a", "b"]
    assert components["a"].u == 2.0 and components["b"].u == 102.0
    step = Scheduled(exchange, "gauss-seidel")
    for k in range(6):
        step.step(0.1 * k, 0.1, recorded=False)
    assert components["a"].u == 7.0  # the table's value at t_5 = 0.5 s, set for that step


def test_only_recorded_points_read_the_outputs_no_connection_needs() -> None:
    plan, components, calls = wired(["a.spare", "b.y"])
    exchange = Exchange(plan, components)
    initialize(exchange, {"a": {}, "b": {}}, 0.0, 1.0, lambda: None)
    step = Scheduled(exchange, "gauss-seidel")
    calls.clear()
    step.step(0.0, 0.1, recorded=False)
    assert ("a", "get", (1,)) in calls and ("a", "get", (1, 2)) not in calls
    calls.clear()
    step.step(0.1, 0.1, recorded=True)
    assert ("a", "get", (1, 2)) in calls


def test_recorder_keeps_the_start_every_nth_point_and_the_last() -> None:
    plan, components, _ = wired(["b.y", "a.spare"])
    exchange = Exchange(plan, components)
    recorder = Recorder(plan, exchange.values, n_steps=10, every=3)
    initialize(exchange, {"a": {}, "b": {}}, 0.0, 1.0, lambda: None)
    recorder.record(0.0)
    step = Scheduled(exchange, "gauss-seidel")
    for k in range(10):
        step.step(0.1 * k, 0.1, recorder.due(k))
        recorder.step_complete(k, 0.1 * (k + 1))
    table = recorder.table
    assert plan.names == ["time", "b.y", "a.spare"]
    np.testing.assert_allclose(table[:, 0], [0.0, 0.3, 0.6, 0.9, 1.0])
    # a.y = k after k steps; b.y = its steps + a.y of the same step = 2 k
    np.testing.assert_array_equal(table[1:, 1], [6.0, 12.0, 18.0, 20.0])
    np.testing.assert_array_equal(table[1:, 2], [-3.0, -6.0, -9.0, -10.0])
    assert table[0, 1] == 200.0 and table[0, 2] == -100.0  # initial outputs


def test_call_timer_counts_and_times_every_wrapped_call() -> None:
    ticks = iter(range(1000))
    timer = CallTimer(clock_=lambda: float(next(ticks)))
    plan, components, _ = wired(["b.y"])
    exchange = Exchange(plan, components, [timer])
    initialize(exchange, {"a": {}, "b": {}}, 0.0, 1.0, lambda: None)
    step = Scheduled(exchange, "jacobi")
    for k in range(4):
        step.step(0.1 * k, 0.1, recorded=True)
    assert timer.calls[("a", "doStep")] == timer.calls[("b", "doStep")] == 4
    # b's inputs: once before the first step, then once per step; a has none connected
    assert timer.calls[("b", "set")] == 5 and ("a", "set") not in timer.calls
    assert timer.seconds[("a", "doStep")] == 4.0  # one tick per call


def test_a_scenario_input_on_a_connected_input_is_refused() -> None:
    with pytest.raises(ConfigurationError, match="b.u is already fed by a connection"):
        wired(["b.y"], (InputTable("b.u", (0.0,), (1.0,)),))
