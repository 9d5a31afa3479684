"""FMI 2.0 co-simulation behind the FMUs' own binary (fmus/native/fmi2_python.c).

Two layers, bundled into both FMUs (same code, one module name):

- `TableSlave`: a pythonfmu `Fmi2Slave` declared by the interface tables (name,
  causality, type, unit, description, start, range). pythonfmu's builder writes the
  modelDescription from it; at run time it binds the values to the model
  (`create`, `advance`, outputs, state items).
- `Instance`: what the binary calls, one method per FMI function, each returning an
  fmi2Status. It keeps the FMI 2.0 co-simulation state machine and checks every
  value where it enters:

  ============================  ==============================================
  call                          answer
  ============================  ==============================================
  setReal non-finite or outside fmi2Error, value not taken; log names variable,
  the declared min/max          value and range
  setXXX of a fixed parameter   fmi2Error (FMI 2.0: fixed parameters are set
  after initialization          only before exitInitializationMode)
  exitInitializationMode with   fmi2Error naming the parameter and its range
  invalid parameters
  doStep whose communication    fmi2Error: t must be the end of the previous
  point is not the previous end step within 1e-9 max(1 s, t) (round-off)
  doStep the model refuses      fmi2Discard with the cause; the model stays at
  (bad input, step budget,      the start of the step; a later doStep is
  non-finite result)            fmi2Error until setFMUstate or reset (FMI 2.0
                                stepFailed state)
  any call out of order         fmi2Error naming the call and the state
  (before instantiate's setup,
  after terminate, after an
  error)
  ============================  ==============================================

  In stepping mode the binary answers gets and sets of inputs and outputs itself, from
  the values `Shared` holds, exactly as this table says (anything it cannot answer so,
  a refused value included, comes here), and takes the usual doSteps with the model's
  compiled step where the slave offers one (`TableSlave.native_step`; every other
  doStep comes here, and `Instance.sync` takes the native steps' results over first).

  A refused value, state or out-of-order call changes nothing: the instance stays
  where it was (more lenient than FMI 2.0 requires after fmi2Error). A failed
  initialization or an internal error puts the instance into the error state, where it
  only answers getXXX, setFMUstate (of a state taken before), reset and freeInstance.
  Getters work in every state (after terminate they give the final values, FMI 2.0
  fmi2Terminate).
  No Python exception leaves this module: an unexpected one is logged and answered
  with fmi2Error.
"""
from __future__ import annotations

import ctypes
import functools
import inspect
import math
import operator
import sys
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

import fmu_state
from native_memory import within_time_tolerance

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
#: about how many times slower the doSteps run in plain Python than natively, per macro
#: step of the product's 2 m move (`make bench`: "doSteps in plain Python")
PLAIN_PYTHON_SLOWER = 20
TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
CATEGORY = {OK: "logAll", WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
            ERROR: "logStatusError", FATAL: "logStatusFatal"}

INSTANTIATED, INITIALIZING, STEPPING, STEP_FAILED, TERMINATED, FAILED = (
    "instantiated", "initialization mode", "stepping", "a discarded step", "terminated",
    "the error state")
PHASES = (INSTANTIATED, INITIALIZING, STEPPING, STEP_FAILED, TERMINATED, FAILED)


def all_finite(values: np.ndarray) -> bool:
    """Are all values finite? Their squares' sum times 0 is 0 exactly when they are,
    unless the sum overflows; only then are they checked one by one."""
    return not math.isnan(values.dot(values) * 0.0) or bool(np.isfinite(values).all())


def _index(positions: list[int]) -> slice | np.ndarray:
    """An index of these positions: a slice where they are consecutive (cheaper to take
    and to assign through than an index array)."""
    first = positions[0] if positions else 0
    if positions == list(range(first, first + len(positions))):
        return slice(first, first + len(positions))
    return np.array(positions, dtype=np.intp)


def _picker(names: list[str], indexed: bool) -> Callable[[dict], Any]:
    """values -> the tuple of the values of ``names`` (an ``indexed`` quantity), or the
    value of the one name of a scalar."""
    if indexed and len(names) == 1:
        return lambda values: (values[names[0]],)
    return operator.itemgetter(*names)


def _variability(causality: str, type_: str) -> Fmi2Variability:
    if causality == "parameter":
        return Fmi2Variability.fixed
    return Fmi2Variability.continuous if type_ == "Real" else Fmi2Variability.discrete


