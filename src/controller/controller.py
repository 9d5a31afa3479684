"""The sampled controller: input checks, levitation, propulsion, faults.

One `step` is one sample Ts: it takes the measurements and references of this
sample and returns the commands the plant is to hold until the next one.
Invalid input (NaN, infinite or physically absurd) never reaches the law: a bad
measurement sample is bridged by the estimators' prediction for up to
`fault_tolerance_samples`, then the vehicle is landed on its skids (latched until
lev_on is switched off and on); a bad reference keeps the last good one. The
`fault` flag and `fault_message` report it; no output is ever NaN.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import store
from .compiled import kernel
from .levitation import MODES, LevitationControl, levitation_sample
from .parameters import ControllerParameters
from .propulsion import N_FEED, NO_ADVANCE, PropulsionControl, propulsion_sample
from .record import RecordField, RecordPart

GAP_RANGE = (-1e-3, 20e-3)  # m: beyond this a gap reading is absurd (skids at 6 mm)
CURRENT_LIMIT = 100.0  # A: absurd coil current reading
POSITION_LIMIT = 1e5  # m: absurd incremental position
#: largest references: each corner moves at most 2 mm from the 3 mm gap
REFERENCE_LIMITS = {"z_ref": 2e-3, "alpha_ref": 2.5e-3, "beta_ref": 3.3e-3, "delta_ref": 5e-3}
Z_LIMIT, ALPHA_LIMIT, BETA_LIMIT, DELTA_LIMIT = REFERENCE_LIMITS.values()


@dataclass
class ControllerInputs:
    """Measurements and references of one sample (names as in the interface table)."""

    d_meas: np.ndarray = field(default_factory=lambda: np.full(4, 3e-3))  # m
    i_meas: np.ndarray = field(default_factory=lambda: np.zeros(4))  # A
    x_meas: float = 0.0  # m
    x_edge_age: float = 0.0  # s
    z_ref: float = 0.0  # m
    alpha_ref: float = 0.0  # rad
    beta_ref: float = 0.0  # rad
    delta_ref: float = 0.0  # rad
    x_ref: float = 0.0  # m
    lev_on: bool = True
    prop_on: bool = True
    zero_power: bool = False


@dataclass
class ControllerOutputs:
    """Commands and estimates of one sample."""

    u_lev: np.ndarray
    u_prop: np.ndarray
    comm: np.ndarray
    estimates: np.ndarray  # z, alpha, beta, delta
    x_est: float
    v_x_est: float
    x_target: float
    fault: bool
    fault_message: str

    def as_dict(self) -> dict[str, float | int | bool | str]:
        out: dict[str, float | int | bool | str] = {}
        for stem, values in (("u_lev", self.u_lev), ("u_prop", self.u_prop)):
            out.update({f"{stem}[{i}]": float(v) for i, v in enumerate(values, start=1)})
        out.update({f"comm[{i}]": int(v) for i, v in enumerate(self.comm, start=1)})
        out.update(zip(("z_est", "alpha_est", "beta_est", "delta_est"),
                       map(float, self.estimates)))
        out.update(x_est=self.x_est, v_x_est=self.v_x_est, x_target=self.x_target,
                   fault=self.fault, fault_message=self.fault_message)
        return out


@kernel
def measurements_plausible(d: np.ndarray, i: np.ndarray, low: float, high: float,
                           current_limit: float, x: float, position_limit: float,
                           edge_age: float) -> bool:
    """Every gap within [low, high], every current and the position within their limits,
    the edge age finite and not negative (NaN fails)?"""
    return bool(((low <= d) & (d <= high)).all() and (np.abs(i) <= current_limit).all()
                and abs(x) <= position_limit and 0.0 <= edge_age < math.inf)


def _levitation_problem(d: np.ndarray, i: np.ndarray) -> str:
    for k, value in enumerate(np.asarray(d, dtype=float).tolist(), start=1):
        if not GAP_RANGE[0] <= value <= GAP_RANGE[1]:  # also catches NaN
            return f"d_meas[{k}] = {value} m is not a valid gap"
    for k, value in enumerate(np.asarray(i, dtype=float).tolist(), start=1):
        if not abs(value) <= CURRENT_LIMIT:
            return f"i_meas[{k}] = {value} A is not a valid coil current"
    return ""


def _reference_problem(refs: tuple[float, float, float, float]) -> str:
    for (name, limit), value in zip(REFERENCE_LIMITS.items(), np.asarray(refs, dtype=float).tolist()):
        if not abs(value) <= limit:  # also catches NaN
            return f"{name} = {value} is outside +-{limit}; the last valid references are kept"
    return ""


def _propulsion_problem(x: float, edge_age: float) -> str:
    if not abs(x) <= POSITION_LIMIT:
        return f"x_meas = {x} m is not a valid position"
    if not 0.0 <= edge_age < math.inf:
        return f"x_edge_age = {edge_age} s is not a valid time since an edge"
    return ""


@kernel
def real_outputs(u_lev: np.ndarray, u_prop: np.ndarray, estimates: np.ndarray, x_est: float,
                 v_x_est: float, x_target: float, out: np.ndarray) -> None:
    """Write the Real outputs into ``out`` in the interface table's order (the FMU's
    output vector and `usual_sample`)."""
    out[0:4], out[4:8], out[8:12] = u_lev, u_prop, estimates
    out[12], out[13], out[14] = x_est, v_x_est, x_target


#: the Real outputs `real_outputs` writes: u_lev (4), u_prop (4), the estimates (4),
#: x_est, v_x_est, x_target
N_REAL_OUTPUTS = 15
#: what `usual_sample` answers: the sample taken, or why not (nothing changed then)
SAMPLED, NOT_RUNNING, IMPLAUSIBLE, NOT_FINITE = range(4)


@kernel
def usual_sample(records: np.ndarray, levitation_laws: np.ndarray, propulsion_laws: np.ndarray,
                 gaps: np.ndarray, currents: np.ndarray, x_meas: float, edge_age: float,
                 references: np.ndarray, x_ref: float, lev_on: bool, prop_on: bool,
                 zero_power: bool, outputs: np.ndarray) -> int:
    """`Controller.step`'s usual sample on its state record (``records``: `STATE_DTYPE`,
    one element) in one call, as the FMU's compiled step takes it: levitation running in
    the asked mode and the feed started, not landed, every measurement plausible and
    every reference in range; then `levitation_sample` and `propulsion_sample`. `SAMPLED`:
    the record holds the sample's state and ``outputs`` its Real outputs (`real_outputs`);
    else why not (`NOT_RUNNING`, `IMPLAUSIBLE`, `NOT_FINITE` commands), nothing changed."""
    r = records[0]
    gap_mode = not zero_power
    if not (lev_on and r["levitation.started"] and r["levitation.active"] and not r["landed"]
            and r["propulsion.started"] and gap_mode == (r["levitation.mode"] == 0)):
        return NOT_RUNNING
    if not (measurements_plausible(gaps, currents, GAP_RANGE[0], GAP_RANGE[1], CURRENT_LIMIT,
                                   x_meas, POSITION_LIMIT, edge_age)
            and abs(references[0]) <= Z_LIMIT and abs(references[1]) <= ALPHA_LIMIT
            and abs(references[2]) <= BETA_LIMIT and abs(references[3]) <= DELTA_LIMIT
            and math.isfinite(x_ref)):
        return IMPLAUSIBLE
    # (the record's arrays as plain arrays, [:]: the kernels take no numba nested array)
    x_hat, xi, u_prev, u_applied = np.empty((4, 4)), np.empty(4), np.empty(4), np.empty(4)
    reference, u_lev, u_prop, new = np.empty(4), np.empty(4), np.empty(4), np.empty(len(outputs))
    ramping = levitation_sample(
        levitation_laws, r["levitation.x_hat"][:], r["levitation.xi"][:],
        r["levitation.u_prev"][:], r["levitation.u_applied"][:], r["levitation.reference"][:],
        r["levitation.ramping"], gaps, currents, references, gap_mode, x_hat, xi, u_prev,
        u_applied, reference, u_lev)
    feed_x_hat, feed_cov = np.empty(N_FEED), np.empty((N_FEED, N_FEED))
    mass, thrust, integral, target, holding, ramp = propulsion_sample(
        propulsion_laws, r["propulsion.x_hat"][:], r["propulsion.cov"][:], r["propulsion.thrust"],
        r["propulsion.count"], r["propulsion.integral"], r["propulsion.target"],
        r["propulsion.holding"], x_meas, edge_age, x_hat[0, 3], x_ref, prop_on, feed_x_hat,
        feed_cov, u_prop, r["propulsion.ramp"])
    real_outputs(u_lev, u_prop, x_hat[:, 0], feed_x_hat[0], feed_x_hat[1], target, new)
    if not np.isfinite(new).all():
        return NOT_FINITE
    r["levitation.x_hat"][:], r["levitation.xi"][:] = x_hat, xi
    r["levitation.u_prev"][:], r["levitation.u_applied"][:] = u_prev, u_applied
    r["levitation.reference"][:], r["references"][:] = reference, references
    r["propulsion.x_hat"][:], r["propulsion.cov"][:] = feed_x_hat, feed_cov
    r["levitation.ramping"], r["propulsion.holding"] = ramping, holding
    r["x_ref"], r["propulsion.count"], r["propulsion.thrust"] = x_ref, x_meas, thrust
    r["propulsion.integral"], r["propulsion.target"], r["propulsion.ramp"] = integral, target, ramp
    r["propulsion.mass"], r["bad_samples"] = mass, 0
    outputs[:] = new
    return SAMPLED


class Controller(RecordPart):
    """The controller of paper IV: its gains come from `store` (designed with
    python-control once per parameter set).

    Parameters
    ----------
    params : ControllerParameters, optional
    """

    references = RecordField(np.float64, (4,))  # the last valid ones
    x_ref = RecordField(np.float64)
    bad_samples = RecordField(np.int64)  # in a row
    landed = RecordField(np.bool_)

    def __init__(self, params: ControllerParameters | None = None) -> None:
        self.params = params if params is not None else ControllerParameters()
        self.design = store.get(self.params)
        #: everything a sample changes (`STATE_DTYPE`), one element for the controller's
        #: life; ``record`` is its 0-d view, where the parts keep their state
        self.records = np.zeros(1, STATE_DTYPE)
        self.use_record(self.records.reshape(()))
        self.levitation = LevitationControl(self.params, self.design, self.record)
        self.propulsion = PropulsionControl(self.params, self.record)
        self.reset()

    def snapshot(self) -> np.ndarray:
        """Everything a sample changes: a copy of the record."""
        return self.record.copy()

    def undo_point(self) -> np.ndarray:
        """What `undo` needs to return to now."""
        return self.records.copy()

    def undo(self, point: np.ndarray) -> None:
        """Return to an `undo_point`."""
        self.records[:] = point

    def restore(self, items: Any) -> None:
        """Take over a `snapshot` (or a mapping of its fields; shapes and finiteness
        already validated). A mode that is no position in `MODES` raises ValueError
        before anything changes."""
        mode = items["levitation.mode"]
        if not 0 <= int(mode) < len(MODES):
            raise ValueError(f"levitation.mode must be a position in {MODES}, got {mode!r}")
        record = self.record.copy()
        for name in STATE_DTYPE.names or ():
            record[name] = items[name]
        self.record[()] = record

    def reset(self) -> None:
        self.levitation.reset()
        self.propulsion.reset()
        self.clear()

    def step(self, inputs: ControllerInputs) -> ControllerOutputs:
        """One sample: check inputs, estimate, control."""
        d, i = inputs.d_meas, inputs.i_meas
        x_meas, edge_age = float(inputs.x_meas), float(inputs.x_edge_age)
        arrays = (type(d) is np.ndarray and type(i) is np.ndarray
                  and d.dtype == i.dtype == np.float64 and d.shape == i.shape == (4,))
        if arrays:  # the usual sample first, in one compiled call
            out = np.empty(N_REAL_OUTPUTS)
            references = np.array((inputs.z_ref, inputs.alpha_ref, inputs.beta_ref,
                                   inputs.delta_ref), dtype=float)
            if usual_sample(self.records, self.levitation.laws, self.propulsion.laws, d, i,
                            x_meas, edge_age, references, float(inputs.x_ref), bool(inputs.lev_on),
                            bool(inputs.prop_on), bool(inputs.zero_power), out) == SAMPLED:
                return ControllerOutputs(out[0:4], out[4:8], NO_ADVANCE, out[8:12],
                                         float(out[12]), float(out[13]), float(out[14]),
                                         False, "")
        problems = []
        if arrays and measurements_plausible(d, i, GAP_RANGE[0], GAP_RANGE[1], CURRENT_LIMIT,
                                             x_meas, POSITION_LIMIT, edge_age):
            lev_problem = prop_problem = ""  # all plausible
        else:
            lev_problem = _levitation_problem(d, i)
            prop_problem = _propulsion_problem(x_meas, edge_age)
        refs = (inputs.z_ref, inputs.alpha_ref, inputs.beta_ref, inputs.delta_ref)
        if (abs(refs[0]) <= Z_LIMIT and abs(refs[1]) <= ALPHA_LIMIT
                and abs(refs[2]) <= BETA_LIMIT and abs(refs[3]) <= DELTA_LIMIT):
            self.references = np.array(refs, dtype=float)
        else:
            problems.append(_reference_problem(refs))
        if math.isfinite(inputs.x_ref):
            self.x_ref = float(inputs.x_ref)
        else:
            problems.append(f"x_ref = {float(inputs.x_ref)} is not finite; the last valid one is kept")

        lev = self.levitation
        gaps, currents = np.asarray(d, dtype=float), np.asarray(i, dtype=float)
        u_lev = (lev.running_sample(gaps, currents, self.references, bool(inputs.zero_power))
                 if not lev_problem and inputs.lev_on and not self.landed else None)
        if u_lev is not None:  # the usual sample, in one compiled call
            self.bad_samples = 0
        else:
            u_lev = self._levitation_sample(inputs, gaps, currents, lev_problem, problems)

        prop = self.propulsion
        prop_on = bool(inputs.prop_on) and not self.landed
        load = float(lev.x_hat[0, 3])
        u_prop = (None if prop_problem else
                  prop.running_sample(x_meas, edge_age, load, self.x_ref, prop_on))
        comm = NO_ADVANCE
        if u_prop is None:
            prop.estimate(None if prop_problem else x_meas, edge_age, load)
            if prop_problem:
                problems.append(prop_problem + "; drives off")
                u_prop, comm = np.zeros(4), np.zeros(4, dtype=np.int64)
            else:
                u_prop, comm = prop.step(self.x_ref, prop_on)
        return ControllerOutputs(u_lev, u_prop, comm, lev.estimates, float(prop.x_hat[0]),
                                 float(prop.x_hat[1]), prop.target, bool(problems),
                                 "; ".join(problems))

    def _levitation_sample(self, inputs: ControllerInputs, gaps: np.ndarray,
                           currents: np.ndarray, lev_problem: str, problems: list[str]
                           ) -> np.ndarray:
        """A levitation sample in steps: a bad measurement, lift-off, a mode switch,
        lev_on off, landing."""
        lev = self.levitation
        lev.estimate(None if lev_problem else lev.measure(gaps, currents))
        self.bad_samples = self.bad_samples + 1 if lev_problem else 0
        if not inputs.lev_on:
            self.landed = False
        if self.bad_samples > self.params.fault_tolerance_samples:
            self.landed = True
        if lev_problem:
            problems.insert(0, lev_problem + ("; landing on the skids" if self.landed else
                                              "; bridged by the estimator"))
        if self.landed:
            if not lev_problem:
                problems.append("landed after a persistent sensor fault; switch lev_on off "
                                "and on to lift off again")
            return lev.land()
        return lev.step(self.references, bool(inputs.lev_on), bool(inputs.zero_power))


#: everything a sample changes, as one record (`Controller.record`: the fields of the
#: controller and of its parts), the Booleans last so that the arrays stay aligned
STATE_DTYPE = np.dtype(sorted(
    Controller.record_fields() + LevitationControl.record_fields()
    + PropulsionControl.record_fields(), key=lambda field: field[1] is np.bool_))
