"""The FMI 2.0 calls as the FMU's Python side answers them: statuses, the phases of the
co-simulation state machine, and `fmi_call`, which wraps every method of
`maglev_fmi.Instance` that the binary (fmus/native) calls.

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
No Python exception leaves an `fmi_call`: an unexpected one is logged and answered
with fmi2Error.
"""
from __future__ import annotations

import functools
import traceback
from typing import TYPE_CHECKING, Any, Callable

import fmu_state

if TYPE_CHECKING:
    from maglev_fmi import Instance

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
CATEGORY = {OK: "logAll", WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
            ERROR: "logStatusError", FATAL: "logStatusFatal"}

INSTANTIATED, INITIALIZING, STEPPING, STEP_FAILED, TERMINATED, FAILED = (
    "instantiated", "initialization mode", "stepping", "a discarded step", "terminated",
    "the error state")
PHASES = (INSTANTIATED, INITIALIZING, STEPPING, STEP_FAILED, TERMINATED, FAILED)


class FmiError(fmu_state.FmiLayerError):
    """Answer the current FMI call with `status` and log the message; ``poison``: the
    instance is broken (failed initialization) and enters the error state."""

    def __init__(self, message: str, status: int = ERROR, poison: bool = False) -> None:
        super().__init__(message)
        self.status, self.poison = status, poison


FMI_NAMES = {"check_state": "fmi2DeSerializeFMUstate", "set_state": "fmi2SetFMUstate"}


def fmi_call(allowed: tuple[str, ...]) -> Callable:
    """Decorate an Instance method: state check, exceptions to statuses, logging."""
    def wrap(method: Callable) -> Callable:
        name = FMI_NAMES.get(method.__name__) or "fmi2" + "".join(
            p.capitalize() for p in method.__name__.split("_"))

        # a doStep changes no input: the table holds them after it
        outputs_only = method.__name__ == "do_step"
        keeps_model = method.__name__ in KEEPS_MODEL

        @functools.wraps(method)  # (its signature: fmi_shared.contract_problem reads it)
        def call(self: Instance, *args: Any) -> int:
            shared = self.shared
            if shared.layout.dirty:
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
        return call
    return wrap


#: the calls that change neither the model nor the phase: a native step offered before
#: them stays valid
KEEPS_MODEL = ("set_debug_logging", "get_real", "get_integer", "get_boolean", "get_string",
               "check_state")
LIVE = (INSTANTIATED, INITIALIZING, STEPPING, STEP_FAILED, TERMINATED)
ANY = PHASES
