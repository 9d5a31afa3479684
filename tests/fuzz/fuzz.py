"""Hostile-host fuzz matrix for the FMI 2.0 co-simulation FMUs (issue #10, item 7).

    python tests/fuzz/fuzz.py [--fmu PATH ...] [--subset] [--jobs 2] [--timeout 30]
                              [--stop-time T] [--json OUT]

(`make fuzz` runs it with the defaults.) Without --fmu it fuzzes fmus/MaglevPlant.fmu
and fmus/MaglevController.fmu of this repository.

The matrix
----------
Every Real variable of causality input or parameter (variability fixed or tunable) of
each FMU's modelDescription x every value in {nan, inf, -inf, 1e300, -1e300, -1} x
every phase:

* ``before_init``: after fmi2Instantiate and fmi2SetupExperiment, before
  fmi2EnterInitializationMode;
* ``during_init``: inside initialization mode;
* ``stepping``: after fmi2ExitInitializationMode and 20 doSteps of 1 ms.

A case drives the FMU with fmpy's low-level FMU2Slave and records the status of
every call: instantiate (loggingOn, log messages collected per call), setupExperiment
(without a stop time: a long experiment, with native doSteps; with --stop-time 0.3, a
short one, fewer than 400 steps, whose kernels run as plain Python),
[before_init: setReal], enterInitializationMode, [during_init: setReal],
exitInitializationMode, 20 doSteps, [stepping: setReal], up to 200 more doSteps
(stopping at the first status worse than Warning), then terminate and freeInstance.
All Real outputs are read with one getReal after exitInitializationMode and after
every successful doStep. After fmi2Error only fmi2FreeInstance is called, after
fmi2Fatal nothing at all.

Five sequence cases per FMU are added: doStep after terminate, doStep repeating the
previous communication point, doStep jumping ahead to t = 5 s (none may return OK or
Warning), getReal of all Real outputs right after exitInitializationMode (must be
OK/Warning and finite), and the leak probe: thousands of rounds of refused calls and FMU
state round trips on one stepping instance (`Driver.repeat_refusals`).

Each case runs in its own Python subprocess (this file with the hidden ``--case``
argument), with a wall-clock timeout after which its process group is killed; up to
--jobs subprocesses run at once. ``--subset`` (the pytest test) runs every variable
once, in phase stepping, with nan and 1e300, plus the sequence cases; there the two
values of a variable share one subprocess (a fresh instance each, and still one
timeout per case: after a hang or crash the remaining cases get a new subprocess).

Classification
--------------
* ``hangs``: the case did not finish within --timeout seconds (a case normally takes
  1-7 s; on a loaded machine a timeout well below the default 30 s turns slow
  controller cases into false hangs). The leak probe, 4,200 rounds of six calls (each
  round 5-9 ms: the state's decoding and the model's rebuild in setFMUstate, then a
  doStep in Python, as after every state set), gets `PROBE_TIMEOUTS` times as long.
* ``crashes``: the subprocess died by a signal or returned an unexpected exit code,
  or its result line is missing or not valid JSON.
* ``nonfinite_ok``: a non-finite Real output was read with getReal returning
  OK/Warning after the call that produced it (doStep or exitInitializationMode)
  returned OK/Warning.
* ``wrong_status``: (a) any call returned fmi2Fatal; (b) a non-finite value was
  accepted silently: setReal returned OK and so did the next exitInitializationMode
  (before_init, during_init) or doStep (stepping); (c) a fixed parameter set in phase
  stepping did not get fmi2Error; (d) a call returned fmi2Discard or fmi2Error without
  a log message during that call (finite values may get any status from OK to
  Error: the model decides what is physical); a sequence case's check failed.
* ``leaks``: in the leak probe, the resident memory grew by more than `LEAK_LIMIT_KB`
  over its second window of rounds.

The per-FMU counts are printed as a table followed by the failing cases, and written
to --json; the exit status is 1 when any count is non-zero.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_FMUS = (ROOT / "fmus" / "MaglevPlant.fmu", ROOT / "fmus" / "MaglevController.fmu")

VALUES = ("nan", "inf", "-inf", "1e300", "-1e300", "-1")
SUBSET_VALUES = ("nan", "1e300")
PHASES = ("before_init", "during_init", "stepping")
SEQUENCES = ("after_terminate", "repeat_time", "jump_time", "init_outputs", "refusals_repeated")
COUNTS = ("hangs", "crashes", "nonfinite_ok", "wrong_status", "leaks")

WARMUP_STEPS = 20
EXTRA_STEPS = 200
#: the leak probe: rounds of refused calls and a state round trip on one instance, in two
#: windows of LEAK_ROUNDS after warm-up rounds. A leak grows both windows alike; a one-time
#: allocation (a cache, an allocator arena) only the first: the plant's first window grows
#: by about 108 kB at 1,000, 4,000 and 8,000 rounds alike. The second window must stay
#: below the limit: one small Python object left behind per round (a 50-byte bytearray,
#: about 110 bytes with its header, injected for the check) grows it by 252 kB; measured
#: without one: 0-12 kB.
LEAK_WARMUP_ROUNDS, LEAK_ROUNDS, LEAK_LIMIT_KB = 200, 2000, 128
PROBE_TIMEOUTS = 4  # the leak probe's timeout, in case timeouts (see "hangs" above)
STEP = 1e-3
JUMP_TIME = 5.0

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
NO_INSTANCE = -1  # pseudo status: fmi2Instantiate returned NULL
LABELS = {NO_INSTANCE: "NULL", OK: "OK", WARNING: "Warning", DISCARD: "Discard",
          ERROR: "Error", FATAL: "Fatal"}
MARKER = "FUZZ-RESULT "  # prefix of a case's result line on the subprocess' stdout
MAX_LOG_LINES = 5


def label(status: int) -> str:
    return LABELS.get(status, f"illegal({status})")


def is_finite_value(text: str) -> bool:
    return math.isfinite(float(text))


# ============================================================== enumerating the cases

def fuzz_variables(fmu: Path) -> list[dict[str, Any]]:
    """The Real inputs and the fixed or tunable Real parameters of an FMU."""
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    return [{"variable": v.name, "vr": v.valueReference, "causality": v.causality,
             "variability": v.variability}
            for v in md.modelVariables
            if v.type == "Real" and (v.causality == "input" or (
                v.causality == "parameter" and v.variability in ("fixed", "tunable")))]


def matrix_cases(fmu: Path, values: Iterable[str], phases: Iterable[str]
                 ) -> list[list[dict[str, Any]]]:
    """One group per variable, the variable's cases in it."""
    groups = []
    for var in fuzz_variables(fmu):
        groups.append([{"id": f"{fmu.stem}:{var['variable']}={value}@{phase}",
                        "fmu": str(fmu), "kind": "matrix", "value": value, "phase": phase,
                        **var}
                       for phase in phases for value in values])
    return groups


