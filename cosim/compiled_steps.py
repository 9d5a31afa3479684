"""The step loop as compiled code: the FMI calls of `cosim.algorithms` and the rows of
`cosim.observers.Recorder`, made by numba-compiled code straight through the FMUs' C
functions, one Python call per chunk of steps.

Why: from Python, every FMI call through ctypes costs 1.5-3 us, and the loop around
them (feeding, reading, recording) about 30 us per macro step of the product system;
compiled, a macro step costs little more than the FMUs' own work (`make bench` has both
loops side by side).

`CompiledSteps` makes the same calls in the same order with the same values as
`cosim.algorithms.Scheduled` (both run `cosim.wiring.schedule`'s table of calls, so
results are bitwise equal; a test compares whole runs):
per step and component, a set per type of its inputs (connections, then scenario
tables), fmi2DoStep, a get per type of its outputs (all at a recorded point, else only
those connections need). Scenario tables are evaluated by `InputTable.at` before each
chunk. A status above warning ends the chunk: the caller raises `FmuError` for that
call, as the Python loop does; rows of the steps completed are kept. A Ctrl-C flag set
while the chunk runs (`cosim.interrupts.Interrupt`) ends it before the next step; Python
sets it when it runs, which Python FMUs do in every call (FMUs without Python: at the end
of the chunk).

It runs where its module, compiled when the FMUs are built (`build`: numba's pycc, by
`maglev build-fmus`), is there for this Python and passes its check, every component is
a `cosim.fmu.Component` and no observer but the recorder watches the run (observers that
wrap calls need the Python loop); `usable` says so, and otherwise the Python algorithms
run, with one log line where the module is missing or fails its check. The module sits
beside this file, named by a digest of the code it is compiled from (a module of an older
loop is never loaded), with its size and SHA-256 in a file of the same name ending in
``.json``, checked before it is loaded (a truncated module would kill the process with
SIGBUS inside dlopen). No numba is imported where it runs. The FMI functions are called
by their addresses (`_calls`), so one compiled loop serves any number of components.
"""
from __future__ import annotations

import ctypes
import hashlib
import importlib.machinery
import json
import logging
import os
from ctypes import c_void_p
from pathlib import Path
from typing import Any, Callable

import numpy as np
from maglev_kernels import ahead as ahead_of_time

from .fmu import Component
from .observers import Recorder
from .wiring import CAST, DO_STEP, GET, NUMERIC, SET, Plan, schedule

log = logging.getLogger("cosim")

#: one row of the call table per FMI call of a macro step
COMP, KIND, TYPE, VR, COUNT, LINKED, BUFFER = range(7)
#: type codes (NUMERIC's order); Integers and Booleans share the int32 buffer
REAL, INTEGER = NUMERIC.index("Real"), NUMERIC.index("Integer")
INTERRUPTED = -1  # the status of a chunk ended by Ctrl-C

_KERNELS: dict[str, Callable] = {}  # the loop's functions: plain Python until compiled
_MODULE: list[Any] = []  # the loop's module, once looked for (`_module`): or None
#: the FMI calls at a C function's address (`_calls`): fmi2DoStep(address, component, t,
#: h, no_set_prior) and fmi2Get<type> / fmi2Set<type>(address, component, vr, n, values)
call_do_step: Any = None
call_access: Any = None


def _compiled(function: Callable) -> Callable:
    """Register ``function`` for `build`; it stays plain Python here."""
    _KERNELS[function.__name__] = function
    return function