def _no_report(message: str, status: int = ERROR) -> None:
    """Where a slave's reports go before an instance gives it its log: nowhere."""


class Spec:
    """What the FMI layer checks of one variable: causality, type and declared range."""

    CAST = {"Real": float, "Integer": int, "Boolean": bool, "String": str}

    def __init__(self, v: Any) -> None:
        self.name, self.causality, self.type = v.name, v.causality, v.type
        self.minimum = getattr(v, "minimum", None)
        self.maximum = getattr(v, "maximum", None)
        self.cast = self.CAST[v.type]
        if v.type in ("Real", "Integer"):  # a value passes if low <= value <= high (not
            # NaN, and a Real must be finite, so an open bound is the largest float)
            self.low = -sys.float_info.max if self.minimum is None else self.minimum
            self.high = sys.float_info.max if self.maximum is None else self.maximum
        else:  # Booleans and Strings: no range
            self.low = self.high = None

    def problem(self, value: Any) -> str:
        """'' if ``value`` may be set, else why not (naming variable, value and range)."""
        if self.type == "Real" and not math.isfinite(value):
            return f"{self.name} = {value!r} is not finite"
        if self.type in ("Real", "Integer"):
            if not self.low <= value <= self.high:
                return (f"{self.name} = {value!r} is outside its range "
                        f"[{self.minimum}, {self.maximum}]")
        return ""


class Access:
    """What a get or set of one array of value references needs, worked out once:
    per variable its getter (outputs) or value name, and its bounds and cast (setters)."""

    def __init__(self, specs: list[Spec], slave: "TableSlave") -> None:
        self.specs = specs
        self.outputs = any(v.causality == "output" for v in specs)
        self.parameters = any(v.causality == "parameter" for v in specs)
        self.reads = [(slave.getters[v.name] if v.causality == "output" else None, v.name)
                      for v in specs]
        self.writes = [(v.low, v.high, v.name) for v in specs]
        positions = slave.output_positions.get(specs[0].type, {}) if specs else {}
        #: outputs of one type: their positions in the slave's `output_vector` of the type
        self.vector_index = (np.array([positions[v.name] for v in specs], dtype=np.intp)
                             if specs and all(v.name in positions for v in specs) else None)


SERVE_GET, SERVE_SET = 1, 2  # fmi2_python.c: what the binary may answer without Python
INT32_RANGE = (-2**31, 2**31 - 1)


class _SharedTable(ctypes.Structure):
    _fields_ = [("n", ctypes.c_uint32), ("value", ctypes.c_void_p), ("low", ctypes.c_void_p),
                ("high", ctypes.c_void_p), ("access", ctypes.c_void_p)]


class _SharedLayout(ctypes.Structure):  # fmi2_python.c `Shared`, field by field
    _fields_ = [("fast", ctypes.c_int32), ("dirty", ctypes.c_int32), ("stale", ctypes.c_int32),
                ("reserved", ctypes.c_int32), ("step", ctypes.c_void_p),
                ("context", ctypes.c_void_p), ("real", _SharedTable),
                ("integer", _SharedTable), ("boolean", _SharedTable)]


class _Column:
    """The shared values of one type, indexed by value reference."""

    DTYPE = {"Real": np.float64, "Integer": np.int32, "Boolean": np.int32}

    def __init__(self, type_: str, specs: dict[int, Spec], table: _SharedTable) -> None:
        dtype = self.DTYPE[type_]
        self.type, self.boolean = type_, type_ == "Boolean"
        n = max(specs, default=-1) + 1
        self.value, self.access = np.zeros(n, dtype), np.zeros(n, np.uint8)
        self.low, self.high = np.zeros(n, dtype), np.zeros(n, dtype)
        inputs = {vr: v for vr, v in specs.items() if v.causality == "input"}
        outputs = {vr: v for vr, v in specs.items() if v.causality == "output"}
        for vr, v in inputs.items():
            self.access[vr] = SERVE_GET | SERVE_SET
            if type_ == "Real":
                self.low[vr], self.high[vr] = v.low, v.high
            elif type_ == "Integer":  # an int32 x is in [low, high] iff in these
                self.low[vr] = max(INT32_RANGE[0], min(INT32_RANGE[1], math.ceil(v.low)))
                self.high[vr] = max(INT32_RANGE[0], min(INT32_RANGE[1], math.floor(v.high)))
        for vr in outputs:
            self.access[vr] = SERVE_GET
        self.input_refs = _index(list(inputs))
        self.input_names = [v.name for v in inputs.values()]
        self.output_refs = _index(list(outputs))
        self.output_names = [v.name for v in outputs.values()]
        table.n, table.value, table.access = n, self.value.ctypes.data, self.access.ctypes.data
        if type_ != "Boolean":  # Booleans have no range: the binary stores x != 0
            table.low, table.high = self.low.ctypes.data, self.high.ctypes.data