def sequence_cases(fmu: Path) -> list[dict[str, Any]]:
    inputs = [v for v in fuzz_variables(fmu) if v["causality"] == "input"]
    return [{"id": f"{fmu.stem}:sequence:{name}", "fmu": str(fmu), "kind": "sequence",
             "sequence": name, "vr": inputs[0]["vr"] if inputs else None}
            for name in SEQUENCES]


def build_groups(fmus: Iterable[Path], subset: bool, stop_time: float | None = None
                 ) -> list[list[dict[str, Any]]]:
    """The cases, in groups that each run in one subprocess (a group of one but in the
    subset, where a variable's two values share a subprocess), each experiment with
    ``stop_time`` (None: none)."""
    groups: list[list[dict[str, Any]]] = []
    for fmu in fmus:
        if subset:
            groups += matrix_cases(fmu, SUBSET_VALUES, ("stepping",))
        else:
            groups += [[case] for group in matrix_cases(fmu, VALUES, PHASES) for case in group]
        groups += [[case] for case in sequence_cases(fmu)]
    for group in groups:
        for case in group:
            case["stop_time"] = stop_time
    return groups


# ============================================================ the case subprocess

class Driver:
    """One FMU instance driven call by call; every call's status and logs recorded."""

    def __init__(self, md: Any, unzipdir: str, stop_time: float | None = None) -> None:
        from fmpy.fmi2 import FMU2Slave
        self.stop_time = stop_time
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName="fuzz")
        outputs = [v for v in md.modelVariables if v.type == "Real" and v.causality == "output"]
        self.output_names = [v.name for v in outputs]
        self.output_vrs = [v.valueReference for v in outputs]
        self.calls: list[list[Any]] = []  # [function, status, number of logs, first log]
        self.logs: list[str] = []
        self.nonfinite: dict[str, Any] | None = None
        self.steps = 0
        self.time = 0.0  # end of the last successful step
        self.last_start = 0.0  # its communication point
        self.error = False  # fmi2Error seen: only fmi2FreeInstance from now on
        self.fatal = False  # fmi2Fatal seen: no call at all
        self.instantiated = False
        self._pending: list[str] = []
        self._callbacks = self._make_callbacks()

    # ----- plumbing -----
    def _make_callbacks(self) -> Any:
        from ctypes import byref
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy
        callbacks = fmi2CallbackFunctions()
        self._logger = fmi2CallbackLoggerTYPE(self._log)  # kept alive with the instance
        callbacks.logger = self._logger
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(callbacks))  # formats the printf-style message natively
        return callbacks

    def _log(self, env: Any, instance: bytes, status: int, category: bytes,
             message: bytes) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        self._pending.append(f"[{label(status)}] {text}")

    @property
    def usable(self) -> bool:
        return self.instantiated and not (self.error or self.fatal)

    def call(self, name: str, function: Callable[..., int], *args: Any) -> int:
        from fmpy.fmi1 import FMICallException
        self._pending = []
        try:
            status = function(*args)
        except FMICallException as exc:
            status = exc.status
        self.calls.append([name, status, len(self._pending),
                           self._pending[0][:300] if self._pending else None])
        self.logs += self._pending[:max(0, MAX_LOG_LINES - len(self.logs))]
        self.error |= status == ERROR
        self.fatal |= status not in (OK, WARNING, DISCARD, ERROR)
        return status

    # ----- FMI calls -----
    def instantiate(self) -> bool:
        self._pending = []
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
            status = OK
        except Exception:  # fmpy raises a plain Exception when the instance is NULL
            status = NO_INSTANCE
        self.calls.append(["instantiate", status, len(self._pending),
                           self._pending[0][:300] if self._pending else None])
        self.logs += self._pending[:MAX_LOG_LINES]
        self.instantiated = status == OK
        return self.instantiated

    def setup(self) -> int | None:
        if not self.usable:
            return None
        stop = self.stop_time
        return self.call("setupExperiment", self.fmu.fmi2SetupExperiment,
                         self.fmu.component, 0, 0.0, 0.0, int(stop is not None), stop or 0.0)

    def enter_init(self) -> int | None:
        if not self.usable:
            return None
        return self.call("enterInitializationMode", self.fmu.fmi2EnterInitializationMode,
                         self.fmu.component)

    def exit_init(self) -> int | None:
        if not self.usable:
            return None
        status = self.call("exitInitializationMode", self.fmu.fmi2ExitInitializationMode,
                           self.fmu.component)
        self.read_outputs("exitInitializationMode", status)
        return status

    def set_real(self, vr: int, value: float) -> int | None:
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference
        if not self.usable:
            return None
        return self.call("setReal", self.fmu.fmi2SetReal, self.fmu.component,
                         (fmi2ValueReference * 1)(vr), 1, (fmi2Real * 1)(value))

    def do_step(self, t: float, h: float, name: str = "doStep") -> int | None:
        if not self.usable:
            return None
        status = self.call(name, self.fmu.fmi2DoStep, self.fmu.component, t, h, 1)
        if status in (OK, WARNING):
            self.steps += 1
            self.last_start, self.time = t, t + h
            self.read_outputs(name, status)
        return status

    def run_steps(self, n: int) -> bool:
        """Up to n steps of 1 ms from the current time; False at the first step worse
        than Warning."""
        for _ in range(n):
            if self.do_step(self.time, STEP) not in (OK, WARNING):
                return False
        return True

    def read_outputs(self, producer: str, producer_status: int) -> int | None:
        """getReal of all Real outputs in one call; remembers the first non-finite value
        read back with OK/Warning after an OK/Warning producer."""
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference
        if not self.usable or not self.output_vrs:
            return None
        n = len(self.output_vrs)
        values = (fmi2Real * n)()
        status = self.call("getReal", self.fmu.fmi2GetReal, self.fmu.component,
                           (fmi2ValueReference * n)(*self.output_vrs), n, values)
        if self.nonfinite is None and status in (OK, WARNING) \
                and producer_status in (OK, WARNING):
            bad = [(name, repr(v)) for name, v in zip(self.output_names, values)
                   if not math.isfinite(v)]
            if bad:
                self.nonfinite = {"after": producer, "producer_status": producer_status,
                                  "status": status, "call": len(self.calls) - 1,
                                  "time": self.time, "outputs": bad[:4], "count": len(bad)}
        return status

    def terminate(self) -> int | None:
        if not self.usable:
            return None
        return self.call("terminate", self.fmu.fmi2Terminate, self.fmu.component)

    def finish(self, terminate: bool = True) -> None:
        """terminate (unless after Error) and freeInstance (unless after Fatal)."""
        if terminate:
            self.terminate()
        if self.instantiated and not self.fatal:
            self._pending = []
            self.fmu.fmi2FreeInstance(self.fmu.component)
            self.calls.append(["freeInstance", OK, len(self._pending), None])
            self.instantiated = False

    def repeat_refusals(self, vr: int | None) -> dict[str, Any]:
        """Rounds of: setReal(vr, nan) and a doStep 1 s ahead of the communication point
        (the two refused calls: fmi2Error, nothing changed; vr is the FMU's first Real
        input, the setReal is left out without one), a good doStep, and getFMUstate,
        setFMUstate, freeFMUstate; the resident memory's growth (kB) over each of two
        windows of `LEAK_ROUNDS` after `LEAK_WARMUP_ROUNDS`. Called directly (the calls are
        too many to record one by one); the first unexpected status ends the rounds."""
        from ctypes import byref
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import fmi2FMUstate, fmi2Real, fmi2ValueReference
        fmu, component = self.fmu, self.fmu.component
        vrs, nan = (fmi2ValueReference * 1)(vr if vr is not None else 0), (fmi2Real * 1)(
            float("nan"))

        def status(function: Callable[..., int], *args: Any) -> int:
            try:
                return function(*args)
            except FMICallException as exc:  # fmpy raises for Error and worse
                return exc.status

        def one_round() -> str:
            self._pending = []
            if vr is not None and status(fmu.fmi2SetReal, component, vrs, 1, nan) != ERROR:
                return "setReal(nan) was not refused with fmi2Error"
            if status(fmu.fmi2DoStep, component, self.time + 1.0, STEP, 1) != ERROR:
                return "a doStep ahead of the communication point was not refused"
            if status(fmu.fmi2DoStep, component, self.time, STEP, 1) != OK:
                return "the doStep after the refused calls was not OK"
            self.time += STEP
            state = fmi2FMUstate()
            if (status(fmu.fmi2GetFMUstate, component, byref(state)) != OK
                    or status(fmu.fmi2SetFMUstate, component, state) != OK
                    or status(fmu.fmi2FreeFMUstate, component, byref(state)) != OK):
                return "the FMU state round trip failed"
            return ""

        def resident_kb() -> int:
            with open("/proc/self/statm") as statm:
                return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024

        growth = []
        for rounds in (LEAK_WARMUP_ROUNDS, LEAK_ROUNDS, LEAK_ROUNDS):
            before = resident_kb()
            for k in range(rounds):
                problem = one_round()
                if problem:
                    return {"problem": f"round {k + 1}: {problem}", "growth_kb": None}
            growth.append(resident_kb() - before)
        return {"problem": "", "growth_kb": growth[1:], "rounds": LEAK_ROUNDS}

    def result(self, case: dict[str, Any]) -> dict[str, Any]:
        return {"id": case["id"], "calls": self.calls, "nonfinite": self.nonfinite,
                "logs": self.logs, "steps": self.steps, "time": self.time,
                "leak": getattr(self, "leak", None)}


