"""FMI glue shared by the two adapters: an interface table becomes pythonfmu variables.

Bundled into both FMUs (same code, one module name, so two FMUs in one process share
it harmlessly). A Python exception never reaches pythonfmu, which would turn it into
fmi2Fatal: failures are logged with the FMU logger at status error, and `do_step`
returns False, which the host sees as fmi2Discard. Setters only store values; they
are checked where they are used, so a NaN input is reported by the step that would
have used it and the model state stays as it was.

Outputs are defined in initialization mode too (FMI 2.0 InitialUnknowns): an output
read there builds the model from the parameters and inputs set so far, again after
each change. Masters that iterate over connections during initialization (libcosim)
thereby see the same initial values as one that initializes component by component.
"""
from __future__ import annotations

import pickle
from typing import Any, Callable

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


def _variability(causality: str, type_: str) -> Fmi2Variability:
    if causality == "parameter":
        return Fmi2Variability.fixed
    return Fmi2Variability.continuous if type_ == "Real" else Fmi2Variability.discrete


class TableSlave(Fmi2Slave):
    """A slave declared by tables of variables (objects with name, causality, type,
    unit, description, start). Subclasses set the tables and implement `create`,
    `advance` and `output_getter`."""

    inputs: list = []
    outputs: list = []
    parameters: list = []

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.values = {v.name: v.start for v in self.inputs + self.parameters}
        self.model: Any = None
        self.failure = ""  # why this instance can no longer step
        self.changed = True  # values changed since the model was built
        self._stepping = False
        self._read_plans: dict = {}
        for v in self.inputs + self.parameters:
            self.register_variable(TYPES[v.type](
                v.name, causality=getattr(Fmi2Causality, v.causality),
                variability=_variability(v.causality, v.type), description=v.description,
                getter=lambda name=v.name: self.values[name],
                setter=lambda value, name=v.name: self._set(name, value)))
        self._step_getters = {}
        for v in self.outputs:
            plain = self.output_getter(v.name)
            self._step_getters[v.name] = plain
            self.register_variable(TYPES[v.type](
                v.name, causality=Fmi2Causality.output,
                variability=_variability("output", v.type), description=v.description,
                getter=lambda plain=plain: self._initial_value(plain)))

    def _set(self, name: str, value: Any) -> None:
        self.values[name] = value
        if not self._stepping:
            self.changed = True

    def _initial_value(self, getter: Callable[[], Any]) -> Any:
        """An output read in initialization mode: from a model of the current values."""
        if self.changed:
            self._build()
        return getter()

    def _build(self) -> None:
        self.changed = False
        try:
            self.model = self.create()
            self.failure = ""
        except Exception as error:  # parameters: named in the message
            self.failure = f"{self.instance_name}: initialization failed: {error}"

    # ----- fast reads of Real outputs held in one vector -----
    def real_vector(self) -> Any:
        """The Real outputs as one array in `real_names` order, or None (then every
        value goes through its getter)."""
        return None

    real_names: tuple = ()

    def get_real(self, vrs: list) -> list:
        if self._stepping:
            plan = self._read_plans.get(tuple(vrs))
            if plan is None:
                plan = self._read_plans[tuple(vrs)] = self._plan(vrs)
            if plan is not False:
                return self.real_vector()[plan].tolist()
        return super().get_real(vrs)

    def _plan(self, vrs: list) -> Any:
        index = {name: i for i, name in enumerate(self.real_names)}
        names = [self.vars[vr].name for vr in vrs]
        if not all(name in index for name in names):
            return False
        return np.array([index[name] for name in names], dtype=int)

    # ----- to implement -----
    def create(self) -> Any:
        """Build (or reset) the model from ``self.values`` and set its initial outputs;
        called in initialization mode, again after values changed."""
        raise NotImplementedError

    def advance(self, current_time: float, step_size: float) -> None:
        """One communication step; raise ValueError with a clear message on bad input."""
        raise NotImplementedError

    def output_getter(self, name: str) -> Callable[[], Any]:
        """A getter for output ``name`` that cannot raise."""
        raise NotImplementedError

    # ----- FMI callbacks -----
    def report(self, message: str, status: Fmi2Status = Fmi2Status.error) -> None:
        """Log through the FMU logger (the host formats it printf-style: escape %)."""
        self.log(message.replace("%", "%%"), status)

    def exit_initialization_mode(self) -> bool:
        if self.changed or self.model is None:
            self._build()
        if self.failure:
            self.report(self.failure)
        for var in self.vars.values():  # stepping: outputs are plain reads
            if var.name in self._step_getters:
                var.getter = self._step_getters[var.name]
        self._stepping = True
        return True

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.failure:
            self.report(self.failure + " (no step taken)")
            return False
        try:
            self.advance(current_time, step_size)
            return True
        except Exception as error:  # bad input, or a numerical failure of the model
            self.report(f"{self.instance_name}: step at t={current_time} s failed: {error}")
            return False

    # ----- whole state, not only the registered variables -----
    def state_items(self) -> dict[str, Any]:
        return {"values": self.values, "model": self.model, "failure": self.failure}

    def _get_fmu_state(self) -> bytes:
        return pickle.dumps(self.state_items())

    def _set_fmu_state(self, state: bytes) -> None:
        for name, value in pickle.loads(state).items():
            setattr(self, name, value)

    @staticmethod
    def _fmu_state_to_bytes(state: bytes) -> bytes:
        return state

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> bytes:
        return bytes(state)