class Shared:
    """The inputs and outputs the FMU's binary answers gets and sets of without calling
    Python (fmi2_python.c), in memory this object owns. `Instance` keeps them current:
    after every call that ends in stepping mode it writes the outputs (and the inputs)
    here and allows the binary to serve them (``fast``); before every call but doStep it
    takes the inputs the binary was given (``dirty``), while a doStep reads the model's
    inputs from here (`input_fields`). Sets the binary serves are exactly those
    `Instance` would accept: inputs, each value within its declared range (not NaN)."""

    def __init__(self, slave: "TableSlave") -> None:
        self.layout = _SharedLayout()
        by_type: dict[str, dict[int, Spec]] = {t: {} for t in _Column.DTYPE}
        # pythonfmu's Fmi2Slave.vars (value reference -> registered variable) is what its
        # builder writes into the modelDescription; pythonfmu is pinned below 0.8 and
        # tests/cosim/test_library_internals.py checks that the two agree
        for vr, var in slave.vars.items():
            if type(var).__name__ in by_type:
                by_type[type(var).__name__][vr] = slave.table[var.name]
        self.columns = [_Column(t, specs, getattr(self.layout, t.lower()))
                        for t, specs in by_type.items()]
        self.input_columns = [column for column in self.columns if column.input_names]
        #: per input quantity of the slave: (stem, column values, index, array dtype, cast)
        column_of = {column.type: column for column in self.columns}
        #: the value reference of each variable, and the values per type (by reference)
        self.reference_of = reference_of = {var.name: vr for vr, var in slave.vars.items()}
        self.tables = {column.type: column.value for column in self.columns}
        self.input_plan = [
            (stem, column_of[slave.table[names[0]].type].value,
             _index([reference_of[n] for n in names]) if dtype else reference_of[names[0]],
             dtype, slave.table[names[0]].cast)
            for stem, names, dtype in slave.input_groups
            if slave.table[names[0]].type in column_of]
        self.inputs_in_table = len(self.input_plan) == len(slave.input_groups)
        #: per column with outputs: its type, and the outputs' positions in the slave's
        #: `output_vector` of that type (None: read through the getters)
        self.output_columns = []
        for column in self.columns:
            positions = slave.output_positions.get(column.type, {})
            if column.output_names:
                self.output_columns.append((column, _index(
                    [positions[n] for n in column.output_names])
                    if all(n in positions for n in column.output_names) else None))

    @property
    def address(self) -> int:
        return ctypes.addressof(self.layout)

    def take_inputs(self, slave: "TableSlave") -> None:
        """Copy the inputs the binary was given into the slave's values."""
        self.layout.dirty = 0
        values = slave.values
        for column in self.input_columns:
            taken = column.value[column.input_refs].tolist()
            values.update(zip(column.input_names, map(bool, taken) if column.boolean else taken))

    def input_fields(self) -> dict[str, Any]:
        """The fields of the slave's input record (as `TableSlave.input_record` makes them
        from its values), from the table. Valid in stepping mode, where the table holds the
        inputs: the values published and those the binary took since."""
        return {stem: values[index].astype(dtype) if dtype else cast(values[index])
                for stem, values, index, dtype, cast in self.input_plan}

    def publish(self, slave: "TableSlave", stepping: bool, inputs: bool) -> None:
        """Write the outputs (and with ``inputs`` the inputs) here; serve them while
        ``stepping``."""
        self.layout.fast = 0
        if not stepping:
            return
        for column, positions in self.output_columns:
            if positions is not None:
                column.value[column.output_refs] = slave.output_vector(column.type)[positions]
            else:
                column.value[column.output_refs] = [slave.getters[n]()
                                                    for n in column.output_names]
        if inputs:
            for column in self.columns:
                column.value[column.input_refs] = [slave.values[n] for n in column.input_names]
        self.layout.fast = 1


