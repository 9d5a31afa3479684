"""The plant's doStep as compiled code the binary calls without Python (native_memory).

It takes the common step exactly as `Instance.do_step` and `Plant.step` take it (the
same checks and kernels, so the same bits) and hands to Python every other: a step
size that is not finite and positive, a communication point that does not continue,
a new payload, a corner near rail or skids (`near_limits`), a substep count or step size
other than the last step's, used-up noise samples, a step `advance` refuses, non-finite
outputs. It runs on the plant's own state record (`Plant.record`, `STATE_DTYPE`), in
place, so Python continues bitwise as if it had taken the steps itself.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from native_memory import (F8, I4, TABLE_FIELDS, TAKEN, NativeContext, build_ahead, problem, step_address,
                           view, within_time_tolerance)

from plant import Plant
from plant.compiled import compile_kernels
from plant.model import (LAW_DTYPE, MAX_SUBSTEPS, N_REAL_OUTPUTS, N_STATE, REAL_OUTPUT_INDEX,
                         STATE_DTYPE, advance, near_limits, substeps_needed)
from plant.model import TAKEN as ADVANCED

LAW_RECORD: Any = None  # numba's types of the records (`_compiled_names`)
STATE_RECORD: Any = None
WORK_RECORD: Any = None

CORNERS = [f"[{k}]" for k in range(1, 5)]
#: the inputs the step reads from the tables (u_lev, u_prop, payload from the Real table,
#: comm from the Integer table) and the outputs it writes (the Real outputs in
#: REAL_OUTPUT_NAMES order, the sectors and the contact), as value references in WORK_DTYPE
INPUT_NAMES = ([f"u_lev{k}" for k in CORNERS] + [f"u_prop{k}" for k in CORNERS]
               + ["payload_mass", "payload_x", "payload_y"] + [f"comm{k}" for k in CORNERS])
OUTPUT_NAMES = list(REAL_OUTPUT_INDEX) + [f"sector{k}" for k in CORNERS] + ["contact"]
#: the native step's context (`NativeContext`), besides the plant's state record: fields
#: name, dtype, shape
WORK_FIELDS = (
    *TABLE_FIELDS,  # addresses: the tables, then the arrays of `load`
    *((name, np.int64, ()) for name in ("record", "noise", "predictor", "corrector", "laws")),
    ("input_refs", np.int64, (len(INPUT_NAMES),)), ("output_refs", np.int64, (len(OUTPUT_NAMES),)),
    *((name, np.int64, ()) for name in (
        "noise_on", "noise_used", "noise_rows", "substeps", "predictor_rows",
        "predictor_columns", "corrector_columns")),
    *((name, np.float64, ()) for name in (  # time: the end of the instance's last step
        "time", "corner_acceleration", "skid_gap", "contact_damping", "step_size")),
    # the step's inputs, as `advance` takes them
    ("u_lev", np.float64, (4,)), ("u_prop", np.float64, (4,)), ("comm", np.int64, (4,)),
)
WORK_DTYPE = np.dtype([(name, dtype, shape) for name, dtype, shape in WORK_FIELDS])
#: why the native step hands a step to Python (besides native_memory.TAKEN)
NOT_CONTINUING, NEW_PAYLOAD, NEAR_LIMITS, OTHER_SUBSTEPS, NO_NOISE_AHEAD, REFUSED = range(2, 8)


def _usual(w: Any, record: Any, real_table: Any, t: float, h: float) -> int:
    """`TAKEN` if the step is one the native step takes, else why not: the checks of
    `Instance.do_step` and those that choose `Plant.step`'s path."""
    if not (math.isfinite(h) and h > 0.0 and math.isfinite(t)
            and within_time_tolerance(t, w.time)):
        return NOT_CONTINUING
    for k in range(3):
        if real_table[w.input_refs[8 + k]] != record.payload[k]:
            return NEW_PAYLOAD
    gap_range = record.gap_range
    if near_limits(gap_range[0], gap_range[1], gap_range[2], h, w.corner_acceleration,
                   w.skid_gap):
        return NEAR_LIMITS
    needed = substeps_needed(h, abs(record.state[7]), 0.0)
    if not (needed <= MAX_SUBSTEPS and math.ceil(needed) == w.substeps and h == w.step_size):
        return OTHER_SUBSTEPS
    if w.noise_on and w.noise_used >= w.noise_rows:
        return NO_NOISE_AHEAD
    return TAKEN


