"""The plant's doStep as compiled code the binary calls without Python (native_memory).

It takes the common step exactly as `Instance.do_step` and `Plant.step` take it (the
same checks and kernels, so the same bits) and hands to Python every other: a step
size that is not finite and positive, a communication point that does not continue,
a new payload, a corner near rail or skids (`near_limits`), a substep count or step size
other than the last step's, used-up noise samples, a step `advance` refuses, non-finite
outputs. It runs on the plant's state record (`Plant.snapshot`, `STATE_DTYPE`), which
`PlantNative.load` copies in and `PlantNative.pull` gives back to `Plant.restore`, so Python
continues bitwise as if it had taken the steps itself.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from native_memory import (F8, I4, I8, TAKEN, Context, build_ahead, problem, step_address, view,
                           within_time_tolerance)

from plant import Plant
from plant.compiled import compile_kernels
from plant.model import (LAW_DTYPE, MAX_SUBSTEPS, N_REAL_OUTPUTS, N_STATE, REAL_OUTPUT_INDEX,
                         STATE_DTYPE, advance, near_limits, substeps_needed)
from plant.model import TAKEN as ADVANCED

LAW_RECORD: Any = None  # numba's types of LAW_DTYPE and STATE_DTYPE (`_compiled_names`)
STATE_RECORD: Any = None

#: context slots: the plant's state record, then arrays (F8 unless noted) ...
(RECORD, SCALARS, COUNTS, NOISE, PREDICTOR, CORRECTOR, LAWS, REAL_TABLE, INTEGER_TABLE,
 BOOLEAN_TABLE, INPUT_REFS, OUTPUT_REFS, NEW_STATE, REAL, SECTORS, NEW_END_FORCE, EXTREMES,
 U_LEV, U_PROP, COMM) = range(20)
N_SLOTS = 20
#: ... SCALARS, by position: what the step needs besides the record
TIME, CORNER_ACCELERATION, SKID_GAP, CONTACT_DAMPING, STEP_SIZE = range(5)
N_SCALARS = 5
#: ... COUNTS (int64), by position
(NOISE_ON, NOISE_USED, NOISE_ROWS, SUBSTEPS, PREDICTOR_ROWS, PREDICTOR_COLUMNS,
 CORRECTOR_COLUMNS, N_REAL, N_INTEGER, N_BOOLEAN) = range(10)
N_COUNTS = 10
#: ... INPUT_REFS (int64): the value references of these inputs: u_lev, u_prop, payload in
#: the Real table, comm in the Integer table; OUTPUT_REFS: of the Real outputs in
#: REAL_OUTPUT_NAMES order, the sectors and the contact
CORNERS = [f"[{k}]" for k in range(1, 5)]
INPUT_NAMES = ([f"u_lev{k}" for k in CORNERS] + [f"u_prop{k}" for k in CORNERS]
               + ["payload_mass", "payload_x", "payload_y"] + [f"comm{k}" for k in CORNERS])
OUTPUT_NAMES = list(REAL_OUTPUT_INDEX) + [f"sector{k}" for k in CORNERS] + ["contact"]
N_INPUT_REFS, N_OUTPUT_REFS = len(INPUT_NAMES), len(OUTPUT_NAMES)
#: why the native step hands a step to Python (besides native_memory.TAKEN)
NOT_CONTINUING, NEW_PAYLOAD, NEAR_LIMITS, OTHER_SUBSTEPS, NO_NOISE_AHEAD, REFUSED = range(2, 8)


def _usual(c: Any, record: Any, scalars: Any, counts: Any, t: float, h: float) -> int:
    """`TAKEN` if the step is one the native step takes, else why not: the checks of
    `Instance.do_step` and those that choose `Plant.step`'s path."""
    if not (math.isfinite(h) and h > 0.0 and math.isfinite(t)
            and within_time_tolerance(t, scalars[TIME])):
        return NOT_CONTINUING
    real_table, refs = view(c[REAL_TABLE], counts[N_REAL], F8), view(c[INPUT_REFS], N_INPUT_REFS, I8)
    for k in range(3):
        if real_table[refs[8 + k]] != record.payload[k]:
            return NEW_PAYLOAD
    gap_range = record.gap_range
    if near_limits(gap_range[0], gap_range[1], gap_range[2], h, scalars[CORNER_ACCELERATION],
                   scalars[SKID_GAP]):
        return NEAR_LIMITS
    needed = substeps_needed(h, abs(record.state[7]), 0.0)
    if not (needed <= MAX_SUBSTEPS and math.ceil(needed) == counts[SUBSTEPS]
            and h == scalars[STEP_SIZE]):
        return OTHER_SUBSTEPS
    if counts[NOISE_ON] and counts[NOISE_USED] >= counts[NOISE_ROWS]:
        return NO_NOISE_AHEAD
    return TAKEN


