"""The slave class of both FMUs: a pythonfmu `Fmi2Slave` declared by the interface
tables (name, causality, type, unit, description, start, range). pythonfmu's builder
writes the modelDescription from it; at run time it binds the values to the model
(`create`, `advance`, outputs, state items), which each FMU's slave module implements.
"""
from __future__ import annotations

import functools
import math
import operator
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
from fmi_calls import ERROR
from fmi_values import Spec
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

if TYPE_CHECKING:
    from fmi_shared import Shared

TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


def all_finite(values: np.ndarray) -> bool:
    """Are all values finite? Their squares' sum times 0 is 0 exactly when they are,
    unless the sum overflows; only then are they checked one by one."""
    return not math.isnan(values.dot(values) * 0.0) or bool(np.isfinite(values).all())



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



class TableSlave(Fmi2Slave):
    """A slave declared by tables of variables. Subclasses set the tables and
    implement `create`, `advance`, `output_vector`, `state_items` and `load_state` (and
    `output_getter` for String outputs)."""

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
        #: compiled ``function`` and ``context`` (`native_step`, `native_pull`)
        self.native: Any = None
        self.changed = True  # values changed since the model was built
        self.report: Callable[..., None] = _no_report
        self.getters: dict[str, Callable[[], Any]] = {}
        #: the inputs by quantity, in table order: (stem, picker, array dtype or None)
        groups: dict[str, list] = {}
        for v in self.inputs:
            groups.setdefault(v.name.partition("[")[0], []).append(v)
        self._pickers = [(stem, _picker([v.name for v in vs], "[" in vs[0].name),
                          None if "[" not in vs[0].name
                          else np.float64 if vs[0].type == "Real" else np.int64)
                         for stem, vs in groups.items()]
        #: per type but String: output name -> position in the `output_vector` of the type
        self.output_positions: dict[str, dict[str, int]] = {}
        for type_ in ("Real", "Integer", "Boolean"):
            names = [v.name for v in self.outputs if v.type == type_]
            self.output_positions[type_] = dict(zip(names, range(len(names))))
        for v in self.inputs + self.parameters:
            self.register_variable(TYPES[v.type](
                v.name, causality=getattr(Fmi2Causality, v.causality),
                variability=_variability(v.causality, v.type), description=v.description,
                getter=lambda name=v.name: self.values[name], setter=lambda value: None))
        for v in self.outputs:
            self.getters[v.name] = (self.output_getter(v.name) if v.type == "String" else
                                    self._vector_getter(v.type, self.output_positions[v.type][v.name]))
            self.register_variable(TYPES[v.type](
                v.name, causality=Fmi2Causality.output,
                variability=_variability("output", v.type), description=v.description,
                getter=self.getters[v.name]))

    def input_record(self, record: Callable[..., Any]) -> Any:
        """``record`` (the model's input dataclass, one field per input of the table: a
        quantity with corners [1..4] as one array) filled from the values."""
        v = self.values
        return record(**{stem: np.array(take(v), dtype) if dtype else take(v)
                         for stem, take, dtype in self._pickers})

    def _vector_getter(self, type_: str, position: int) -> Callable[[], Any]:
        return lambda: self.output_vector(type_)[position]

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

    def output_vector(self, type_: str) -> np.ndarray:
        """The outputs of type ``type_`` ("Real", "Integer" or "Boolean") in table order,
        as one array."""
        raise NotImplementedError

    def output_getter(self, name: str) -> Callable[[], Any]:
        """A getter for the String output ``name`` that cannot raise. Override where the
        model has String outputs."""
        raise NotImplementedError

    def native_step(self, time: float, shared: Shared) -> tuple[int, int] | None:
        """Offer the binary a doStep without Python (fmi2_python.h `NativeStep`) that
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
        model (and the outputs); return the end time of the last step. Override where the
        model has a native step."""
        raise NotImplementedError

    def outputs_finite(self) -> bool:
        """Are all Real outputs finite? Called after every step."""
        return all_finite(self.output_vector("Real"))

    def state_items(self) -> dict[str, Any]:
        """Everything that changes while stepping, as plain numbers and text."""
        raise NotImplementedError

    def load_state(self, items: Any) -> None:
        """Restore `state_items` (validated by the caller) onto ``self.model``."""
        raise NotImplementedError

