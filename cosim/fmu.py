"""One FMI 2.0 co-simulation instance under fmpy: names, typed values, logs, statuses.

Errors carry the FMI function and status (like fmpy's FMICallException) plus the
instance name, the simulation time and the FMU's last log lines. After an error or
fatal status the instance is marked dead and is never called again; freeing it is
then skipped for fatal (the FMI standard allows no further call).
"""
from __future__ import annotations

import ctypes
import shutil
from collections import deque
from ctypes import byref, c_double, c_int, c_uint
from pathlib import Path
from typing import Any, Iterable

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy import calloc, free
from fmpy.logging import addLoggerProxy

from .errors import CosimError

STATUS = {0: "ok", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}

#: fmpy's native printf proxy keeps one Python logger per process, so all instances share
#: one callback that routes each message by instance name
_ROUTES: dict[bytes, "Component"] = {}


def _route(component: Any, instance: bytes, status: int, category: bytes,
           message: bytes) -> None:
    target = _ROUTES.get(instance)
    if target is not None:
        target.on_log(status, message)


_LOGGER = fmi2CallbackLoggerTYPE(_route)


class FmuError(CosimError, RuntimeError):
    """An FMI call returned discard, error or fatal (or the FMU could not be loaded)."""

    def __init__(self, instance: str, function: str, status: str, time: float | None,
                 log: list[str], detail: str = "") -> None:
        self.instance, self.function, self.status, self.time = instance, function, status, time
        self.log = log
        at = f" at t={time:.9g} s" if time is not None else ""
        text = f"{instance}: {function} returned {status}{at}"
        if detail:
            text += f": {detail}"
        if log:
            text += "; last log: " + " | ".join(log[-3:])
        super().__init__(text)