def _calls() -> dict[str, Any]:
    """`call_do_step` and `call_access` (the FMI 2.0 prototypes, every pointer as an
    address) as numba intrinsics."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    pointer, i32, f64 = ir.IntType(8).as_pointer(), ir.IntType(32), ir.DoubleType()

    def call(argument_types: list, *kinds: Any) -> Any:
        """The signature and code of a call of the int32 function at the first argument
        with the others (``kinds``: their numba types; ``argument_types``: the C ones)."""
        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            function = builder.inttoptr(args[0], ir.FunctionType(i32, argument_types)
                                        .as_pointer())
            return builder.call(function, [builder.inttoptr(a, t) if t == pointer else a
                                           for a, t in zip(args[1:], argument_types)])
        return types.int32(types.int64, *kinds), codegen

    @intrinsic
    def call_do_step(typingctx: Any, address: Any, component: Any, t: Any, h: Any,
                     no_set_prior: Any) -> Any:
        return call([pointer, f64, f64, i32], types.int64, types.float64, types.float64,
                    types.int32)

    @intrinsic
    def call_access(typingctx: Any, address: Any, component: Any, vr: Any, n: Any,
                    values: Any) -> Any:
        return call([pointer, pointer, ir.IntType(64), pointer], types.int64, types.int64,
                    types.int64, types.int64)

    return {"call_do_step": call_do_step, "call_access": call_access}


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
                status = call_do_step(do_step[c], handles[c], t, h, np.int32(1))
            elif kind == SET:
                _stage(at, n, type_, reals, ints, real_sources if type_ == REAL else int_sources,
                       tables[k - k0])
                status = call_access(set_[3 * c + type_], handles[c], vr, n, values)
            elif n > 0:
                status = call_access(get[3 * c + type_], handles[c], vr, n, values)
            if status > 1:
                return k, i, status, row
        if due:
            _record(data[row], stop if k + 1 == n_steps else t0 + (k + 1) * h, reals, ints,
                    record_type, record_index, record_column)
            row += 1
    return k1, -1, 0, row


def usable(components: dict[str, Any], observers: list[Any]) -> bool:
    """Can `CompiledSteps` run these components and observers (and is its module here)?"""
    return (all(isinstance(c, Component) for c in components.values())
            and all(isinstance(o, Recorder) for o in observers) and _module() is not None)


def _functions(handles: list[int], address: Callable[[int, str], int]) -> tuple:
    """`_run_chunk`'s functions, as addresses: the fmi2Component handles, fmi2DoStep of
    each component, then its fmi2Get<type> and fmi2Set<type>, from ``address(component,
    name)``."""
    components = range(len(handles))
    return (np.array(handles, dtype=np.int64),
            np.array([address(c, "fmi2DoStep") for c in components], dtype=np.int64),
            *(np.array([address(c, f"fmi2{verb}{t}") for c in components for t in NUMERIC],
                       dtype=np.int64) for verb in ("Get", "Set")))


def _warm_up_arguments() -> tuple:
    """Arguments of `_run_chunk` of the types a real run's have, for no step (the
    functions: libc's ``abs``, never called)."""
    address = ctypes.cast(ctypes.CDLL(None).abs, c_void_p).value or 0
    functions = _functions([0, 0], lambda component, name: address)
    index = np.zeros(0, dtype=np.int64)
    program = (np.zeros((0, 7), dtype=np.int64), np.zeros(0, dtype=np.uint32), index,
               index, index, index, index)
    return (0, 0, (0.0, 1.0, 1, 1.0, 1), functions, program, np.zeros(0),
            np.zeros(0, dtype=np.int32), np.zeros((0, 0)), np.zeros((1, 1)), 0,
            np.zeros(1, dtype=np.uint8))


#: the loop's code: this file and the constants it takes from `cosim.wiring`
_DIGEST = hashlib.sha256(b"".join(Path(__file__).with_name(name).read_bytes()
                                  for name in ("compiled_steps.py", "wiring.py"))
                         ).hexdigest()[:16]


def module_path() -> Path:
    """Where `build` puts the loop's module for this Python (its check beside it, with
    the suffix ``.json``)."""
    return (Path(__file__).parent / "__pycache__"
            / f"compiled_steps_{_DIGEST}{importlib.machinery.EXTENSION_SUFFIXES[0]}")


def _module() -> Any:
    """The loop's module, looked for once per process: None where it is not built for
    this Python, fails its check, does not load or refuses the types of a real run's
    arguments (then the Python loop runs, and the log says why, once)."""
    if not _MODULE:
        module, problem = _load()
        if problem:
            log.warning("the Python step loop runs, slower per step than the compiled "
                        "one: %s", problem)
        _MODULE.append(module)
    return _MODULE[0]


def _load() -> tuple[Any, str]:
    """The loop's module and '', or None and why not."""
    path = module_path()
    try:
        expected = json.loads(path.with_suffix(".json").read_text())
    except FileNotFoundError:
        return None, (f"it is not compiled for this Python ({path.name}): `maglev build-fmus` "
                      f"compiles it")
    except (OSError, ValueError) as error:
        return None, f"the check of {path.name} is unreadable ({error})"
    module, problem = ahead_of_time.load(path, expected)
    if module is None:
        return None, problem
    try:
        module.run_chunk(*_warm_up_arguments())  # no step
    except Exception:  # (AttributeError, TypeError: not our loop)
        return None, f"{path.name} is not the step loop of this version"
    return module, ""


def build() -> Path:
    """Compile the loop ahead of time into its module at `module_path`, with its check
    beside it (numba's pycc and a C compiler; `maglev build-fmus`, in a process started
    with PYTHONHASHSEED fixed): the signature is the one numba's JIT compiles for a real
    run's argument types. The modules of other versions of the loop are removed (this
    version's for other Pythons stay)."""
    import numba
    globals().update(_calls())
    jit = {name: numba.njit(nogil=True)(function) for name, function in _KERNELS.items()}
    globals().update(jit)
    jit["_run_chunk"](*_warm_up_arguments())
    (signature,) = jit["_run_chunk"].nopython_signatures
    target = module_path()
    check = target.with_suffix(".json")
    check.unlink(missing_ok=True)
    ahead_of_time.build(target, {"run_chunk": (signature, _KERNELS["_run_chunk"])}, __name__)
    partial = check.with_name(f".{check.name}.partial")
    partial.write_text(json.dumps(ahead_of_time.digest(target.read_bytes())))
    os.replace(partial, check)
    for older in target.parent.glob("compiled_steps_*"):  # of other versions of the loop
        if not older.name.startswith(f"compiled_steps_{_DIGEST}."):  # (any Python's)
            older.unlink(missing_ok=True)
    return target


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
    calls = np.array([r for key in schedule(algorithm, plan.order) for r in rows.get(key, [])],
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
        done, failed, status, recorder.rows = _module().run_chunk(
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