def _step(context_address: Any, t: float, h: float) -> int:
    """The native step (compiled by `build_ahead`): `TAKEN`, or why Python is to take it."""
    c = view(context_address, N_SLOTS, I8)
    scalars, counts = view(c[SCALARS], N_SCALARS, F8), view(c[COUNTS], N_COUNTS, I8)
    record = view(c[RECORD], 1, STATE_RECORD)[0]
    usual = _usual(c, record, scalars, counts, t, h)
    if usual != TAKEN:
        return usual
    real_table = view(c[REAL_TABLE], counts[N_REAL], F8)
    integer_table = view(c[INTEGER_TABLE], counts[N_INTEGER], I4)
    boolean_table = view(c[BOOLEAN_TABLE], counts[N_BOOLEAN], I4)
    refs, out_refs = view(c[INPUT_REFS], N_INPUT_REFS, I8), view(c[OUTPUT_REFS], N_OUTPUT_REFS, I8)
    # (views as plain arrays, [:]: the kernels take no numba nested array)
    state, last_comm, end_force = record.state[:], record.comm[:], record.end_force[:]
    noise = np.zeros(4)
    if counts[NOISE_ON]:
        noise = view(c[NOISE], (counts[NOISE_ROWS], 4), F8)[counts[NOISE_USED]]
    u_lev, u_prop, comm = view(c[U_LEV], 4, F8), view(c[U_PROP], 4, F8), view(c[COMM], 4, I8)
    for k in range(4):
        u_lev[k], u_prop[k] = real_table[refs[k]], real_table[refs[4 + k]]
    for k in range(4):
        comm[k] = integer_table[refs[11 + k]]
    predictor = view(c[PREDICTOR], (counts[PREDICTOR_ROWS], counts[PREDICTOR_COLUMNS]), F8)
    corrector = view(c[CORRECTOR], (N_STATE, counts[CORRECTOR_COLUMNS]), F8)
    new_state, real = view(c[NEW_STATE], N_STATE, F8), view(c[REAL], N_REAL_OUTPUTS, F8)
    sectors, new_end_force = view(c[SECTORS], 4, I8), view(c[NEW_END_FORCE], 7, F8)
    extremes = view(c[EXTREMES], 3, F8)
    status, thrust_average, edge_age = advance(
        state, u_lev, u_prop, comm, last_comm, noise, end_force,
        record.end_current, predictor, corrector, counts[SUBSTEPS],
        view(c[LAWS], 1, LAW_RECORD), False, scalars[CONTACT_DAMPING], h, record.edge_age,
        new_state, real, sectors, new_end_force, extremes)
    if status != ADVANCED or not np.isfinite(real).all():
        return REFUSED
    state[:], last_comm[:], end_force[:] = new_state, comm, new_end_force
    record.gap_range[:] = extremes
    record.end_current = True
    if counts[NOISE_ROWS] > 0:  # the generator before the block, and the samples used of it
        counts[NOISE_USED] += 1
        record.noise[10] = counts[NOISE_USED]
    record.edge_age, record.thrust_average = edge_age, thrust_average
    record.time += h
    scalars[TIME] = t + h
    contact = extremes[0] <= 0.0 or extremes[1] >= scalars[SKID_GAP]
    record.contact = contact
    record.outputs[:] = real
    record.sectors[:] = sectors
    for k in range(N_REAL_OUTPUTS):
        real_table[out_refs[k]] = real[k]
    for k in range(4):
        integer_table[out_refs[N_REAL_OUTPUTS + k]] = sectors[k]
    boolean_table[out_refs[N_REAL_OUTPUTS + 4]] = contact
    return TAKEN


def _compiled_names(numba: Any) -> dict[str, Any]:
    """The names of this module `_step` calls, compiled (`build_ahead`), after the
    plant's kernels."""
    if not compile_kernels(cache=False):
        raise RuntimeError("numba does not compile the plant's kernels here")
    return {"LAW_RECORD": numba.from_dtype(LAW_DTYPE),
            "STATE_RECORD": numba.from_dtype(STATE_DTYPE), "_usual": numba.njit(_usual),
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
        c = self.context = Context(N_SLOTS)
        self.record = c.put(RECORD, np.zeros(1, STATE_DTYPE))
        self.scalars = c.put(SCALARS, np.zeros(N_SCALARS))
        self.counts = c.put(COUNTS, np.zeros(N_COUNTS, np.int64))
        for slot, size in ((NEW_STATE, N_STATE), (REAL, N_REAL_OUTPUTS), (NEW_END_FORCE, 7),
                           (EXTREMES, 3), (U_LEV, 4), (U_PROP, 4)):
            c.put(slot, np.zeros(size))
        c.put(SECTORS, np.zeros(4, np.int64))
        c.put(COMM, np.zeros(4, np.int64))
        for slot, name, count in ((REAL_TABLE, "Real", N_REAL),
                                  (INTEGER_TABLE, "Integer", N_INTEGER),
                                  (BOOLEAN_TABLE, "Boolean", N_BOOLEAN)):
            c.put(slot, tables[name])
            self.counts[count] = len(tables[name])
        c.put(INPUT_REFS, np.array([reference_of[n] for n in INPUT_NAMES], np.int64))
        c.put(OUTPUT_REFS, np.array([reference_of[n] for n in OUTPUT_NAMES], np.int64))

    def load(self, plant: Plant, time: float) -> None:
        """Take over the plant's state after a step (`Plant.last_stepper`), with ``time``
        the end of the instance's last step."""
        assert plant.last_stepper is not None
        step_size, substeps, stepper = plant.last_stepper
        self.record[0] = plant.snapshot()
        lin = plant.linear_part(plant.payload)
        c, counts = self.context, self.counts
        self.scalars[:] = (time, lin.corner_acceleration, plant.params.skid_gap,
                           lin.contact_damping, step_size)
        predictor = c.put(PREDICTOR, stepper.predictor)
        c.put(CORRECTOR, stepper.corrector)
        c.put(LAWS, plant.laws)
        counts[:N_REAL] = (0, 0, 0, substeps, *predictor.shape, stepper.corrector.shape[1])
        ahead = plant.sensors.ahead()
        counts[NOISE_ON] = ahead is not None
        if ahead is not None:  # the samples drawn ahead (none: Python draws them)
            block, counts[NOISE_USED] = ahead
            counts[NOISE_ROWS] = len(block)
            c.put(NOISE, block if len(block) else np.zeros((1, 4)))

    def pull(self) -> tuple[np.ndarray, float]:
        """The plant's state record after the native steps (for `Plant.restore`) and the
        end time of the instance's last step."""
        return self.record[0].copy(), float(self.scalars[TIME])