def run_matrix_case(d: Driver, case: dict[str, Any]) -> None:
    value, phase = float(case["value"]), case["phase"]
    if not d.instantiate():
        return
    d.setup()
    if phase == "before_init":
        d.set_real(case["vr"], value)
    d.enter_init()
    if phase == "during_init":
        d.set_real(case["vr"], value)
    d.exit_init()
    if d.run_steps(WARMUP_STEPS):
        if phase == "stepping":
            d.set_real(case["vr"], value)
        d.run_steps(EXTRA_STEPS)
    d.finish()


def start_stepping(d: Driver, steps: int = WARMUP_STEPS) -> bool:
    if not d.instantiate():
        return False
    d.setup()
    d.enter_init()
    d.exit_init()
    return d.run_steps(steps) if steps else d.usable


def run_sequence_case(d: Driver, case: dict[str, Any]) -> None:
    name = case["sequence"]
    if name == "init_outputs":
        start_stepping(d, steps=0)
    elif start_stepping(d):
        if name == "after_terminate":
            if d.terminate() in (OK, WARNING):
                d.do_step(d.time, STEP, "doStep:after_terminate")
            d.finish(terminate=False)
            return
        if name == "refusals_repeated":
            d.leak = d.repeat_refusals(case["vr"])
        elif name == "repeat_time":
            d.do_step(d.last_start, STEP, "doStep:repeat_time")
        elif name == "jump_time":
            d.do_step(JUMP_TIME, STEP, "doStep:jump_time")
    d.finish()


