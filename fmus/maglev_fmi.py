"""The FMU instance the binary (fmus/native) calls: one method per FMI
function, each answering an fmi2Status (what each answers, and the state machine:
`fmi_calls`). Bundled into both FMUs, with

- `fmi_slave`: the slave class declared by the interface tables, which binds the
  values to the model;
- `fmi_values`: the checks of every value a host sets, and the gets;
- `fmi_shared`: the values and the native step the binary serves without Python, and
  the contract between the binary and this side, checked in `instantiate`;
- `fmu_state`: the FMU state blob; `native_memory`: the compiled native steps.
"""
from __future__ import annotations

import ctypes
import functools
import inspect
import math
from pathlib import Path
from typing import Any, Callable

import fmu_state
from fmi_calls import (ANY, CATEGORY, ERROR, FAILED, INITIALIZING, INSTANTIATED, LIVE, OK,
                       PHASES, STEP_FAILED, STEPPING, TERMINATED, WARNING, DISCARD, FmiError,
                       fmi_call)
from fmi_shared import Shared, contract_problem
from fmi_slave import TableSlave
from fmi_values import Values
from native_memory import within_time_tolerance


class Instance:
    """One FMU instance as the binary sees it (see the module docstring)."""

    #: has an instance of this build logged why its native step does not load here?
    native_problem_logged = False

    def __init__(self, factory: Callable[[], TableSlave], name: str, guid: str,
                 log: Callable[[int, str, str], None], logging_on: bool) -> None:
        self.factory, self.name, self.guid = factory, name, guid
        self._log, self.logging_on = log, logging_on
        self.strings: list[bytes] = []  # getString results stay valid until the next call
        self._new_slave()
        self.shared = Shared(self.slave)
        self.native_steps = 0  # doSteps the binary took without Python (`offer_native_step`)
        self.python_steps = 0  # and those taken here

    def _new_slave(self) -> None:
        self.slave = self.factory()
        self.slave.report = self.log
        self.phase = INSTANTIATED
        self.failure = ""
        self.start_time = 0.0
        self.time = 0.0  # end of the last step
        self.last_good_time = 0.0
        self.last_step_size = 0.0
        self.values = Values(self.slave)

    # ----- logging and failures -----
    def log(self, message: str, status: int = ERROR) -> None:
        if status >= WARNING or self.logging_on:
            self._log(status, CATEGORY[status], message)

    def refuse(self, message: str) -> int:
        self.log(message, ERROR)
        return ERROR

    def fail(self, message: str) -> None:
        self.phase, self.failure = FAILED, message

    def alive(self) -> int:
        return 1

    def shared_address(self) -> int:
        """Where the binary finds the values it may serve (`Shared`)."""
        return self.shared.address

    # ----- doSteps without Python -----
    def offer_native_step(self) -> None:
        """Let the binary take the doSteps while stepping, where the slave can
        (`TableSlave.native_step`); any step it does not take comes here."""
        layout = self.shared.layout
        layout.step = layout.context = None
        if self.phase != STEPPING:
            return
        try:
            offer = self.slave.native_step(self.time, self.shared)
        except Exception as error:  # no native steps, which changes only the speed
            self.log(f"doSteps run in Python: {error}", OK)
            return
        if offer is not None:
            layout.step, layout.context = offer
        elif not Instance.native_problem_logged:
            problem = self.slave.native_problem()
            if problem:
                Instance.native_problem_logged = True  # once per build and process
                self.log(f"doSteps run in plain Python, with the same results but many "
                         f"times slower: {problem}; `maglev "
                         f"build-fmus` builds the FMUs for the Python at hand", WARNING)

    def sync(self) -> None:
        """Take over what the binary's native steps did (before any other call here)."""
        layout = self.shared.layout
        self.native_steps += layout.stale
        layout.stale = 0
        try:
            self.time = self.last_good_time = self.slave.native_pull()
        except Exception as error:  # a bug: no more native steps, the error state
            layout.fast, layout.step = 0, None
            self.fail(f"internal error taking over the native steps: {error}")
            raise

    # ----- life cycle -----
    @fmi_call(ANY)
    def set_debug_logging(self, on: int) -> None:
        self.logging_on = bool(on)

    @fmi_call((INSTANTIATED,))
    def setup_experiment(self, tolerance_defined: int, tolerance: float, start: float,
                         stop_defined: int, stop: float) -> None:
        if not math.isfinite(start) or (stop_defined and not (math.isfinite(stop)
                                                               and stop >= start)):
            raise FmiError(f"start time {start!r} and stop time {stop!r} must be finite "
                           f"with stop >= start")
        self.start_time = self.time = self.last_good_time = float(start)

    @fmi_call((INSTANTIATED,))
    def enter_initialization_mode(self) -> None:
        self.phase = INITIALIZING

    @fmi_call((INITIALIZING,))
    def exit_initialization_mode(self) -> None:
        problem = self.slave.build() if self.slave.changed or self.slave.model is None else ""
        if problem:
            raise FmiError(f"initialization failed: {problem}", poison=True)
        bad = self._non_finite_outputs()
        if bad:
            raise FmiError(f"initialization failed: the parameters give non-finite initial "
                           f"outputs ({bad})", poison=True)
        self.phase = STEPPING

    @fmi_call((STEPPING, STEP_FAILED))
    def terminate(self) -> None:
        self.phase = TERMINATED
        self.log(f"fmi2Terminate: {self.native_steps} of {self.native_steps + self.python_steps}"
                 f" doSteps were taken by the binary's compiled step", OK)

    @fmi_call(ANY)
    def reset(self) -> None:
        self._new_slave()

    def free(self) -> int:
        self.shared.layout.fast = 0
        self.shared.layout.step = None
        self.slave = None  # type: ignore[assignment]
        return OK

    # ----- stepping -----
    @fmi_call((STEPPING,))
    def do_step(self, t: float, h: float) -> int:
        if not (math.isfinite(h) and h > 0.0):
            raise FmiError(f"communication step {h!r} s must be finite and positive")
        if not (math.isfinite(t) and within_time_tolerance(t, self.time)):
            raise FmiError(f"communication point t={t!r} s is not the end of the previous "
                           f"step ({self.time!r} s)")
        try:
            self.slave.advance(t, h)
        except (ValueError, ArithmeticError) as error:  # the model refused; it is unchanged
            self.phase = STEP_FAILED
            raise FmiError(f"step at t={t} s discarded: {error}", DISCARD) from None
        bad = self._non_finite_outputs()
        if bad:  # cannot happen by construction; never hand out such a value
            raise FmiError(f"step at t={t} s gave non-finite outputs ({bad})", poison=True)
        self.time = t + h
        self.last_good_time = self.time
        self.last_step_size = h
        self.python_steps += 1
        return OK

    def last_successful_time(self) -> float:
        if self.shared.layout.stale:
            self.sync()
        return self.last_good_time

    def _non_finite_outputs(self) -> str:
        if self.slave.outputs_finite():
            return ""
        bad = [v.name for v in self.slave.outputs if v.type == "Real"
               and not math.isfinite(self.slave.getters[v.name]())]
        return ", ".join(bad[:5])

    # ----- values -----
    def _get(self, type_: str, vr_address: int, n: int) -> list:
        return self.values.read(type_, vr_address, n, self.phase in (INSTANTIATED, INITIALIZING))

    def _set(self, type_: str, vr_address: int, n: int, values: list) -> None:
        self.values.write(type_, vr_address, n, values, self.phase == STEPPING)

    @fmi_call(ANY)
    def get_real(self, vr_address: int, n: int, value_address: int) -> None:
        values = self._get("Real", vr_address, n)
        if not math.isfinite(math.fsum(values)) and not all(map(math.isfinite, values)):
            raise FmiError("an output is not finite; refusing to report it")
        (ctypes.c_double * n).from_address(value_address)[:] = values

    @fmi_call(ANY)
    def get_integer(self, vr_address: int, n: int, value_address: int) -> None:
        (ctypes.c_int * n).from_address(value_address)[:] = [
            int(x) for x in self._get("Integer", vr_address, n)]

    @fmi_call(ANY)
    def get_boolean(self, vr_address: int, n: int, value_address: int) -> None:
        (ctypes.c_int * n).from_address(value_address)[:] = [
            int(bool(x)) for x in self._get("Boolean", vr_address, n)]

    @fmi_call(ANY)
    def get_string(self, vr_address: int, n: int, value_address: int) -> None:
        self.strings = [str(x).encode("utf-8") for x in self._get("String", vr_address, n)]
        (ctypes.c_char_p * n).from_address(value_address)[:] = self.strings  # type: ignore[assignment]

    @fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_real(self, vr_address: int, n: int, value_address: int) -> None:
        self._set("Real", vr_address, n, list((ctypes.c_double * n).from_address(value_address)))

    @fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_integer(self, vr_address: int, n: int, value_address: int) -> None:
        self._set("Integer", vr_address, n, list((ctypes.c_int * n).from_address(value_address)))

    @fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_boolean(self, vr_address: int, n: int, value_address: int) -> None:
        self._set("Boolean", vr_address, n,
                    [bool(x) for x in (ctypes.c_int * n).from_address(value_address)])

    @fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_string(self, vr_address: int, n: int, value_address: int) -> None:
        raw = (ctypes.c_char_p * n).from_address(value_address)
        if any(x is None for x in raw):
            raise FmiError("a string value is NULL")
        try:
            texts = [x.decode("utf-8") for x in raw if x is not None]
        except UnicodeDecodeError:
            raise FmiError("a string value is not valid UTF-8") from None
        self._set("String", vr_address, n, texts)

    # ----- FMU state -----
    def _items(self) -> dict[str, Any]:
        slave = self.slave
        items: dict[str, Any] = {"phase": PHASES.index(self.phase), "failure": self.failure,
                                 "start_time": self.start_time, "time": self.time,
                                 "last_good_time": self.last_good_time,
                                 "changed": slave.changed, "has_model": slave.model is not None}
        for v in slave.inputs + slave.parameters:
            items[f"value.{v.name}"] = slave.table[v.name].cast(slave.values[v.name])
        items.update({f"model.{k}": v for k, v in slave.state_items().items()})
        return items

    def get_state(self) -> Any:
        try:
            if self.shared.layout.stale:
                self.sync()
            if self.shared.layout.dirty:
                self.shared.take_inputs(self.slave)
            return fmu_state.encode(self.guid, self._items())
        except Exception as error:
            self.log(f"fmi2GetFMUstate: {error}", ERROR)
            return None

    @functools.cached_property
    def _layout(self) -> list[list]:
        """The layout of this instance's states (the same for every state it writes: a
        text's length aside, which `fmu_state.decode` does not compare)."""
        return fmu_state.layout_of(self._items())

    def _decode(self, address: int, n: int) -> dict[str, Any]:
        blob = ctypes.string_at(address, n) if n else b""
        try:
            items = fmu_state.decode(blob, self.guid, self._layout)
        except fmu_state.StateError as error:
            raise FmiError(f"state refused, instance unchanged: {error}") from None
        if not 0 <= items["phase"] < len(PHASES):
            raise FmiError("state refused, instance unchanged: unknown phase")
        for v in self.slave.inputs + self.slave.parameters:
            problem = self.slave.table[v.name].problem(items[f"value.{v.name}"])
            if problem and items["has_model"]:
                raise FmiError(f"state refused, instance unchanged: {problem}")
        return items

    @fmi_call(LIVE)
    def check_state(self, address: int, n: int) -> None:
        self._decode(address, n)

    @fmi_call(ANY)
    def set_state(self, address: int, n: int) -> None:
        items = self._decode(address, n)
        slave = self.slave
        old_values, old_model = dict(slave.values), slave.model
        try:
            for v in slave.inputs + slave.parameters:
                slave.values[v.name] = items[f"value.{v.name}"]
            if items["has_model"]:
                # the state replaces all a model's steps change: a model of these
                # parameters is rebuilt only where it is not the one at hand
                if (slave.model is None or slave.changed or any(
                        slave.values[v.name] != old_values[v.name] for v in slave.parameters)):
                    problem = slave.build()
                    if problem:
                        raise FmiError(f"state refused, instance unchanged: {problem}")
                slave.load_state({k[6:]: v for k, v in items.items() if k.startswith("model.")})
            else:
                slave.model = None
        except Exception:
            slave.values, slave.model = old_values, old_model
            raise
        slave.changed = bool(items["changed"])
        self.phase, self.failure = PHASES[items["phase"]], items["failure"]
        self.start_time, self.time = items["start_time"], items["time"]
        self.last_good_time = items["last_good_time"]