def _step(context_address: Any, t: float, h: float) -> int:
    """The native step (compiled by `build_ahead`): `TAKEN`, or why Python is to take it."""
    w = view(context_address, 1, WORK_RECORD)[0]
    records = view(w.record, 1, STATE_RECORD)
    record = records[0]
    real_table = view(w.table_real, w.n_real, F8)
    usual = _usual(w, record, real_table, t, h)
    if usual != TAKEN:
        return usual
    integer_table = view(w.table_integer, w.n_integer, I4)
    boolean_table = view(w.table_boolean, w.n_boolean, I4)
    u_lev, u_prop, comm, refs = w.u_lev[:], w.u_prop[:], w.comm[:], w.input_refs
    noise = np.zeros(4)
    if w.noise_on:
        noise = view(w.noise, (w.noise_rows, 4), F8)[w.noise_used]
    for k in range(4):
        u_lev[k], u_prop[k] = real_table[refs[k]], real_table[refs[4 + k]]
        comm[k] = integer_table[refs[11 + k]]
    status = advance(records, u_lev, u_prop, comm, noise,
                     view(w.predictor, (w.predictor_rows, w.predictor_columns), F8),
                     view(w.corrector, (N_STATE, w.corrector_columns), F8), w.substeps,
                     view(w.laws, 1, LAW_RECORD), False, w.contact_damping, h)
    if status != ADVANCED:
        return REFUSED
    if w.noise_rows > 0:  # (`PlantNative.pull` tells the sensors)
        w.noise_used += 1
    w.time = t + h
    out_refs = w.output_refs
    for k in range(N_REAL_OUTPUTS):
        real_table[out_refs[k]] = record.outputs[k]
    for k in range(4):
        integer_table[out_refs[N_REAL_OUTPUTS + k]] = record.sectors[k]
    boolean_table[out_refs[N_REAL_OUTPUTS + 4]] = record.contact
    return TAKEN


def _compiled_names(numba: Any) -> dict[str, Any]:
    """The names of this module `_step` calls, compiled (`build_ahead`), after the
    plant's kernels."""
    if not compile_kernels(cache=False):
        raise RuntimeError("numba does not compile the plant's kernels here")
    return {"LAW_RECORD": numba.from_dtype(LAW_DTYPE),
            "STATE_RECORD": numba.from_dtype(STATE_DTYPE),
            "WORK_RECORD": numba.from_dtype(WORK_DTYPE), "_usual": numba.njit(_usual),
            "near_limits": numba.njit(inline="always")(near_limits),  # the plant's own
            "substeps_needed": numba.njit(inline="always")(substeps_needed)}


def build_native_ahead(root: Path) -> Path:
    """Compile the native step into the FMU at ``root`` (`native_memory.build_ahead`)."""
    return build_ahead(_step, _compiled_names, root)


class PlantNative:
    """The context of the plant's native step for one instance, and its way in and out
    of the `Plant`."""

    @staticmethod
    def address(root: Path) -> int | None:
        """The native step, loaded once per process from the FMU unpacked at ``root``, or
        None: doSteps run in Python (`native_memory.step_address`; `problem` says why)."""
        return step_address(_step, root)

    @staticmethod
    def problem(root: Path) -> str:
        """Why doSteps run in Python ('' where the native step loaded)."""
        return problem(_step, root)

    def __init__(self, function: int, tables: dict[str, np.ndarray],
                 reference_of: dict[str, int]) -> None:
        self.function = function  # (`address`)
        self.context = NativeContext(WORK_DTYPE, tables)
        w = self.work = self.context.fields
        w["input_refs"] = [reference_of[n] for n in INPUT_NAMES]
        w["output_refs"] = [reference_of[n] for n in OUTPUT_NAMES]

    def load(self, plant: Plant, time: float) -> None:
        """Continue the plant after a step (`Plant.last_stepper`), with ``time`` the end of
        the instance's last step: the native steps work on its own `Plant.record`."""
        assert plant.last_stepper is not None
        step_size, substeps, stepper = plant.last_stepper
        lin, c, w = plant.linear_part(plant.payload), self.context, self.work
        c.put("record", plant.record)
        w["time"], w["step_size"], w["substeps"] = time, step_size, substeps
        w["corner_acceleration"], w["contact_damping"] = (lin.corner_acceleration,
                                                          lin.contact_damping)
        w["skid_gap"] = plant.params.skid_gap
        w["predictor_rows"], w["predictor_columns"] = c.put("predictor", stepper.predictor).shape
        w["corrector_columns"] = c.put("corrector", stepper.corrector).shape[1]
        c.put("laws", plant.laws)
        ahead = plant.sensors.ahead()
        w["noise_on"], w["noise_used"], w["noise_rows"] = ahead is not None, 0, 0
        if ahead is not None:  # the samples drawn ahead (none: Python draws them)
            block, w["noise_used"] = ahead
            w["noise_rows"] = len(block)
            c.put("noise", block if len(block) else np.zeros((1, 4)))

    def pull(self, plant: Plant) -> float:
        """After the native steps on ``plant``'s record: tell its sensors the noise samples
        those used; the end time of the instance's last step."""
        if self.work["noise_rows"] > 0:
            plant.sensors.used_ahead(int(self.work["noise_used"]))
        return float(self.work["time"])