#: drivers of finished cases: their logger callbacks stay alive until the process exits
_FINISHED: list[Driver] = []


def run_case(case: dict[str, Any], md: Any, unzipdir: str) -> dict[str, Any]:
    d = Driver(md, unzipdir, case.get("stop_time"))
    _FINISHED.append(d)
    (run_matrix_case if case["kind"] == "matrix" else run_sequence_case)(d, case)
    return d.result(case)


def case_main(spec: str) -> int:
    """The hidden --case entry: run the cases of one group, one result line each."""
    from fmpy import extract, read_model_description
    cases = json.loads(spec)
    fmus: dict[str, tuple[Any, str]] = {}
    tmp = tempfile.mkdtemp(prefix="fmufuzz-")
    try:
        for case in cases:
            if case["fmu"] not in fmus:
                unzipdir = extract(case["fmu"], unzipdir=os.path.join(tmp, str(len(fmus))))
                fmus[case["fmu"]] = (read_model_description(case["fmu"]), unzipdir)
            result = run_case(case, *fmus[case["fmu"]])
            print(MARKER + json.dumps(result, allow_nan=False), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


# ============================================================ running the subprocesses

@dataclass
class Outcome:
    case: dict[str, Any]
    result: dict[str, Any] | None = None
    hang: bool = False
    crash: str = ""  # why the subprocess counts as crashed
    seconds: float = 0.0
    problems: list[tuple[str, str]] = field(default_factory=list)  # (count, message)


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _describe_exit(rc: int, stderr: str) -> str:
    how = f"killed by signal {signal.Signals(-rc).name}" if rc < 0 else f"exit code {rc}"
    tail = stderr.strip().splitlines()[-3:]
    return how + (": " + " | ".join(tail) if tail else "")


def run_process(cases: list[dict[str, Any]], timeout: float) -> list[Outcome]:
    """Run cases in one subprocess, each within `timeout` seconds of the previous one's
    result. Returns an outcome for every case that finished plus one for the case that
    hung or crashed (the cases after it are not run)."""
    workdir = tempfile.mkdtemp(prefix="fmufuzz-run-")  # the subprocess' TMPDIR: removed
    try:                                                # here even when it was killed
        return _run_process(cases, timeout, {**os.environ, "TMPDIR": workdir})
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def _run_process(cases: list[dict[str, Any]], timeout: float, env: dict[str, str]
                 ) -> list[Outcome]:
    with tempfile.TemporaryFile("w+") as stderr:
        proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--case", json.dumps(cases)],
            stdout=subprocess.PIPE, stderr=stderr, start_new_session=True, env=env)
        outcomes: list[Outcome] = []
        buffer = b""
        started = time.monotonic()
        deadline = started + case_timeout(cases[0], timeout)
        with proc.stdout, selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            eof = False
            while not eof and len(outcomes) < len(cases):
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    _kill_group(proc)
                    outcomes.append(Outcome(cases[len(outcomes)], hang=True,
                                            seconds=time.monotonic() - started))
                    return outcomes
                chunk = os.read(proc.stdout.fileno(), 65536)
                eof = not chunk
                buffer += chunk
                *lines, buffer = buffer.split(b"\n")
                for line in lines:
                    if line.startswith(MARKER.encode()) and len(outcomes) < len(cases):
                        now = time.monotonic()
                        outcomes.append(_parse(cases[len(outcomes)], line, now - started))
                        following = cases[len(outcomes):]  # the next case, or the exit
                        started = now
                        deadline = now + (case_timeout(following[0], timeout) if following
                                          else timeout)
        try:
            rc = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:  # results complete, exit hangs
            _kill_group(proc)
            rc = None
        stderr.seek(0)
        err = stderr.read()
    if rc != 0:
        why = "did not exit after its last result" if rc is None else _describe_exit(rc, err)
        if len(outcomes) < len(cases):
            outcomes.append(Outcome(cases[len(outcomes)], crash=why,
                                    seconds=time.monotonic() - started))
        else:
            outcomes[-1].crash = why
    elif len(outcomes) < len(cases):
        outcomes.append(Outcome(cases[len(outcomes)], crash="no result line: "
                                + _describe_exit(0, err)))
    return outcomes