def _slave_class(module: Any) -> type:
    for _, cls in inspect.getmembers(module, inspect.isclass):
        if issubclass(cls, TableSlave) and cls.__module__ == module.__name__:
            return cls
    raise RuntimeError(f"{module.__name__} defines no TableSlave")


def _model_guid(resources: Path) -> str:
    """The build's GUID, from resources/ (hosts such as FMPy's simulate_fmu unpack only
    binaries/ and resources/, not the modelDescription)."""
    return (resources / "guid.txt").read_text(encoding="utf-8").strip()


def instantiate(resources: str, name: str, guid: str, log_address: int, instance_address: int,
                visible: int, logging_on: int, contract: str, slave_module: Any) -> Any:
    """Called through maglev_boot by the binary's fmi2Instantiate: an `Instance` of the
    slave class of ``slave_module``, or None (reason logged). ``contract``: the binary's
    layout and the methods it calls (`fmi_shared.contract_problem`)."""
    logger = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p,
                              ctypes.c_char_p)(log_address)

    def log(status: int, category: str, message: str) -> None:
        logger(instance_address, status, category.encode(), message.encode("utf-8", "replace"))

    folder = Path(resources)
    try:
        expected = _model_guid(folder)
        if guid != expected:
            raise RuntimeError(f"GUID {guid!r} does not match this FMU's {expected!r}")
        mismatch = contract_problem(contract, Instance)
        if mismatch:
            raise RuntimeError(f"the FMU's binary and its Python code do not fit together "
                               f"({mismatch}): build the FMU again from one checkout")
        cls = _slave_class(slave_module)
        return Instance(lambda: cls(instance_name=name, resources=resources,
                                    visible=bool(visible)), name, guid, log, bool(logging_on))
    except Exception as error:
        log(ERROR, "logStatusError", f"fmi2Instantiate failed: {error}")
    return None
