"""The step loop as compiled code: the FMI calls of `cosim.algorithms` and the rows of
`cosim.observers.Recorder`, made by numba-compiled code straight through the FMUs' C
functions, one Python call per chunk of steps.

Why: from Python, every FMI call through ctypes costs 1.5-3 us, and the loop around
them (feeding, reading, recording) about 30 us per macro step of the product system;
compiled, a macro step costs little more than the FMUs' own work (`make bench` has both
loops side by side).

`CompiledSteps` makes the same calls in the same order with the same values as
`GaussSeidel` or `Jacobi` (so results are bitwise equal; a test compares whole runs):
per step and component, a set per type of its inputs (connections, then scenario
tables), fmi2DoStep, a get per type of its outputs (all at a recorded point, else only
those connections need). Scenario tables are evaluated by `InputTable.at` before each
chunk. A status above warning ends the chunk: the caller raises `FmuError` for that
call, as the Python loop does; rows of the steps completed are kept. A Ctrl-C flag set
while the chunk runs (`cosim.interrupts.Interrupt`) ends it before the next step; Python
sets it when it runs, which Python FMUs do in every call (FMUs without Python: at the end
of the chunk).

It runs where numba compiles (installed, NUMBA_DISABLE_JIT unset), every component is a
`cosim.fmu.Component`, no observer but the recorder watches the run (observers that wrap
calls need the Python loop) and the run is long enough to pay for loading it (`MIN_STEPS`)
or it is loaded already; `usable` says so, and otherwise the Python algorithms run.
Compiled code is cached on disk beside this file; `warm_up` (run by `make fmus`) compiles
it for systems of two FMUs.
"""
from __future__ import annotations

import ctypes
import importlib.util
import os
from ctypes import c_double, c_int, c_size_t, c_void_p
from typing import Any, Callable

import numpy as np

from .fmu import Component
from .observers import Recorder
from .wiring import CAST, NUMERIC, Plan