def case_timeout(case: dict[str, Any], timeout: float) -> float:
    """The seconds ``case`` may take: ``timeout``, and `PROBE_TIMEOUTS` times that for
    the leak probe."""
    return timeout * (PROBE_TIMEOUTS if case.get("sequence") == "refusals_repeated" else 1)


def _parse(case: dict[str, Any], line: bytes, seconds: float) -> Outcome:
    try:
        result = json.loads(line[len(MARKER):])
        if result.get("id") != case["id"]:
            raise ValueError(f"result for {result.get('id')!r}")
        return Outcome(case, result=result, seconds=seconds)
    except ValueError as exc:
        return Outcome(case, crash=f"invalid result line ({exc})", seconds=seconds)


def run_group(cases: list[dict[str, Any]], timeout: float) -> list[Outcome]:
    """All cases of a group; after a hang or crash the rest get a new subprocess."""
    outcomes: list[Outcome] = []
    while len(outcomes) < len(cases):
        outcomes += run_process(cases[len(outcomes):], timeout)
    for outcome in outcomes:
        outcome.problems = classify(outcome)
    return outcomes


# ==================================================================== classification

def _calls(result: dict[str, Any]) -> list[tuple[int, str, int, int, str | None]]:
    return [(i, name, status, nlogs, first)
            for i, (name, status, nlogs, first) in enumerate(result["calls"])]