class TableSlave(Fmi2Slave):
    """A slave declared by tables of variables. Subclasses set the tables and
    implement `create`, `advance`, `output_getter`, `state_items` and `load_state`."""

    inputs: list = []
    outputs: list = []
    parameters: list = []

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.table = {v.name: Spec(v) for v in self.inputs + self.outputs + self.parameters}
        self.values = {v.name: self.table[v.name].cast(v.start)
                       for v in self.inputs + self.parameters}
        self.model: Any = None
        #: the model's native step, made at the first `native_step` that offers one: its
        #: compiled ``function``, ``context``, and ``pull()`` -> (state items, end time)
        self.native: Any = None
        self.changed = True  # values changed since the model was built
        self.report: Callable[..., None] = _no_report
        self.getters: dict[str, Callable[[], Any]] = {}
        #: the inputs by quantity, in table order: (stem, names, array dtype or None)
        groups: dict[str, list] = {}
        for v in self.inputs:
            groups.setdefault(v.name.partition("[")[0], []).append(v)
        self.input_groups = [(stem, [v.name for v in vs], None if "[" not in vs[0].name
                              else np.float64 if vs[0].type == "Real" else np.int64)
                             for stem, vs in groups.items()]
        self._pickers = [(stem, _picker(names, dtype is not None), dtype)
                         for stem, names, dtype in self.input_groups]
        #: while a step runs: the input record's fields from the value table
        #: (`Shared.input_fields`), else None (from `values`)
        self.table_inputs: Callable[[], dict[str, Any]] | None = None
        #: per type with an `output_vector`: output name -> position in it
        self.output_positions: dict[str, dict[str, int]] = {}
        for type_ in ("Real", "Integer", "Boolean"):
            if self.output_vector(type_) is not None:
                names = [v.name for v in self.outputs if v.type == type_]
                self.output_positions[type_] = dict(zip(names, range(len(names))))
        for v in self.inputs + self.parameters:
            self.register_variable(TYPES[v.type](
                v.name, causality=getattr(Fmi2Causality, v.causality),
                variability=_variability(v.causality, v.type), description=v.description,
                getter=lambda name=v.name: self.values[name], setter=lambda value: None))
        for v in self.outputs:
            self.getters[v.name] = self.output_getter(v.name)
            self.register_variable(TYPES[v.type](
                v.name, causality=Fmi2Causality.output,
                variability=_variability("output", v.type), description=v.description,
                getter=self.getters[v.name]))

    def input_record(self, record: Callable[..., Any]) -> Any:
        """``record`` (the model's input dataclass, one field per input of the table: a
        quantity with corners [1..4] as one array) filled from the values."""
        if self.table_inputs is not None:
            return record(**self.table_inputs())
        v = self.values
        return record(**{stem: np.array(take(v), dtype) if dtype else take(v)
                         for stem, take, dtype in self._pickers})

    def build(self) -> str:
        """Build the model from the values; '' or why the values are invalid."""
        self.changed = False
        try:
            self.model = self.create()
        except Exception as error:  # invalid parameters: the message names them
            self.model = None
            return str(error)
        return ""

    def do_step(self, current_time: float, step_size: float) -> bool:  # pythonfmu's API
        self.advance(current_time, step_size)
        return True

    # ----- to implement -----
    def create(self) -> Any:
        """Build (or reset) the model from ``self.values`` and set its initial outputs."""
        raise NotImplementedError

    def advance(self, current_time: float, step_size: float) -> None:
        """One communication step; raise ValueError with a clear message when the model
        refuses it, leaving the model as it was."""
        raise NotImplementedError

    def output_getter(self, name: str) -> Callable[[], Any]:
        """A getter for output ``name`` that cannot raise."""
        raise NotImplementedError

    def native_step(self, time: float, shared: Shared) -> tuple[int, int] | None:
        """Offer the binary a doStep without Python (fmi2_python.c `NativeStep`) that
        continues from the model as it is now, ``time`` being the end of the last step:
        the addresses of the compiled step and of its context, or None (doSteps run
        here). Override where the model has one."""
        return None

    def native_problem(self) -> str:
        """Why the model's native step does not load here ('' where it does, or where
        the model has none). Override where the model has one."""
        return ""

    @functools.cached_property
    def fmu_root(self) -> Path:
        """The folder the host unpacked this instance's FMU into."""
        return Path(self.resources).resolve().parent

    def native_pull(self) -> float:
        """Take over the results of the native steps taken since the last call into the
        model (and the outputs); return the end time of the last step."""
        items, time = self.native.pull()
        self.load_state(items)
        return time

    def output_vector(self, type_: str) -> Any:
        """The outputs of type ``type_`` ("Real", "Integer" or "Boolean") in table order as
        one array, or None (then each is read through its getter). Override where the
        model holds them in arrays."""
        return None

    def outputs_finite(self) -> bool:
        """Are all Real outputs finite? Called after every step."""
        vector = self.output_vector("Real")
        if vector is not None:
            return all_finite(vector)
        return all(math.isfinite(self.getters[v.name]()) for v in self.outputs
                   if v.type == "Real")

    def state_items(self) -> dict[str, Any]:
        """Everything that changes while stepping, as plain numbers and text."""
        raise NotImplementedError

    def load_state(self, items: dict[str, Any]) -> None:
        """Restore `state_items` (validated by the caller) onto ``self.model``."""
        raise NotImplementedError