class Component:
    """An FMU instance with name-based access.

    Parameters
    ----------
    path : path of the .fmu
    name : instance name (the component name of the system)
    log_lines : how many log messages to keep for error reports
    """

    def __init__(self, path: str | Path, name: str, log_lines: int = 50) -> None:
        self.path, self.name = Path(path), name
        if not self.path.is_file():
            raise FmuError(name, "load", "missing", None, [], f"no FMU at {self.path}")
        try:
            self.description = read_model_description(str(self.path), validate=False)
        except Exception as error:
            raise FmuError(name, "load", "corrupt", None, [],
                           f"{self.path} is not a readable FMU ({error})") from error
        if self.description.coSimulation is None:
            raise FmuError(name, "load", "unsupported", None, [],
                           f"{self.path} is not a co-simulation FMU")
        self.variables = {v.name: v for v in self.description.modelVariables}
        self.log: deque[str] = deque(maxlen=log_lines)
        self.warnings: list[str] = []
        self.dead = ""  # the status that broke the instance ("error", "fatal"), or ""
        self.time: float | None = None
        self._unzipped = extract(str(self.path))
        self._slave = FMU2Slave(guid=self.description.guid, unzipDirectory=self._unzipped,
                                modelIdentifier=self.description.coSimulation.modelIdentifier,
                                instanceName=name)
        if name.encode() in _ROUTES:
            raise FmuError(name, "load", "refused", None, [],
                           f"an instance named {name!r} is already loaded in this process")
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _LOGGER
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(self._callbacks))
        _ROUTES[name.encode()] = self
        self._instantiated = False

    # ----- logging and errors -----
    def on_log(self, status: int, message: bytes) -> None:
        text = f"[{STATUS.get(status, status)}] {message.decode(errors='replace')}"
        self.log.append(text)
        if status == 1:
            self.warnings.append(text)

    def _call(self, function: str, *args: Any) -> Any:
        if self.dead:
            raise FmuError(self.name, function, "refused", self.time, list(self.log),
                           "the instance failed before; no further calls")
        try:
            return getattr(self._slave, function)(*args)
        except FMICallException as error:
            status = STATUS.get(error.status, str(error.status))
            if status in ("error", "fatal"):
                self.dead = status
            raise FmuError(self.name, f"fmi2{function[0].upper()}{function[1:]}", status,
                           self.time, list(self.log)) from error
        except OSError as error:  # a crash inside the binary that ctypes caught
            self.dead = "fatal"
            raise FmuError(self.name, function, "fatal", self.time, list(self.log),
                           str(error)) from error

    # ----- life cycle -----
    def instantiate(self) -> None:
        try:
            self._slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as error:
            self.dead = "fatal"
            raise FmuError(self.name, "fmi2Instantiate", "fatal", None, list(self.log),
                           str(error)) from error
        self._instantiated = True

    def setup(self, start_time: float, stop_time: float | None = None) -> None:
        """setupExperiment and enterInitializationMode."""
        self.time = start_time
        self._call("setupExperiment", None, start_time, stop_time)
        self._call("enterInitializationMode")

    def exit_initialization(self) -> None:
        self._call("exitInitializationMode")

    def do_step(self, time: float, step: float) -> None:
        """One communication step from ``time``; raises FmuError on discard and worse."""
        self.time = time
        self._call("doStep", time, step)
        self.time = time + step

    def reset(self) -> None:
        """fmi2Reset: back to the state after instantiation; the logs start afresh."""
        self._call("reset")
        self.log.clear()
        self.warnings.clear()
        self.time = None

    @property
    def instantiated(self) -> bool:
        return self._instantiated

    def terminate_and_reset(self) -> bool:
        """End a run and make the instance ready for the next one (fmi2Terminate, then
        fmi2Reset); False, with the instance freed, where it cannot be reused."""
        if not self._instantiated or self.dead:
            self.terminate_and_free()
            return False
        try:
            if self.time is not None:  # set up (else it is as instantiated)
                self._call("terminate")
            self.reset()
        except FmuError:
            self.terminate_and_free()
            return False
        return True

    def terminate_and_free(self) -> None:
        """terminate and freeInstance where the standard still allows them; remove files."""
        if self._instantiated and self.dead != "fatal":
            for function in ("terminate", "freeInstance"):
                try:
                    getattr(self._slave, function)()
                except Exception:  # already failing: nothing more to report
                    pass
        self._instantiated = False
        _ROUTES.pop(self.name.encode(), None)
        shutil.rmtree(self._unzipped, ignore_errors=True)

    # ----- values by name -----
    def variable(self, name: str) -> Any:
        try:
            return self.variables[name]
        except KeyError:
            raise KeyError(f"{self.name} has no variable {name!r}") from None

    def set(self, values: dict[str, Any]) -> None:
        """Set variables by name (converted to their FMI type)."""
        for name, value in values.items():
            v = self.variable(name)
            if v.type == "Real":
                self._call("setReal", [v.valueReference], [float(value)])
            elif v.type in ("Integer", "Enumeration"):
                self._call("setInteger", [v.valueReference], [int(value)])
            elif v.type == "Boolean":
                self._call("setBoolean", [v.valueReference], [bool(value)])
            else:
                self._call("setString", [v.valueReference], [str(value)])

    def get(self, names: Iterable[str]) -> dict[str, Any]:
        """Values by name."""
        out = {}
        for name in names:
            v = self.variable(name)
            if v.type == "Real":
                out[name] = self._call("getReal", [v.valueReference])[0]
            elif v.type in ("Integer", "Enumeration"):
                out[name] = self._call("getInteger", [v.valueReference])[0]
            elif v.type == "Boolean":
                out[name] = bool(self._call("getBoolean", [v.valueReference])[0])
            else:
                value = self._call("getString", [v.valueReference])[0]
                out[name] = value.decode() if isinstance(value, bytes) else value
        return out

    # ----- fast access for the stepping loop -----
    # These call the FMU's functions through fmpy's FMU2Slave.dll and .component (set by
    # its instantiate), not through FMU2Slave.getReal & co.: those build their ctypes
    # arrays on every call, a cost these calls' reused buffers avoid. fmpy is pinned below
    # 0.4 (pyproject.toml), and tests/cosim/test_library_internals.py checks that both
    # attributes are there and that these calls return what fmpy's own getters do.
    _C_TYPES: dict[str, Any] = {"Real": c_double, "Integer": c_int, "Boolean": c_int}

    def reader(self, type_: str, refs: list[int]) -> Any:
        """A function returning the values of ``refs`` (one FMI call, buffers reused)."""
        n = len(refs)
        vr, buf = (c_uint * n)(*refs), (self._C_TYPES[type_] * n)()
        function, name = getattr(self._slave.dll, f"fmi2Get{type_}"), f"fmi2Get{type_}"

        def read() -> list:
            status = function(self._slave.component, vr, n, buf)
            if status > 1 or self.dead:
                self.failed(name, status)
            return buf[:]
        return read

    def writer(self, type_: str, refs: list[int]) -> Any:
        """A function setting ``refs`` to the values it is given (one FMI call)."""
        n = len(refs)
        vr, buf = (c_uint * n)(*refs), (self._C_TYPES[type_] * n)()
        function, name = getattr(self._slave.dll, f"fmi2Set{type_}"), f"fmi2Set{type_}"

        def write(values: list) -> None:
            buf[:] = values
            status = function(self._slave.component, vr, n, buf)
            if status > 1 or self.dead:
                self.failed(name, status)
        return write

    @property
    def handle(self) -> int:
        """The fmi2Component of the instance (for `cosim.compiled_steps`)."""
        return self._slave.component

    def function_address(self, name: str) -> int:
        """The address of the FMU's C function ``name`` (for `cosim.compiled_steps`)."""
        address = ctypes.cast(getattr(self._slave.dll, name), ctypes.c_void_p).value
        if not address:
            raise FmuError(self.name, name, "missing", self.time, [],
                           "the FMU's binary does not define it")
        return address

    def stepper(self) -> Any:
        """A function doing fmi2DoStep(t, h), raising FmuError above warning."""
        function = self._slave.dll.fmi2DoStep

        def step(time: float, h: float) -> None:
            self.time = time
            status = function(self._slave.component, time, h, 1)
            if status > 1 or self.dead:
                self.failed("fmi2DoStep", status)
            self.time = time + h
        return step

    def failed(self, function: str, status: int) -> None:
        """Raise the `FmuError` of ``function`` having returned ``status``."""
        if self.dead and status <= 1:
            raise FmuError(self.name, function, "refused", self.time, list(self.log),
                           "the instance failed before; no further calls")
        text = STATUS.get(status, str(status))
        if text in ("error", "fatal"):
            self.dead = text
        raise FmuError(self.name, function, text, self.time, list(self.log))

    # ----- FMU state -----
    def get_state(self) -> Any:
        return self._call("getFMUstate")

    def set_state(self, state: Any) -> None:
        self._call("setFMUstate", state)

    def free_state(self, state: Any) -> None:
        self._call("freeFMUstate", state)

    def serialize_state(self, state: Any) -> bytes:
        return bytes(self._call("serializeFMUstate", state))

    def deserialize_state(self, data: bytes) -> Any:
        return self._call("deSerializeFMUstate", bytes(data))


class KeptInstances:
    """FMU instances kept from run to run in one process (a sweep's worker).

    `simulate` takes its components from here instead of loading them: a kept instance
    starts its next run from fmi2Reset, which skips unpacking the FMU, loading its
    binary, instantiating and (for Python FMUs) importing its code. An instance that
    failed, or that cannot be reset, is freed and replaced by a new one.
    """

    def __init__(self) -> None:
        self._kept: dict[tuple[str, Path], Component] = {}
        self.loaded = 0  # Components created, for the benchmarks

    def take(self, path: str | Path, name: str) -> Component:
        """A kept instance of the FMU at ``path`` named ``name``, or a new Component."""
        kept = self._kept.pop((name, Path(path)), None)
        if kept is not None:
            return kept
        self.loaded += 1
        return Component(path, name)

    def give_back(self, component: Component) -> None:
        """Keep the component for the next run if it can be reset, else free it."""
        if component.terminate_and_reset():
            self._kept[(component.name, component.path)] = component

    def close(self) -> None:
        for component in self._kept.values():
            component.terminate_and_free()
        self._kept.clear()