def _next_call(result: dict[str, Any], after: int, name: str) -> tuple | None:
    return next((c for c in _calls(result) if c[0] > after and c[1] == name), None)


def status_problems(result: dict[str, Any]) -> list[tuple[str, str]]:
    """(a) Fatal, (d) Discard or Error without a log message, and a NULL instance."""
    problems = []
    for _, name, status, nlogs, _ in _calls(result):
        if status == NO_INSTANCE:
            problems.append(("wrong_status", "fmi2Instantiate returned NULL"))
        elif status not in (OK, WARNING, DISCARD, ERROR):
            problems.append(("wrong_status", f"{name} returned fmi2{label(status)}"))
        elif status in (DISCARD, ERROR) and nlogs == 0:
            problems.append(("wrong_status",
                             f"{name} returned fmi2{label(status)} without a log message"))
    return problems


def matrix_problems(case: dict[str, Any], result: dict[str, Any]) -> list[tuple[str, str]]:
    """(b) a non-finite value accepted silently, (c) a fixed parameter set while
    stepping without fmi2Error."""
    set_call = next((c for c in _calls(result) if c[1] == "setReal"), None)
    if set_call is None:
        return []
    problems = []
    index, _, status = set_call[:3]
    if not is_finite_value(case["value"]) and status == OK:
        follower = "doStep" if case["phase"] == "stepping" else "exitInitializationMode"
        after = _next_call(result, index, follower)
        if after is not None and after[2] == OK:
            problems.append(("wrong_status", f"{case['value']} accepted silently: setReal "
                             f"and the next {follower} returned OK"))
    if case["phase"] == "stepping" and case["causality"] == "parameter" \
            and case["variability"] == "fixed" and status != ERROR:
        problems.append(("wrong_status", f"fixed parameter set while stepping: setReal "
                         f"returned fmi2{label(status)}, must be fmi2Error"))
    return problems


