"""Observers of a run, as in libcosim: the `Recorder` of the result rows, a
`CallTimer` of where the wall time goes, and the `Observer` base they share (the
real-time pacer and the manipulator of `cosim.realtime` are observers too)."""
from __future__ import annotations

import time as clock
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .errors import CosimError
from .wiring import Plan


class StopRun(CosimError):
    """Raised by an observer's `step_complete` to end the run there, as planned: the run's
    status is "stopped" with this message, every row so far kept."""


@dataclass(frozen=True)
class RunView:
    """What an observer may see of a run once it is set up (`Observer.attach`)."""

    plan: Plan
    components: dict[str, Any]
    recorder: "Recorder"
    time_base: tuple[float, float, int, float]  # t0, step h (s), steps, stop time (s)
    interrupted: Callable[[], bool] = lambda: False  # Ctrl-C was pressed (the run ends)
    #: modify(component, variable, function(t, value)): what a connection passes to that
    #: input (`cosim.algorithms.Exchange.modify`)
    modify_input: Callable[[str, str, Callable[[float, Any], Any]], None] = (
        lambda component, variable, function: _no_modifiers())


def _no_modifiers() -> None:
    raise CosimError("this run takes no input modifiers")


class Observer:
    """Hooks into a run: override what you need."""

    def attach(self, run: RunView) -> None:
        """The run is set up (its FMUs loaded, not yet initialized)."""

    def wrap(self, component: str, call: str, function: Callable) -> Callable:
        """The function the master is to call for ``call`` ("get", "set" or "doStep") of
        ``component``: ``function`` itself, or a wrapper (to time or count it)."""
        return function

    def step_complete(self, step: int, time: float) -> None:
        """Communication step ``step`` (0-based) ended at ``time`` (s)."""


class Recorder(Observer):
    """Rows of the recorded columns (`Plan.names`) from the values the exchange read last:
    row 0 at the start, then every ``every``-th communication point and the last one."""

    def __init__(self, plan: Plan, values: dict[str, dict[str, list]], n_steps: int,
                 every: int) -> None:
        self.values, self.n_steps, self.every = values, n_steps, every
        self.data = np.full((n_steps // every + 2, len(plan.names)), np.nan)
        self.rows = 0
        # a row: the value lists read last, joined, then picked into their columns
        self.parts = [(comp, type_) for comp, types in plan.columns.items() for type_ in types]
        offsets = np.cumsum([0] + [len(plan.out_refs[c][t]) for c, t in self.parts])
        self.columns = np.concatenate([plan.columns[c][t][0] for c, t in self.parts]
                                      + [[]]).astype(int)
        self.picks = np.concatenate([plan.columns[c][t][1] + offsets[k]
                                     for k, (c, t) in enumerate(self.parts)] + [[]]).astype(int)

    def due(self, step: int) -> bool:
        """Is the end of step ``step`` (0-based) recorded?"""
        return (step + 1) % self.every == 0 or step + 1 == self.n_steps

    def record(self, time: float) -> None:
        """Add a row at ``time`` (s)."""
        self.data[self.rows, 0] = time
        joined: list = []
        for comp, type_ in self.parts:
            joined += self.values[comp][type_]
        self.data[self.rows, self.columns] = np.array(joined, dtype=float)[self.picks]
        self.rows += 1

    def step_complete(self, step: int, time: float) -> None:
        if self.due(step):
            self.record(time)

    @property
    def table(self) -> np.ndarray:
        """The rows recorded so far."""
        return self.data[:self.rows]


class CallTimer(Observer):
    """Wall time (s) and count of the master's FMI calls, per component and call."""

    def __init__(self, clock_: Callable[[], float] = clock.perf_counter) -> None:
        self.clock = clock_
        self.seconds: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)

    def wrap(self, component: str, call: str, function: Callable) -> Callable:
        key, now, seconds, calls = (component, call), self.clock, self.seconds, self.calls

        def timed(*args: Any) -> Any:
            start = now()
            try:
                return function(*args)
            finally:
                seconds[key] += now() - start
                calls[key] += 1
        return timed