class FmiError(fmu_state.FmiLayerError):
    """Answer the current FMI call with `status` and log the message; ``poison``: the
    instance is broken (failed initialization) and enters the error state."""

    def __init__(self, message: str, status: int = ERROR, poison: bool = False) -> None:
        super().__init__(message)
        self.status, self.poison = status, poison


FMI_NAMES = {"check_state": "fmi2DeSerializeFMUstate", "set_state": "fmi2SetFMUstate"}


def _fmi_call(allowed: tuple[str, ...]) -> Callable:
    """Decorate an Instance method: state check, exceptions to statuses, logging."""
    def wrap(method: Callable) -> Callable:
        name = FMI_NAMES.get(method.__name__) or "fmi2" + "".join(
            p.capitalize() for p in method.__name__.split("_"))

        # what it may change of the values; doStep takes its inputs from the table
        outputs_only = method.__name__ == "do_step"
        keeps_model = method.__name__ in KEEPS_MODEL

        def call(self: "Instance", *args: Any) -> int:
            shared = self.shared
            if shared.layout.dirty and not outputs_only:
                shared.take_inputs(self.slave)
            if self.phase not in allowed:
                return self.refuse(f"{name} is not allowed in {self.phase}"
                                   + (f" ({self.failure})" if self.phase == FAILED else ""))
            try:
                if shared.layout.stale:
                    self.sync()
                status = method(self, *args)
                shared.publish(self.slave, self.phase == STEPPING, inputs=not outputs_only)
                if not keeps_model:
                    self.offer_native_step()
                return OK if status is None else status
            except FmiError as error:
                self.log(f"{name}: {error}", error.status)
                if error.poison:
                    self.fail(str(error))
                if shared.layout.dirty:  # a refused doStep did not take them
                    shared.take_inputs(self.slave)
                shared.publish(self.slave, self.phase == STEPPING, inputs=True)
                self.offer_native_step()
                return error.status
            except Exception as error:  # a bug: say where, keep the host alive
                shared.layout.fast = 0
                shared.layout.step = None
                text = "".join(traceback.format_exception_only(error)).strip()
                self.log(f"{name}: internal error: {text}", ERROR)
                self.fail(f"internal error in {name}: {text}")
                return ERROR
        call.__name__ = method.__name__
        return call
    return wrap


#: the calls that change neither the model nor the phase: a native step offered before
#: them stays valid
KEEPS_MODEL = ("set_debug_logging", "get_real", "get_integer", "get_boolean", "get_string",
               "check_state")
