"""The controller's doStep as compiled code the binary calls without Python (native_memory).

It takes the common step exactly as `Instance.do_step`, `MaglevController.advance` and
`Controller.step` take it (the same checks and kernels, so the same bits): a step
between samples, or a sample that `usual_sample` takes (running levitation, a started
feed, plausible measurements and references in range, finite commands). Every other
step goes to Python: a step size that is not finite, positive and the sample time's
fraction of the last step, a communication point that does not continue, and every
sample `usual_sample` refuses (a fault to report, lift-off, a mode switch, lev_on off,
landing, non-finite commands). It runs on the controller's own state record
(`Controller.records`), in place.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from native_memory import (F8, I4, TABLE_FIELDS, TAKEN, NativeContext, build_ahead, problem,
                           step_address, view, within_time_tolerance)

from controller.compiled import compile_kernels
from controller.controller import (N_REAL_OUTPUTS, SAMPLED, STATE_DTYPE, Controller,
                                   usual_sample)
from controller.levitation import LAW_DTYPE as LEVITATION_LAW_DTYPE
from controller.propulsion import LAW_DTYPE as PROPULSION_LAW_DTYPE

#: numba's types of the law records, the state record and the context (`_compiled_names`)
LEVITATION_RECORD: Any = None
PROPULSION_RECORD: Any = None
STATE_RECORD: Any = None
WORK_RECORD: Any = None

#: the inputs the step reads from the tables, as value references in WORK_DTYPE: d_meas
#: (4), i_meas (4), x_meas, x_edge_age, the four references, x_ref in the Real table;
#: lev_on, prop_on, zero_power in the Boolean table. The outputs it writes: the Real
#: outputs in `real_outputs` order, then the fault
INPUT_NAMES = ([f"d_meas[{k}]" for k in range(1, 5)] + [f"i_meas[{k}]" for k in range(1, 5)]
               + ["x_meas", "x_edge_age", "z_ref", "alpha_ref", "beta_ref", "delta_ref", "x_ref",
                  "lev_on", "prop_on", "zero_power"])
#: the native step's context (`NativeContext`), besides the controller's state record:
#: fields name, dtype, shape
WORK_FIELDS = (
    *TABLE_FIELDS,  # addresses: the tables, then the arrays of `load`
    *((name, np.int64, ()) for name in ("record", "levitation_laws", "propulsion_laws")),
    ("input_refs", np.int64, (len(INPUT_NAMES),)), ("output_refs", np.int64, (N_REAL_OUTPUTS + 1,)),
    # the slave's steps, its steps per sample, the samples taken; the end of the last step
    ("steps", np.int64, ()), ("steps_per_sample", np.int64, ()), ("samples", np.int64, ()),
    ("time", np.float64, ()), ("sample_time", np.float64, ()),
    ("outputs", np.float64, (N_REAL_OUTPUTS,)),  # the Real outputs of the last sample
    *((name, np.float64, (4,)) for name in ("gaps", "currents", "references")),  # a sample's
)
WORK_DTYPE = np.dtype([(name, dtype, shape) for name, dtype, shape in WORK_FIELDS])
#: a step shorter than this fraction of Ts is a master's accumulated time round-off (a
#: final 1e-13 s remainder), not a step: the controller holds its outputs
REMAINDER = 1e-6
#: what `steps_per_sample` answers for a step that takes no sample, and for one that
#: does not fit the sample time
HOLD, MISFIT = 0, -1
#: why the native step hands a step to Python (besides native_memory.TAKEN)
NOT_CONTINUING, OTHER_STEP_SIZE, NOT_USUAL = range(2, 5)


def steps_per_sample(sample_time: float, step: float, known: int) -> int:
    """How many communication steps of ``step`` s make one sample of ``sample_time`` s:
    n >= 1 where the sample time is n steps (to 1e-6 relative) and, unless ``known`` is 0,
    n is ``known`` (the steps per sample so far); `HOLD` for a step below `REMAINDER` of a
    sample (a master's round-off: no sample, the outputs held); `MISFIT` for any other.
    `MaglevController.advance` and the native step schedule the samples by it."""
    if step < REMAINDER * sample_time:
        return HOLD
    ratio = sample_time / step
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-6 * ratio or (known != 0 and n != known):
        return MISFIT
    return n


def _step(context_address: Any, t: float, h: float) -> int:
    """The native step (compiled by `build_ahead`): `TAKEN`, or why Python is to take it."""
    w = view(context_address, 1, WORK_RECORD)[0]
    if not (math.isfinite(h) and h > 0.0 and math.isfinite(t)
            and within_time_tolerance(t, w.time)):
        return NOT_CONTINUING
    n = steps_per_sample(w.sample_time, h, w.steps_per_sample)
    if n < 1 or n != w.steps_per_sample:
        return OTHER_STEP_SIZE
    if (w.steps + 1) % n == 0:
        status = _sample(w)
        if status != TAKEN:
            return status
    w.steps += 1
    w.time = t + h
    return TAKEN


def _sample(w: Any) -> int:
    """`Controller.step`'s usual sample (`usual_sample`) on the inputs in the tables;
    `TAKEN`, or `NOT_USUAL` with nothing changed."""
    real_table = view(w.table_real, w.n_real, F8)
    boolean_table = view(w.table_boolean, w.n_boolean, I4)
    refs = w.input_refs
    gaps, currents, references = w.gaps[:], w.currents[:], w.references[:]
    for k in range(4):
        gaps[k], currents[k] = real_table[refs[k]], real_table[refs[4 + k]]
        references[k] = real_table[refs[10 + k]]  # z, alpha, beta, delta
    if usual_sample(view(w.record, 1, STATE_RECORD), view(w.levitation_laws, 1, LEVITATION_RECORD),
                    view(w.propulsion_laws, 1, PROPULSION_RECORD), gaps, currents,
                    real_table[refs[8]], real_table[refs[9]], references, real_table[refs[14]],
                    boolean_table[refs[15]] != 0, boolean_table[refs[16]] != 0,
                    boolean_table[refs[17]] != 0, w.outputs[:]) != SAMPLED:
        return NOT_USUAL
    w.samples += 1
    out_refs = w.output_refs
    for k in range(N_REAL_OUTPUTS):
        real_table[out_refs[k]] = w.outputs[k]
    boolean_table[out_refs[N_REAL_OUTPUTS]] = 0  # no fault
    return TAKEN


def _compiled_names(numba: Any) -> dict[str, Any]:
    """The names of this module `_step` calls, compiled (`build_ahead`), after the
    controller's kernels."""
    if not compile_kernels(cache=False):
        raise RuntimeError("numba does not compile the controller's kernels here")
    return {"LEVITATION_RECORD": numba.from_dtype(LEVITATION_LAW_DTYPE),
            "PROPULSION_RECORD": numba.from_dtype(PROPULSION_LAW_DTYPE),
            "STATE_RECORD": numba.from_dtype(STATE_DTYPE),
            "WORK_RECORD": numba.from_dtype(WORK_DTYPE),
            "_sample": numba.njit(_sample), "steps_per_sample": numba.njit(steps_per_sample)}


def build_native_ahead(root: Path) -> Path:
    """Compile the native step into the FMU at ``root`` (`native_memory.build_ahead`)."""
    return build_ahead(_step, _compiled_names, root)


class ControllerNative:
    """The context of the controller's native step for one instance, and its way in and
    out of the slave's state items."""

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
                 reference_of: dict[str, int], real_outputs: list[str]) -> None:
        self.function = function  # (`address`)
        if len(real_outputs) != N_REAL_OUTPUTS:
            raise ValueError(f"{len(real_outputs)} Real outputs, the native step writes "
                             f"{N_REAL_OUTPUTS}")
        self.context = NativeContext(WORK_DTYPE, tables)
        w = self.work = self.context.fields
        w["input_refs"] = [reference_of[n] for n in INPUT_NAMES]
        w["output_refs"] = [reference_of[n] for n in real_outputs + ["fault"]]

    def load(self, controller: Controller, steps: int, steps_per_sample: int,
             time: float) -> None:
        """Continue ``controller`` after a step, with the slave's ``steps`` and
        ``steps_per_sample`` and ``time`` the end of the instance's last step: the native
        steps work on its own `Controller.records`."""
        c, w = self.context, self.work
        c.put("record", controller.records)
        c.put("levitation_laws", controller.levitation.laws)
        c.put("propulsion_laws", controller.propulsion.laws)
        w["time"], w["sample_time"] = time, controller.params.Ts
        w["steps"], w["steps_per_sample"], w["samples"] = steps, steps_per_sample, 0

    def pull(self) -> tuple[np.ndarray | None, int, float]:
        """After the native steps on the controller's record: the Real outputs of the last
        sample (None if none was taken), the slave's steps and the end time of the
        instance's last step."""
        w = self.work
        outputs = w["outputs"].copy() if w["samples"] else None
        return outputs, int(w["steps"]), float(w["time"])
