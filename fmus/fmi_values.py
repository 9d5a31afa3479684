"""The values of an FMU instance as the FMI getters and setters see them: what is checked
of each variable (`Spec`), what a get or set of one array of value references needs
(`Access`, worked out once per array), and the reads and writes (`Values`)."""
from __future__ import annotations

import ctypes
import math
import sys
from typing import TYPE_CHECKING, Any

import numpy as np
from fmi_calls import FmiError

if TYPE_CHECKING:
    from fmi_slave import TableSlave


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

    def __init__(self, specs: list[Spec], slave: TableSlave) -> None:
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


class Values:
    """The getters' and setters' view of one slave's values: value references to
    variables, and the checks of every value set."""

    def __init__(self, slave: TableSlave) -> None:
        self.slave = slave
        self.plans: dict[tuple[str, bytes], Access] = {}
        self.variables = {(type(var).__name__, vr): slave.table[var.name]
                          for vr, var in slave.vars.items()}

    def plan(self, type_: str, vr_address: int, n: int) -> Access:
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

    def read(self, type_: str, vr_address: int, n: int, initializing: bool) -> list:
        """The values of these value references (``initializing``: before stepping,
        where outputs follow the values set)."""
        plan = self.plan(type_, vr_address, n)
        slave = self.slave
        if plan.outputs and slave.changed and initializing:
            problem = slave.build()  # outputs in initialization mode follow the values
            if problem:
                raise FmiError(f"outputs are undefined: {problem}")
        if plan.vector_index is not None:
            return slave.output_vector(plan.specs[0].type)[plan.vector_index].tolist()
        values = slave.values
        return [get() if get is not None else values[name] for get, name in plan.reads]

    def write(self, type_: str, vr_address: int, n: int, values: list, stepping: bool
              ) -> None:
        """Set these value references to ``values``, each checked first (``stepping``:
        fixed parameters are refused)."""
        plan = self.plan(type_, vr_address, n)
        if plan.outputs or (plan.parameters and stepping):
            for var in plan.specs:
                if var.causality == "output":
                    raise FmiError(f"{var.name} is an output and cannot be set")
                if var.causality == "parameter" and stepping:
                    raise FmiError(f"{var.name} is a fixed parameter: set it before "
                                   f"exitInitializationMode (or reset the instance)")
        for (low, high, _), value, var in zip(plan.writes, values, plan.specs):
            if low is not None and not low <= value <= high:  # also NaN
                raise FmiError(var.problem(value))
        target = self.slave.values
        for (_, _, name), value in zip(plan.writes, values):
            target[name] = value
        if not stepping:
            self.slave.changed = True

