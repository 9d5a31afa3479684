"""The memory the FMU's binary and its Python side share (fmi2_python.h `Shared`), and
the contract between the two.

`Shared` holds the inputs and outputs the binary answers gets and sets of without
calling Python, and the native step it may take doSteps with; `_SharedLayout` mirrors
the C struct field by field. The binary describes the layout it was compiled with, its
constants and the methods it calls (fmi2_python.c `describe_contract`), and
`contract_problem` compares that with this side at every instantiation: a mismatch (a
binary and Python code from different sources) refuses the instance with a message
instead of serving wrong numbers.
"""
from __future__ import annotations

import ctypes
import inspect
import math
from typing import TYPE_CHECKING

import numpy as np
from fmi_values import Spec
from native_memory import TAKEN

if TYPE_CHECKING:
    from fmi_slave import TableSlave

SERVE_GET, SERVE_SET = 1, 2  # fmi2_python.h: what the binary may answer without Python
INT32_RANGE = (-2**31, 2**31 - 1)


def _index(positions: list[int]) -> slice | np.ndarray:
    """An index of these positions: a slice where they are consecutive (cheaper to take
    and to assign through than an index array)."""
    first = positions[0] if positions else 0
    if positions == list(range(first, first + len(positions))):
        return slice(first, first + len(positions))
    return np.array(positions, dtype=np.intp)


class _SharedTable(ctypes.Structure):
    _fields_ = [("n", ctypes.c_uint32), ("value", ctypes.c_void_p), ("low", ctypes.c_void_p),
                ("high", ctypes.c_void_p), ("access", ctypes.c_void_p)]


class _SharedLayout(ctypes.Structure):  # fmi2_python.h `Shared`, field by field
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
    Python (fmi2_python.h), in memory this object owns. `Instance` keeps them current:
    after every call that ends in stepping mode it writes the outputs (and the inputs)
    here and allows the binary to serve them (``fast``); before every call it takes the
    inputs the binary was given (``dirty``). Sets the binary serves are exactly those
    `Instance` would accept: inputs, each value within its declared range (not NaN)."""

    def __init__(self, slave: TableSlave) -> None:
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
        #: the value reference of each variable, and the values per type (by reference)
        self.reference_of = {var.name: vr for vr, var in slave.vars.items()}
        self.tables = {column.type: column.value for column in self.columns}
        #: per column with outputs: the outputs' positions in the slave's `output_vector`
        self.output_columns = [(column, _index([slave.output_positions[column.type][n]
                                                for n in column.output_names]))
                               for column in self.columns if column.output_names]

    @property
    def address(self) -> int:
        return ctypes.addressof(self.layout)

    def take_inputs(self, slave: TableSlave) -> None:
        """Copy the inputs the binary was given into the slave's values."""
        self.layout.dirty = 0
        values = slave.values
        for column in self.input_columns:
            taken = column.value[column.input_refs].tolist()
            values.update(zip(column.input_names, map(bool, taken) if column.boolean else taken))

    def publish(self, slave: TableSlave, stepping: bool, inputs: bool) -> None:
        """Write the outputs (and with ``inputs`` the inputs) here; serve them while
        ``stepping``."""
        self.layout.fast = 0
        if not stepping:
            return
        for column, positions in self.output_columns:
            column.value[column.output_refs] = slave.output_vector(column.type)[positions]
        if inputs:
            for column in self.columns:
                column.value[column.input_refs] = [slave.values[n] for n in column.input_names]
        self.layout.fast = 1


def _layout_of_this_side() -> dict[str, str]:
    """What `describe_contract` of a binary built from the same sources says, without its
    methods: per structure its size, per field its offset and size, the constants."""
    described = {}
    for struct in (_SharedLayout, _SharedTable):
        c_name = struct.__name__.strip("_").replace("Layout", "")
        for name, *_ in struct._fields_:
            field = getattr(struct, name)
            described[f"{c_name}.{name}"] = f"{field.offset}:{field.size}"
        described[c_name] = f"0:{ctypes.sizeof(struct)}"  # (after its fields: they say more)
    described.update(NATIVE_TAKEN=str(TAKEN), SERVE_GET=str(SERVE_GET),
                     SERVE_SET=str(SERVE_SET))
    return described


def contract_problem(contract: str, instance_class: type) -> str:
    """'' if the binary's ``contract`` (fmi2_python.c `describe_contract`: "name=value"
    pairs, "methods=" the methods it calls as "name/number of arguments") is what this
    side implements, else the first difference."""
    described = dict(pair.partition("=")[::2] for pair in contract.split())
    methods = described.pop("methods", "")
    for name, here in _layout_of_this_side().items():
        there = described.pop(name, "nothing")
        if there != here:
            return f"{name} is {there} in the binary and {here} in the Python code"
    if described:
        return f"the binary has {', '.join(sorted(described))}, which the Python code has not"
    for method in filter(None, methods.split(",")):
        name, _, count = method.partition("/")
        function = getattr(instance_class, name, None)
        if not callable(function):
            return f"the binary calls {name}, which {instance_class.__name__} does not have"
        parameters = list(inspect.signature(function).parameters)[1:]
        if count != str(len(parameters)):
            return (f"the binary calls {name} with {count} arguments, "
                    f"{instance_class.__name__}.{name} takes {len(parameters)}")
    return ""