#: can numba compile here (installed, NUMBA_DISABLE_JIT unset or 0)? Known without
#: importing it: numba is imported only for a run that uses the compiled loop
COMPILED = (importlib.util.find_spec("numba") is not None
            and os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0"))

#: one row of the call table per FMI call of a macro step
COMP, KIND, TYPE, VR, COUNT, LINKED, BUFFER = range(7)
SET, DO_STEP, GET = range(3)
#: type codes (NUMERIC's order); Integers and Booleans share the int32 buffer
REAL, INTEGER = NUMERIC.index("Real"), NUMERIC.index("Integer")
INTERRUPTED = -1  # the status of a chunk ended by Ctrl-C

# the FMI 2.0 prototypes, every pointer as void* (fmi2GetReal ... fmi2SetBoolean, fmi2DoStep)
_ACCESS = ctypes.CFUNCTYPE(c_int, c_void_p, c_void_p, c_size_t, c_void_p)
_DO_STEP = ctypes.CFUNCTYPE(c_int, c_void_p, c_double, c_double, c_int)


_KERNELS: list[str] = []  # the loop's functions, plain Python until `_compile`


def _compiled(function: Callable) -> Callable:
    """Register ``function`` for `_compile`; it stays plain Python until then."""
    _KERNELS.append(function.__name__)
    return function


def _compile() -> None:
    """Replace the loop's functions by numba's compiled code (cached on disk, without the
    GIL), once per process."""
    if not loaded():
        import numba
        for name in _KERNELS:
            globals()[name] = numba.njit(cache=True, nogil=True)(globals()[name])


@_compiled
def _stage(j0: int, n: int, type_: int, reals: np.ndarray, ints: np.ndarray,
           sources: np.ndarray, table_row: np.ndarray) -> None:
    """The values of the inputs at j0 .. j0+n-1 of their buffer: their sources' values."""
    for j in range(j0, j0 + n):
        source = sources[j]
        if type_ == REAL:
            reals[j] = reals[source] if source >= 0 else table_row[-source - 1]
        elif source >= 0:
            ints[j] = ints[source]
        else:  # an Integer or Boolean table: a whole number (cast before)
            ints[j] = np.int32(table_row[-source - 1])


@_compiled
def _record(row: np.ndarray, time: float, reals: np.ndarray, ints: np.ndarray,
            record_type: np.ndarray, record_index: np.ndarray,
            record_column: np.ndarray) -> None:
    row[0] = time
    for j in range(record_column.shape[0]):
        row[record_column[j]] = (reals[record_index[j]] if record_type[j] == REAL
                                 else float(ints[record_index[j]]))


@_compiled
def _run_chunk(k0: int, k1: int, time_base: tuple[float, float, int, float, int],
               functions: tuple, program: tuple, reals: np.ndarray, ints: np.ndarray,
               tables: np.ndarray, data: np.ndarray, row: int, interrupted: np.ndarray
               ) -> tuple[int, int, int, int]:
    """Steps k0 .. k1-1 (see the module docstring): (steps done, failing call or -1, its
    status, rows recorded). ``functions`` = (fmi2Component handles, fmi2DoStep per
    component, fmi2Get<type> and fmi2Set<type> at 3 component + type); ``program`` =
    `CompiledSteps.program`; ``tables[k - k0, j]``: scenario table j at step k."""
    t0, h, n_steps, stop, every = time_base
    handles, do_step, get, set_ = functions
    calls, refs, real_sources, int_sources, record_type, record_index, record_column = program
    refs_at, reals_at, ints_at = refs.ctypes.data, reals.ctypes.data, ints.ctypes.data
    for k in range(k0, k1):
        if interrupted[0]:
            return k, -1, INTERRUPTED, row
        t = t0 + k * h
        due = (k + 1) % every == 0 or k + 1 == n_steps
        for i in range(calls.shape[0]):
            c, kind, type_ = calls[i, COMP], calls[i, KIND], calls[i, TYPE]
            n, at = calls[i, COUNT] if kind != GET or due else calls[i, LINKED], calls[i, BUFFER]
            vr = refs_at + 4 * calls[i, VR]
            values = reals_at + 8 * at if type_ == REAL else ints_at + 4 * at
            status = 0
            if kind == DO_STEP:
                status = do_step[c](handles[c], t, h, 1)
            elif kind == SET:
                _stage(at, n, type_, reals, ints, real_sources if type_ == REAL else int_sources,
                       tables[k - k0])
                status = set_[3 * c + type_](handles[c], vr, n, values)
            elif n > 0:
                status = get[3 * c + type_](handles[c], vr, n, values)
            if status > 1:
                return k, i, status, row
        if due:
            _record(data[row], stop if k + 1 == n_steps else t0 + (k + 1) * h, reals, ints,
                    record_type, record_index, record_column)
            row += 1
    return k1, -1, 0, row


#: the shortest run that loads the compiled loop: loading it costs about 0.17 s, once per
#: process, and each step it takes saves about 40 us (62 against 21 us a macro step with
#: the FMUs' native steps, both measured on the product system, `make bench`), so it pays
#: from about 4,000 steps on; once loaded, every run uses it
MIN_STEPS = 4000


def usable(components: dict[str, Any], observers: list[Any], n_steps: int) -> bool:
    """Is `CompiledSteps` for a run of ``n_steps`` of these components and observers
    possible, and does it pay (`MIN_STEPS`)?"""
    return (COMPILED and all(isinstance(c, Component) for c in components.values())
            and all(isinstance(o, Recorder) for o in observers)
            and (n_steps >= MIN_STEPS or loaded()))


def _functions(handles: list[int], address: Callable[[int, str], int]) -> tuple:
    """`_run_chunk`'s functions: the fmi2Component handles, fmi2DoStep of each component,
    then its fmi2Get<type> and fmi2Set<type>, from ``address(component, name)``."""
    components = range(len(handles))
    return (np.array(handles, dtype=np.uint64),
            tuple(_DO_STEP(address(c, "fmi2DoStep")) for c in components),
            *(tuple(_ACCESS(address(c, f"fmi2{verb}{t}")) for c in components for t in NUMERIC)
              for verb in ("Get", "Set")))


def warm_up(n_components: int = 2) -> None:
    """Compile (or load) the loop for systems of ``n_components`` FMUs without running a
    step: the types of a real run's arguments, the functions of libc's ``abs`` (never
    called). `make fmus` runs it, so that the first run after installing does not
    compile (about 1.5 s); each other number of components compiles at its first run."""
    _compile()
    address = ctypes.cast(ctypes.CDLL(None).abs, c_void_p).value or 0
    functions = _functions([0] * n_components, lambda component, name: address)
    index = np.zeros(0, dtype=np.int64)
    program = (np.zeros((0, 7), dtype=np.int64), np.zeros(0, dtype=np.uint32), index,
               index, index, index, index)
    _run_chunk(0, 0, (0.0, 1.0, 1, 1.0, 1), functions, program, np.zeros(0),
               np.zeros(0, dtype=np.int32), np.zeros((0, 0)), np.zeros((1, 1)), 0,
               np.zeros(1, dtype=np.uint8))


def loaded() -> bool:
    """Has this process loaded (or compiled) the compiled loop?"""
    return hasattr(_run_chunk, "signatures")


def _program(plan: Plan, values: dict[str, dict], algorithm: str
             ) -> tuple[tuple, np.ndarray, np.ndarray, list[tuple[Any, Callable]]]:
    """What `_run_chunk` runs (`CompiledSteps.program`), the two value buffers, and the
    scenario tables by column with their casts.

    The buffer of a type (Real, or the int32 of Integer and Boolean) holds each
    (component, type)'s outputs read, starting from ``values``, then each one's inputs.
    An input's source is the place of the output it is connected to, or -1 - the column
    of its scenario table."""
    buffers: dict[bool, tuple[list, list]] = {True: ([], []), False: ([], [])}
    start: dict[tuple[str, str], int] = {}
    for c in plan.order:
        for t in NUMERIC:
            buffer, source = buffers[t == "Real"]
            start[c, t] = len(buffer)
            buffer += values[c][t]
            source += [0] * len(values[c][t])
    tables: list[tuple[Any, Callable]] = []
    refs: list[int] = []
    rows: dict[tuple[str, int], list] = {}
    for ci, c in enumerate(plan.order):
        for ti, t in enumerate(NUMERIC):
            buffer, source = buffers[t == "Real"]
            links, scheduled = plan.inputs[c][t], plan.tables[c][t]
            if links or scheduled:
                n = len(links) + len(scheduled)
                rows.setdefault((c, SET), []).append((ci, SET, ti, len(refs), n, 0, len(buffer)))
                refs += [r for r, _, _ in links] + [r for r, _ in scheduled]
                source += [start[s, t] + i for _, s, i in links]
                for _, table in scheduled:
                    tables.append((table, CAST[t]))
                    source.append(-len(tables))
                buffer += [0] * n
            out = plan.out_refs[c][t]
            if out:
                rows.setdefault((c, GET), []).append(
                    (ci, GET, ti, len(refs), len(out), plan.linked[c][t], start[c, t]))
                refs += out
        rows[c, DO_STEP] = [(ci, DO_STEP, 0, 0, 0, 0, 0)]
    order = ([(c, kind) for kind in (SET, DO_STEP, GET) for c in plan.order]
             if algorithm == "jacobi" else
             [(c, kind) for c in plan.order for kind in (SET, DO_STEP, GET)])
    calls = np.array([r for key in order for r in rows.get(key, [])],
                     dtype=np.int64).reshape(-1, 7)
    record = np.array([(col, REAL if t == "Real" else INTEGER, start[c, t] + index)
                       for c, types in plan.columns.items()
                       for t, (cols, indices) in types.items()
                       for col, index in zip(cols, indices)], dtype=np.int64).reshape(-1, 3)
    program = (calls, np.array(refs, dtype=np.uint32),
               np.array(buffers[True][1], dtype=np.int64),
               np.array(buffers[False][1], dtype=np.int64),
               record[:, 1].copy(), record[:, 2].copy(), record[:, 0].copy())
    return (program, np.array(buffers[True][0], dtype=np.float64),
            np.array(buffers[False][0], dtype=np.int32), tables)


class CompiledSteps:
    """The step loop of one run in compiled code (see the module docstring).

    Parameters
    ----------
    plan : what is read, set and recorded
    components : the initialized `cosim.fmu.Component` of each name in ``plan.order``
    values : per component and type, the values read last (`Exchange.values`)
    recorder : the run's recorder, holding the rows so far; rows are added to it
    algorithm : "gauss-seidel" or "jacobi"

    ``program`` holds the call table (a row per FMI call of a macro step: COMP ...
    BUFFER, in the algorithm's order), the value references, the sources of the inputs
    in each buffer, and per recorded column its type, place and column.
    """

    def __init__(self, plan: Plan, components: dict[str, Any], values: dict[str, dict],
                 recorder: Recorder, algorithm: str) -> None:
        _compile()
        self.components = [components[c] for c in plan.order]
        self.recorder = recorder
        self.functions = _functions([c.handle for c in self.components],
                                    lambda c, name: self.components[c].function_address(name))
        self.program, self.reals, self.ints, self.tables = _program(plan, values, algorithm)

    def advance(self, k0: int, k1: int, time_base: tuple[float, float, int, float],
                interrupted: np.ndarray) -> None:
        """Steps k0 .. k1-1; raises `FmuError` for a failed call (KeyboardInterrupt for a
        Ctrl-C), with the rows of the steps completed recorded."""
        t0, h, n_steps, stop = time_base
        tables = np.zeros((k1 - k0, len(self.tables)))
        for j, (table, cast) in enumerate(self.tables):
            tables[:, j] = [cast(table.at(t0 + k * h)) for k in range(k0, k1)]
        recorder = self.recorder
        done, failed, status, recorder.rows = _run_chunk(
            k0, k1, (t0, h, n_steps, stop, recorder.every), self.functions, self.program,
            self.reals, self.ints, tables, recorder.data, recorder.rows, interrupted)
        end = stop if done == n_steps else t0 + done * h
        for component in self.components:
            component.time = end
        if status == INTERRUPTED:
            raise KeyboardInterrupt
        if failed >= 0:
            c, kind, type_ = self.program[0][failed, :TYPE + 1]
            component = self.components[c]
            component.time = t0 + done * h + (h if kind == GET else 0.0)
            name = "fmi2DoStep" if kind == DO_STEP else (
                f"fmi2{'Get' if kind == GET else 'Set'}{NUMERIC[type_]}")
            component.failed(name, int(status))