LIVE = (INSTANTIATED, INITIALIZING, STEPPING, STEP_FAILED, TERMINATED)
ANY = PHASES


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
        self.plans: dict[tuple[str, bytes], Access] = {}
        self.variables: dict[tuple[str, int], Any] = {}
        for vr, var in self.slave.vars.items():
            self.variables[(type(var).__name__, vr)] = self.slave.table[var.name]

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
                self.log(f"doSteps run in plain Python, with the same results but about "
                         f"{PLAIN_PYTHON_SLOWER} times slower: {problem}; `maglev "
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
    @_fmi_call(ANY)
    def set_debug_logging(self, on: int) -> None:
        self.logging_on = bool(on)

    @_fmi_call((INSTANTIATED,))
    def setup_experiment(self, tolerance_defined: int, tolerance: float, start: float,
                         stop_defined: int, stop: float) -> None:
        if not math.isfinite(start) or (stop_defined and not (math.isfinite(stop)
                                                               and stop >= start)):
            raise FmiError(f"start time {start!r} and stop time {stop!r} must be finite "
                           f"with stop >= start")
        self.start_time = self.time = self.last_good_time = float(start)

    @_fmi_call((INSTANTIATED,))
    def enter_initialization_mode(self) -> None:
        self.phase = INITIALIZING

    @_fmi_call((INITIALIZING,))
    def exit_initialization_mode(self) -> None:
        problem = self.slave.build() if self.slave.changed or self.slave.model is None else ""
        if problem:
            raise FmiError(f"initialization failed: {problem}", poison=True)
        bad = self._non_finite_outputs()
        if bad:
            raise FmiError(f"initialization failed: the parameters give non-finite initial "
                           f"outputs ({bad})", poison=True)
        self.phase = STEPPING

    @_fmi_call((STEPPING, STEP_FAILED))
    def terminate(self) -> None:
        self.phase = TERMINATED
        self.log(f"fmi2Terminate: {self.native_steps} of {self.native_steps + self.python_steps}"
                 f" doSteps were taken by the binary's compiled step", OK)

    @_fmi_call(ANY)
    def reset(self) -> None:
        self._new_slave()

    def free(self) -> int:
        self.shared.layout.fast = 0
        self.shared.layout.step = None
        self.slave = None  # type: ignore[assignment]
        return OK

    # ----- stepping -----
    @_fmi_call((STEPPING,))
    def do_step(self, t: float, h: float) -> int:
        if not (math.isfinite(h) and h > 0.0):
            raise FmiError(f"communication step {h!r} s must be finite and positive")
        if not (math.isfinite(t) and within_time_tolerance(t, self.time)):
            raise FmiError(f"communication point t={t!r} s is not the end of the previous "
                           f"step ({self.time!r} s)")
        slave = self.slave
        if self.shared.inputs_in_table:  # the table holds the inputs (stepping mode)
            slave.table_inputs = self.shared.input_fields
        elif self.shared.layout.dirty:
            self.shared.take_inputs(slave)
        try:
            slave.advance(t, h)
        except (ValueError, ArithmeticError) as error:  # the model refused; it is unchanged
            self.phase = STEP_FAILED
            raise FmiError(f"step at t={t} s discarded: {error}", DISCARD) from None
        finally:
            slave.table_inputs = None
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
    def _plan(self, type_: str, vr_address: int, n: int) -> Access:
        """The `Access` of these value references (built once per distinct array: a
        master sends the same few arrays every step)."""
        key = (type_, ctypes.string_at(vr_address, 4 * n) if n else b"")
        plan = self.plans.get(key)
        if plan is None:
            specs = []
            for vr in (ctypes.c_uint * n).from_address(vr_address):
                var = self.variables.get((type_, vr))
                if var is None:
                    raise FmiError(f"no {type_} variable has value reference {vr}")
                specs.append(var)
            if len(self.plans) > 256:  # a host that never repeats an array
                self.plans.clear()
            plan = self.plans[key] = Access(specs, self.slave)
        return plan

    def _read(self, type_: str, vr_address: int, n: int) -> list:
        plan = self._plan(type_, vr_address, n)
        slave = self.slave
        if plan.outputs and slave.changed and self.phase in (INSTANTIATED, INITIALIZING):
            problem = slave.build()  # outputs in initialization mode follow the values
            if problem:
                raise FmiError(f"outputs are undefined: {problem}")
        if plan.vector_index is not None:
            return slave.output_vector(plan.specs[0].type)[plan.vector_index].tolist()
        values = slave.values
        return [get() if get is not None else values[name] for get, name in plan.reads]

    @_fmi_call(ANY)
    def get_real(self, vr_address: int, n: int, value_address: int) -> None:
        values = self._read("Real", vr_address, n)
        if not math.isfinite(math.fsum(values)) and not all(map(math.isfinite, values)):
            raise FmiError("an output is not finite; refusing to report it")
        (ctypes.c_double * n).from_address(value_address)[:] = values

    @_fmi_call(ANY)
    def get_integer(self, vr_address: int, n: int, value_address: int) -> None:
        (ctypes.c_int * n).from_address(value_address)[:] = [
            int(x) for x in self._read("Integer", vr_address, n)]

    @_fmi_call(ANY)
    def get_boolean(self, vr_address: int, n: int, value_address: int) -> None:
        (ctypes.c_int * n).from_address(value_address)[:] = [
            int(bool(x)) for x in self._read("Boolean", vr_address, n)]

    @_fmi_call(ANY)
    def get_string(self, vr_address: int, n: int, value_address: int) -> None:
        self.strings = [str(x).encode("utf-8") for x in self._read("String", vr_address, n)]
        (ctypes.c_char_p * n).from_address(value_address)[:] = self.strings  # type: ignore[assignment]

    def _write(self, type_: str, vr_address: int, n: int, values: list) -> None:
        plan = self._plan(type_, vr_address, n)
        if plan.outputs or (plan.parameters and self.phase == STEPPING):
            for var in plan.specs:
                if var.causality == "output":
                    raise FmiError(f"{var.name} is an output and cannot be set")
                if var.causality == "parameter" and self.phase == STEPPING:
                    raise FmiError(f"{var.name} is a fixed parameter: set it before "
                                   f"exitInitializationMode (or reset the instance)")
        for (low, high, _), value, var in zip(plan.writes, values, plan.specs):
            if low is not None and not low <= value <= high:  # also NaN
                raise FmiError(var.problem(value))
        target = self.slave.values
        for (_, _, name), value in zip(plan.writes, values):
            target[name] = value
        if self.phase != STEPPING:
            self.slave.changed = True

    @_fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_real(self, vr_address: int, n: int, value_address: int) -> None:
        self._write("Real", vr_address, n, list((ctypes.c_double * n).from_address(value_address)))

    @_fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_integer(self, vr_address: int, n: int, value_address: int) -> None:
        self._write("Integer", vr_address, n, list((ctypes.c_int * n).from_address(value_address)))

    @_fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_boolean(self, vr_address: int, n: int, value_address: int) -> None:
        self._write("Boolean", vr_address, n,
                    [bool(x) for x in (ctypes.c_int * n).from_address(value_address)])

    @_fmi_call((INSTANTIATED, INITIALIZING, STEPPING))
    def set_string(self, vr_address: int, n: int, value_address: int) -> None:
        raw = (ctypes.c_char_p * n).from_address(value_address)
        if any(x is None for x in raw):
            raise FmiError("a string value is NULL")
        try:
            texts = [x.decode("utf-8") for x in raw if x is not None]
        except UnicodeDecodeError:
            raise FmiError("a string value is not valid UTF-8") from None
        self._write("String", vr_address, n, texts)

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

    def _decode(self, address: int, n: int) -> dict[str, Any]:
        blob = ctypes.string_at(address, n) if n else b""
        try:
            items = fmu_state.decode(blob, self.guid, fmu_state.layout_of(self._items()))
        except fmu_state.StateError as error:
            raise FmiError(f"state refused, instance unchanged: {error}") from None
        if not 0 <= items["phase"] < len(PHASES):
            raise FmiError("state refused, instance unchanged: unknown phase")
        for v in self.slave.inputs + self.slave.parameters:
            problem = self.slave.table[v.name].problem(items[f"value.{v.name}"])
            if problem and items["has_model"]:
                raise FmiError(f"state refused, instance unchanged: {problem}")
        return items

    @_fmi_call(LIVE)
    def check_state(self, address: int, n: int) -> None:
        self._decode(address, n)

    @_fmi_call(ANY)
    def set_state(self, address: int, n: int) -> None:
        items = self._decode(address, n)
        slave = self.slave
        old_values, old_model = dict(slave.values), slave.model
        try:
            for v in slave.inputs + slave.parameters:
                slave.values[v.name] = items[f"value.{v.name}"]
            if items["has_model"]:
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
                visible: int, logging_on: int, slave_module: Any) -> Any:
    """Called through maglev_boot by the binary's fmi2Instantiate: an `Instance` of the
    slave class of ``slave_module``, or None (reason logged)."""
    logger = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p,
                              ctypes.c_char_p)(log_address)

    def log(status: int, category: str, message: str) -> None:
        logger(instance_address, status, category.encode(), message.encode("utf-8", "replace"))

    folder = Path(resources)
    try:
        expected = _model_guid(folder)
        if guid != expected:
            raise RuntimeError(f"GUID {guid!r} does not match this FMU's {expected!r}")
        cls = _slave_class(slave_module)
        return Instance(lambda: cls(instance_name=name, resources=resources,
                                    visible=bool(visible)), name, guid, log, bool(logging_on))
    except Exception as error:
        log(ERROR, "logStatusError", f"fmi2Instantiate failed: {error}")
    return None