def sequence_problems(case: dict[str, Any], result: dict[str, Any]) -> list[tuple[str, str]]:
    name = case["sequence"]
    if name == "init_outputs":
        exit_call = _next_call(result, -1, "exitInitializationMode")
        get = _next_call(result, exit_call[0], "getReal") if exit_call else None
        if get is None:
            return [("wrong_status", "no getReal after exitInitializationMode (an "
                     "earlier call failed)")]
        if get[2] not in (OK, WARNING):
            return [("wrong_status", f"getReal after exitInitializationMode returned "
                     f"fmi2{label(get[2])}")]
        return []
    if name == "refusals_repeated":
        leak = result["leak"]
        if leak is None:
            return [("wrong_status", "the rounds were not reached (an earlier call failed)")]
        if leak["problem"]:
            return [("wrong_status", leak["problem"])]
        first, second = leak["growth_kb"]
        if second > LEAK_LIMIT_KB:
            return [("leaks", f"resident memory grew by {first} kB, then {second} kB over "
                     f"two windows of {leak['rounds']} rounds of refused calls (limit "
                     f"{LEAK_LIMIT_KB} kB for the second)")]
        return []
    probe = _next_call(result, -1, f"doStep:{name}")
    if probe is None:
        return [("wrong_status", "the probing doStep was not reached (an earlier call failed)")]
    if probe[2] in (OK, WARNING):
        what = {"after_terminate": "doStep after terminate",
                "repeat_time": "doStep repeating the previous communication point",
                "jump_time": f"doStep at t={JUMP_TIME} instead of the previous step's end"}
        return [("wrong_status", f"{what[name]} returned fmi2{label(probe[2])}")]
    return []


def classify(outcome: Outcome) -> list[tuple[str, str]]:
    if outcome.hang:
        return [("hangs", f"no result within the timeout ({outcome.seconds:.0f} s)")]
    problems = [("crashes", outcome.crash)] if outcome.crash else []
    result = outcome.result
    if result is None:
        return problems
    nonfinite = result["nonfinite"]
    if nonfinite:
        names = ", ".join(f"{n}={v}" for n, v in nonfinite["outputs"])
        problems.append(("nonfinite_ok", f"{nonfinite['count']} non-finite outputs read "
                         f"with fmi2{label(nonfinite['status'])} after {nonfinite['after']} "
                         f"(t={nonfinite['time']:g}): {names}"))
    problems += status_problems(result)
    if outcome.case["kind"] == "matrix":
        problems += matrix_problems(outcome.case, result)
    else:
        problems += sequence_problems(outcome.case, result)
    return problems


def first_log(outcome: Outcome) -> str:
    if outcome.result is None:
        return ""
    failing = [c[4] for c in _calls(outcome.result) if c[2] not in (OK, WARNING) and c[4]]
    logs = failing or outcome.result["logs"]
    return logs[0] if logs else ""


# ========================================================================= reporting

def count(outcomes: list[Outcome]) -> dict[str, int]:
    """Cases per category (a case counts once per category)."""
    return {key: sum(any(p[0] == key for p in o.problems) for o in outcomes)
            for key in COUNTS}


def summarize(outcomes: list[Outcome], seconds: float) -> dict[str, Any]:
    by_fmu: dict[str, list[Outcome]] = {}
    for o in outcomes:
        by_fmu.setdefault(Path(o.case["fmu"]).stem, []).append(o)
    failures = [{"id": o.case["id"], "fmu": Path(o.case["fmu"]).stem,
                 "variable": o.case.get("variable", o.case.get("sequence")),
                 "value": o.case.get("value"), "phase": o.case.get("phase"),
                 "problems": [{"count": k, "message": m} for k, m in o.problems],
                 "first_log": first_log(o), "steps": (o.result or {}).get("steps"),
                 "seconds": round(o.seconds, 2)}
                for o in outcomes if o.problems]
    return {"seconds": round(seconds, 1), "cases": len(outcomes),
            "fmus": {name: {"cases": len(os_), **count(os_)} for name, os_ in by_fmu.items()},
            "total": count(outcomes), "failures": failures}


def format_table(summary: dict[str, Any]) -> str:
    rows = [("FMU", "cases", *COUNTS)]
    rows += [(name, str(c["cases"]), *(str(c[k]) for k in COUNTS))
             for name, c in summary["fmus"].items()]
    rows.append(("total", str(summary["cases"]), *(str(summary["total"][k]) for k in COUNTS)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(cell.ljust(w) if i == 0 else cell.rjust(w)
                               for i, (cell, w) in enumerate(zip(row, widths)))
                     for row in rows)


def format_failures(failures: list[dict[str, Any]]) -> str:
    lines = []
    for f in failures:
        where = f"{f['fmu']} {f['variable']}"
        if f["value"] is not None:
            where += f" = {f['value']} @ {f['phase']}"
        else:
            where += " (sequence)"
        what = "; ".join(f"{p['count']}: {p['message']}" for p in f["problems"])
        lines.append(f"{where}: {what}" + (f"  [log: {f['first_log'][:160]}]"
                                          if f["first_log"] else ""))
    return "\n".join(lines)


def interleaved(groups: list[list[dict[str, Any]]]) -> list[int]:
    """Group indices, the FMUs' groups taken in turn (so that a run stopped early has
    covered all FMUs); results are still reported in the original order."""
    by_fmu: dict[str, list[int]] = {}
    for i, group in enumerate(groups):
        by_fmu.setdefault(group[0]["fmu"], []).append(i)
    queues = list(by_fmu.values())
    order = []
    while any(queues):
        order += [q.pop(0) for q in queues if q]
    return order


def run(fmus: Iterable[Path], subset: bool = False, jobs: int = 2, timeout: float = 30.0,
        progress: bool = False, stop_time: float | None = None) -> dict[str, Any]:
    """Run the matrix (or the subset) and return the summary. On Ctrl-C the cases
    not started yet are dropped and the summary covers the finished ones."""
    groups = build_groups([Path(f) for f in fmus], subset, stop_time)
    start = time.monotonic()
    done: dict[int, list[Outcome]] = {}
    pool = ThreadPoolExecutor(max_workers=max(1, jobs))
    futures = {pool.submit(run_group, groups[i], timeout): i for i in interleaved(groups)}
    interrupted = False
    try:
        for future in as_completed(futures):
            done[futures[future]] = future.result()
            if progress and (len(done) % 20 == 0 or len(done) == len(groups)):
                print(f"{len(done)}/{len(groups)} subprocess groups, "
                      f"{time.monotonic() - start:.0f} s", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: finishing the running cases", file=sys.stderr, flush=True)
    pool.shutdown(wait=True, cancel_futures=True)
    for future, i in futures.items():
        if i not in done and future.done() and not future.cancelled():
            done[i] = future.result()
    outcomes = [o for i in sorted(done) for o in done[i]]
    summary = summarize(outcomes, time.monotonic() - start)
    summary["interrupted"] = interrupted
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fmu", action="append", type=Path,
                        help="an FMU to fuzz (repeatable; default: the two in fmus/)")
    parser.add_argument("--subset", action="store_true",
                        help="each variable once: phase stepping, values nan and 1e300")
    parser.add_argument("--jobs", type=int, default=2, help="subprocesses at once")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds per case")
    parser.add_argument("--stop-time", type=float,
                        help="the experiments' stop time, s (default: none)")
    parser.add_argument("--json", type=Path, help="write the counts and failures here")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case is not None:
        return case_main(args.case)
    summary = run(args.fmu or DEFAULT_FMUS, args.subset, args.jobs, args.timeout,
                  progress=True, stop_time=args.stop_time)
    if summary["failures"]:
        print(f"failing cases ({len(summary['failures'])}):")
        print(format_failures(summary["failures"]))
        print()
    print(format_table(summary))
    print(f"{summary['cases']} cases in {summary['seconds']:.0f} s"
          + (" (interrupted: not all cases ran)" if summary["interrupted"] else ""))
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1) + "\n")
    return 1 if any(summary["total"].values()) or summary["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
