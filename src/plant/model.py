"""The vehicle plant: state, inputs, outputs and the step of one communication interval.

State s (22): q (7, eq. 1), q' (7), coil MMFs Theta_lev (4, A), drive MMFs
Theta_prop (4, A). Its right-hand side splits into a linear part (mechanics of
eq. 2 with the linear magnet model eq. 5, eddy-current and iron-loss damping,
torsion, lateral guidance, coils eq. 10, drive current loops) and a nonlinear
generalized force: thrust and cogging of eq. 11, the deviation of the chosen
magnet law from eq. 5, and the contacts. `step` integrates the linear part
exactly and the nonlinear force by Gauss quadrature (`integrator`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import limits, losses, store
from .compiled import kernel
from .drives import PEAK_COS, PEAK_SIN, DriveModel, drive_thrust, sector
from .errors import PlantError
from .integrator import GAUSS_WEIGHTS, ExponentialQuadrature, corrected, node_states
from .interface import INITIAL_CONDITIONS, REAL_OUTPUTS
from .limits import contact_forces
from .magnets import MagnetModel, magnet_beyond_linear
from .mechanics import Kinematics, Payload, gravity_force, linear_matrices, mass_matrix
from .parameters import PlantParameters
from .losses import loss_constants, loss_powers
from .sensors import GapSensors, counted_position, joint_error_at, last_edge_age
from .transforms import LEVITATION_DOFS, N_DOF

N_STATE = 22
Q, V, TH_LEV, TH_PROP = slice(0, 7), slice(7, 14), slice(14, 18), slice(18, 22)
N_INPUT = 9  # u_lev (4), u_prop (4), 1 (constant forces)

MAX_SUBSTEP = 1e-3  # s: keeps e^{-t/T} of the 1 ms coils smooth for the quadrature
MAX_TRAVEL = 0.0025  # m per substep: a quarter sector; the six-step thrust kinks at every
#  sector edge (1 cm), which the Gauss quadrature of a substep resolves only when short
CONTACT_MARGIN = 2e-4  # m: closer than this to rail or skid, contacts are integrated
CONTACT_OMEGA_STEP = 0.5  # omega_contact * substep: stability of the explicit quadrature
#: at most this many substeps per communication step: a step that would need more (a
#: huge step size, an unphysical speed) is refused instead of running unbounded. At
#: h = 1 ms the model needs 1 substep, 4 at 10 m/s, 3 in contact, 40 at 100 m/s.
MAX_SUBSTEPS = 1000

REAL_OUTPUT_NAMES = tuple(v.name for v in REAL_OUTPUTS)
N_REAL_OUTPUTS = len(REAL_OUTPUT_NAMES)
REAL_OUTPUT_INDEX = {name: i for i, name in enumerate(REAL_OUTPUT_NAMES)}


def _corners(stem: str) -> list[str]:
    return [f"{stem}[{k}]" for k in range(1, 5)]


#: what `output_vector` writes, quantity by quantity, by the interface table's names
OUTPUT_BLOCKS = {
    "readings": _corners("d_meas"), "currents": _corners("i_meas"),
    "count": ["x_meas", "x_edge_age"], "gaps": _corners("d"),
    "q": ["x", "y", "z", "alpha", "beta", "gamma", "delta"],
    "q'": ["v_x", "v_y", "v_z", "v_alpha", "v_beta", "v_gamma", "v_delta"],
    "magnet forces": _corners("F_mag"),
    "drives and powers": ["F_prop", "F_prop_avg", "F_drag", "P_cu_lev", "P_electronics",
                          "P_lev", "P_fe_lev", "P_cu_prop", "P_fe_prop", "P_periphery",
                          "P_total"],
}


def _block_start(names: list[str]) -> int:
    """Where a block's names begin in the table's Real outputs (consecutive there)."""
    start = REAL_OUTPUT_INDEX[names[0]]
    if [REAL_OUTPUT_INDEX[n] for n in names] != list(range(start, start + len(names))):
        raise RuntimeError(f"the interface table does not hold {names} consecutively")
    return start


if sorted(n for names in OUTPUT_BLOCKS.values() for n in names) != sorted(REAL_OUTPUT_NAMES):
    raise RuntimeError("output_vector's blocks do not cover the table's Real outputs once each")
READINGS, CURRENTS, COUNT, GAPS, Q_OUT, V_OUT, MAGNET_FORCES, DRIVES_AND_POWERS = (
    _block_start(names) for names in OUTPUT_BLOCKS.values())


class InputError(PlantError):
    """A plant input or step size is not finite or out of range."""


class StepRefused(PlantError):
    """A step the model cannot take within its work budget; the plant is unchanged."""


@kernel
def commands_valid(u_lev: np.ndarray, u_prop: np.ndarray, comm: np.ndarray) -> bool:
    """Four finite commands of each kind and four commutation states 0..5?"""
    return (u_lev.shape[0] == 4 and u_prop.shape[0] == 4 and comm.shape[0] == 4
            and np.isfinite(u_lev).all() and np.isfinite(u_prop).all()
            and comm.min() >= 0 and comm.max() <= 5)


@kernel
def held_inputs(u_lev: np.ndarray, u_prop: np.ndarray, lev_limit: float, prop_limit: float
                ) -> np.ndarray:
    """(u_lev, u_prop, 1) as the converters apply them: each command saturates at its
    converter's command limit."""
    return np.concatenate((np.minimum(np.maximum(u_lev, -lev_limit), lev_limit),
                           np.minimum(np.maximum(u_prop, -prop_limit), prop_limit),
                           np.ones(1)))


@dataclass
class PlantInputs:
    """Inputs of one communication step (names as in the interface table)."""

    u_lev: np.ndarray = field(default_factory=lambda: np.zeros(4))  # V
    u_prop: np.ndarray = field(default_factory=lambda: np.zeros(4))  # V
    comm: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=np.int64))  # 0..5
    payload_mass: float = 0.0  # kg
    payload_x: float = 0.0  # m
    payload_y: float = 0.0  # m

    def check(self) -> None:
        """Raise `InputError` naming the first bad input (fast when all is well)."""
        if not (self.kernel_typed() and commands_valid(self.u_lev, self.u_prop, self.comm)
                and math.isfinite(self.payload_mass + self.payload_x + self.payload_y)):
            self._check_each()

    def kernel_typed(self) -> bool:
        """Are the commands vectors of the types the kernels take (float64, int64)?"""
        u_lev, u_prop, comm = self.u_lev, self.u_prop, self.comm
        return (type(u_lev) is np.ndarray and type(u_prop) is np.ndarray
                and type(comm) is np.ndarray and u_lev.dtype == u_prop.dtype == np.float64
                and comm.dtype == np.int64 and u_lev.ndim == u_prop.ndim == comm.ndim == 1)

    def _check_each(self) -> None:
        """Check input by input, naming the first bad one (any sequences of numbers;
        whole-valued float commutation states pass)."""
        for name in ("u_lev", "u_prop"):
            values = np.asarray(getattr(self, name), dtype=float)
            if values.shape != (4,):
                raise InputError(f"{name} must have 4 entries, got shape {values.shape}")
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise InputError(f"{name}[{bad[0] + 1}] must be finite, got {values[bad[0]]!r}")
        comm = np.asarray(self.comm)
        if comm.shape != (4,):
            raise InputError(f"comm must have 4 entries, got shape {comm.shape}")
        for i, c in enumerate(comm, start=1):
            if not float(c).is_integer() or not 0 <= c <= 5:
                raise InputError(f"comm[{i}] must be an integer 0..5, got {c!r}")
        for name in ("payload_mass", "payload_x", "payload_y"):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f"{name} must be finite, got {getattr(self, name)!r}")

    @property
    def payload(self) -> Payload:
        return Payload(self.payload_mass, self.payload_x, self.payload_y)


class PlantOutputs:
    """Outputs after a step: Real outputs in `REAL_OUTPUT_NAMES` order, sectors, contact."""

    __slots__ = ("real", "sector", "contact")

    def __init__(self, real: np.ndarray, sector_: np.ndarray, contact: bool) -> None:
        self.real, self.sector, self.contact = real, sector_, contact

    def __getitem__(self, name: str) -> float:
        return float(self.real[REAL_OUTPUT_INDEX[name]])

    def as_dict(self) -> dict[str, float | int | bool]:
        out: dict[str, float | int | bool] = dict(zip(REAL_OUTPUT_NAMES, self.real.tolist()))
        out.update({f"sector[{i}]": int(s) for i, s in enumerate(self.sector, start=1)})
        out["contact"] = bool(self.contact)
        return out


#: the numbers the kernels need: one record (a structured array of one element, which
#: compiled code takes without unpacking fields); fields: name, shape
LAW_FIELDS = (
    ("to_forces", (7, 8)),  # q -> drive x displacements, gap deviations
    ("to_local", (7, 12)),  # ... and the magnets' x displacements (sensors)
    ("gap_t", (7, 4)),  # q' -> gap rates
    ("from_local", (8, 7)),  # local forces -> generalized forces
    ("wavenumber", ()), ("drive_offsets", (4,)), ("k_peak", ()),  # drives, eq. 11
    ("drive_scales", (4,)), ("cog1", ()), ("cog2", ()),
    ("nonlinear", ()), ("f0", ()), ("k_theta", ()), ("k_d", ()), ("d0", ()),  # magnets
    ("k_rel", ()), ("pm_mmf", ()), ("d_pm", ()),
    ("contact_stiffness", ()), ("skid_gap", ()),  # rail and skids (limits)
    ("coil_turns", ()), ("drive_turns", ()),
    ("lev_limit", ()), ("prop_limit", ()),  # the converters' command limits, V
    ("track_offset", (4,)), ("joint_offset", ()), ("joint_pitch", ()),  # gap sensors
    ("joint_amplitude", ()), ("joint_width", ()), ("resolution", ()),
    ("drag_coefficient", ()),  # iron-loss drag per speed, N s/m
    ("losses", (7,)),  # losses.loss_constants
)
LAW_DTYPE = np.dtype([(name, np.float64, shape) for name, shape in LAW_FIELDS])


#: everything a step changes, as one record (`Plant.record`): the plant's steps, the
#: FMU's compiled step and the FMU state work on it; fields: name, dtype, shape (the
#: Booleans last, so that every array field is aligned for the kernels)
STATE_FIELDS = (
    ("state", np.float64, (N_STATE,)), ("time", np.float64, ()),  # s
    ("comm", np.int64, (4,)),  # the commutation inputs of the last step
    ("payload", np.float64, (3,)),  # mass, x, y of the last step
    ("noise", np.int64, (11,)),  # GapSensors.noise_state, written by `Plant.snapshot`
    ("thrust_average", np.float64, ()), ("edge_age", np.float64, ()),
    ("outputs", np.float64, (N_REAL_OUTPUTS,)), ("sectors", np.int64, (4,)),
    ("end_force", np.float64, (7,)),  # the local forces at the state, for the next step ...
    ("gap_range", np.float64, (3,)),  # the lowest and highest gap and the fastest gap rate
    ("contact", np.bool_, ()),
    ("end_current", np.bool_, ()),  # ... if end_force is that of this state
)
STATE_DTYPE = np.dtype([(name, dtype, shape) for name, dtype, shape in STATE_FIELDS])

@kernel
def local_forces_of(states: np.ndarray, law: Any, cos_c: np.ndarray, sin_c: np.ndarray,
                    contacts: bool, contact_damping: float) -> np.ndarray:
    """Nonlinear local forces (r, 8) for states (r, 22), N.

    Columns 0-3: thrust and cogging of the drives along x (eq. 11); columns 4-7:
    the magnets' pull beyond the linear part's eq. 5 (the reluctance law's
    deviation, or the clipping of eq. 5 at zero force), less the contact forces.
    """
    local = np.ascontiguousarray(states[:, :7]) @ law["to_forces"]
    forces = np.empty_like(local)
    angle = law["wavenumber"] * local[:, :4] + law["drive_offsets"]
    forces[:, :4] = drive_thrust(angle, np.ascontiguousarray(states[:, 18:22]), cos_c, sin_c,
                                 law["k_peak"], law["drive_scales"], law["cog1"], law["cog2"])
    deviation = np.ascontiguousarray(local[:, 4:])
    beyond = magnet_beyond_linear(np.ascontiguousarray(states[:, 14:18]), deviation,
                                  law["nonlinear"] != 0.0, law["f0"], law["k_theta"],
                                  law["k_d"], law["d0"], law["k_rel"], law["pm_mmf"],
                                  law["d_pm"])[0]
    if contacts:
        rate = np.ascontiguousarray(states[:, 7:14]) @ law["gap_t"]
        beyond = beyond - contact_forces(law["d0"] + deviation, rate, law["contact_stiffness"],
                                         contact_damping, law["skid_gap"])
    forces[:, 4:] = beyond
    return forces


@kernel
def integrate(state: np.ndarray, u: np.ndarray, start_force: np.ndarray, reuse: bool,
              predictor: np.ndarray, corrector: np.ndarray, n_sub: int, laws: np.ndarray,
              cos_c: np.ndarray, sin_c: np.ndarray, contacts: bool, contact_damping: float
              ) -> tuple[np.ndarray, float]:
    """``n_sub`` substeps of the exponential quadrature (`integrator`) with the
    nonlinear forces of `local_forces_of`; the state after them and the thrust averaged
    over them (Gauss quadrature of the node thrusts). ``start_force`` is the generalized
    force at ``state``, used when ``reuse``."""
    law = laws[0]
    s = state
    impulse = 0.0
    for k in range(n_sub):
        if k == 0 and reuse:
            n0 = start_force
        else:
            n0 = (local_forces_of(s.reshape(1, s.shape[0]), law, cos_c, sin_c, contacts,
                                  contact_damping) @ law["from_local"])[0]
        local = local_forces_of(node_states(predictor, s, u, n0), law, cos_c, sin_c,
                                contacts, contact_damping)
        impulse += np.dot(GAUSS_WEIGHTS, local[:, :4].sum(axis=1))
        s = corrected(corrector, s, u, local @ law["from_local"])
    return s, impulse / n_sub


@kernel
def output_vector(state: np.ndarray, laws: np.ndarray, cos_c: np.ndarray, sin_c: np.ndarray,
                  noise: np.ndarray, thrust_average: float, edge_age: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The Real outputs (in REAL_OUTPUT_NAMES order) at ``state``, the gap readings
    before ``noise``, the light-barrier sectors, the generalized nonlinear force there
    without contacts (the next step's predictor starts from it) and (lowest raw gap,
    highest raw gap, fastest gap rate)."""
    law = laws[0]
    q, v = state[:7], state[7:14]
    local = q @ law["to_local"]
    raw_gap = law["d0"] + local[4:8]
    gap = np.minimum(np.maximum(raw_gap, 0.0), law["skid_gap"])
    theta, theta_prop = state[14:18], state[18:22]
    angle = law["wavenumber"] * local[:4] + law["drive_offsets"]
    thrust = drive_thrust(angle, theta_prop, cos_c, sin_c, law["k_peak"], law["drive_scales"],
                          law["cog1"], law["cog2"])
    beyond, linear = magnet_beyond_linear(theta, local[4:8], law["nonlinear"] != 0.0, law["f0"],
                                          law["k_theta"], law["k_d"], law["d0"], law["k_rel"],
                                          law["pm_mmf"], law["d_pm"])
    end_force = np.concatenate((thrust, beyond)) @ law["from_local"]
    coil_current = theta / law["coil_turns"]
    c = law["losses"]
    loss = loss_powers(coil_current, theta_prop / law["drive_turns"], v[0], c[0], c[1], c[2],
                       c[3], c[4], c[5], c[6])
    reading = gap + joint_error_at(law["track_offset"] + local[8:], law["joint_offset"],
                                   law["joint_pitch"], law["joint_amplitude"], law["joint_width"])
    real = np.empty(N_REAL_OUTPUTS)  # by the table's positions (OUTPUT_BLOCKS)
    real[READINGS:READINGS + 4] = np.maximum(reading + noise, 0.0)
    real[CURRENTS:CURRENTS + 4] = coil_current
    real[COUNT] = counted_position(local[0], law["resolution"])
    real[COUNT + 1] = edge_age
    real[GAPS:GAPS + 4] = gap
    real[Q_OUT:Q_OUT + 7] = q
    real[V_OUT:V_OUT + 7] = v
    real[MAGNET_FORCES:MAGNET_FORCES + 4] = linear + beyond
    real[DRIVES_AND_POWERS:DRIVES_AND_POWERS + 11] = np.array([
        thrust.sum(), thrust_average, law["drag_coefficient"] * v[0], loss[0], loss[1],
        loss[0] + loss[1], loss[2], loss[3], loss[4], loss[5], loss.sum()])
    extremes = np.array([raw_gap.min(), raw_gap.max(), np.abs(v @ law["gap_t"]).max()])
    return real, reading, sector(angle), end_force, extremes


#: `advance`'s status: the step was taken; a command is not finite or a commutation state
#: not 0..5; the state or the outputs would not be finite (nothing taken in the last two)
TAKEN, BAD_INPUT, NOT_FINITE = 0, 1, 2


@kernel
def advance(records: np.ndarray, u_lev: np.ndarray, u_prop: np.ndarray, comm: np.ndarray,
            noise: np.ndarray, predictor: np.ndarray, corrector: np.ndarray, n_sub: int,
            laws: np.ndarray, contacts: bool, contact_damping: float, dt: float) -> int:
    """One communication step of ``dt`` s on the plant's state record ``records[0]``
    (`STATE_DTYPE`) in one call: `commands_valid`, the converters' `held_inputs`,
    `integrate`, the count's `sensors.last_edge_age` along drive 1 and `output_vector` at
    the end (gap readings with ``noise``), then all of it written into the record (the
    payload aside: the caller's). The force the record holds at its state (for its
    commutation) is reused where it is current and the step is away from contacts.
    Returns `TAKEN`, `BAD_INPUT` or `NOT_FINITE` (the record unchanged in the last two)."""
    if not commands_valid(u_lev, u_prop, comm):
        return BAD_INPUT
    r, law = records[0], laws[0]
    # (the record's arrays as plain arrays, [:]: the kernels take no numba nested array)
    state, last_comm, end_force = r["state"][:], r["comm"][:], r["end_force"][:]
    reuse = bool(not contacts and r["end_current"] and (comm == last_comm).all())
    u = held_inputs(u_lev, u_prop, law["lev_limit"], law["prop_limit"])
    cos_c, sin_c = PEAK_COS[comm], PEAK_SIN[comm]
    s, thrust_average = integrate(state, u, end_force, reuse, predictor, corrector, n_sub,
                                  laws, cos_c, sin_c, contacts, contact_damping)
    if not np.isfinite(s.sum()):  # a NaN or inf anywhere
        return NOT_FINITE
    drive_x = np.ascontiguousarray(law["to_local"][:, 0])  # the count follows drive 1
    age = last_edge_age(np.dot(state[:7], drive_x), np.dot(state[7:14], drive_x),
                        np.dot(s[:7], drive_x), np.dot(s[7:14], drive_x), dt, law["resolution"],
                        r["edge_age"])
    outputs, _, sectors_at, force_at, extremes = output_vector(s, laws, cos_c, sin_c, noise,
                                                               thrust_average, age)
    if not np.isfinite(outputs).all():
        return NOT_FINITE
    state[:], last_comm[:], end_force[:] = s, comm, force_at
    r["outputs"][:], r["sectors"][:], r["gap_range"][:] = outputs, sectors_at, extremes
    r["contact"] = extremes[0] <= 0.0 or extremes[1] >= law["skid_gap"]
    r["end_current"] = True
    r["edge_age"], r["thrust_average"] = age, thrust_average
    r["time"] = r["time"] + dt
    return TAKEN


def substeps_needed(dt: float, speed: float, contact_omega: float) -> float:
    """How many substeps a step of ``dt`` s needs (before rounding up): the coil time
    constant, 1 cm of travel at ``speed`` (m/s), the contact stiffness (``contact_omega``,
    rad/s, 0 away from contacts). Plain Python here (a cached kernel costs its loading in
    every process); the FMU's native step compiles it into itself."""
    return max(1.0, dt / MAX_SUBSTEP - 1e-9, speed * dt / MAX_TRAVEL - 1e-9,
               dt * contact_omega / CONTACT_OMEGA_STEP)


def near_limits(low: float, high: float, rate: float, dt: float, corner_acceleration: float,
                skid_gap: float) -> bool:
    """Could a corner reach the rail or a skid within ``dt`` (with margin), from the raw
    gap range (``low``, ``high``, m) and the fastest gap rate (m/s) at its present rate
    plus the largest acceleration the saturated magnets can give (m/s^2)? (Plain Python,
    like `substeps_needed`.)"""
    reach = rate * dt + 0.5 * corner_acceleration * dt * dt + CONTACT_MARGIN
    return low - reach < 0.0 or high + reach > skid_gap


class LinearPart:
    """A, B, E of s' = A s + B (u_lev, u_prop, 1) + E n(s) for one payload."""

    def __init__(self, p: PlantParameters, kin: Kinematics, payload: Payload) -> None:
        m = mass_matrix(p, payload)
        m_inv = np.linalg.inv(m)
        damping, stiffness = linear_matrices(p, kin)
        stiffness = stiffness + p.k_d * kin.gap.T @ kin.gap  # eq. 5: k_d dd, negative stiffness
        f_const = gravity_force(p, payload) - kin.gap.T @ np.full(4, p.magnet_force_nominal)
        a = np.zeros((N_STATE, N_STATE))
        a[Q, V] = np.eye(N_DOF)
        a[V, Q] = -m_inv @ stiffness
        a[V, V] = -m_inv @ damping
        a[V, TH_LEV] = -p.k_theta * m_inv @ kin.gap.T  # eq. 5: k_theta dTheta pulls up
        a[TH_LEV, TH_LEV] = -np.eye(4) / p.coil_time_constant  # eq. 10
        a[TH_PROP, TH_PROP] = -np.eye(4) / p.drive_time_constant
        b = np.zeros((N_STATE, N_INPUT))
        b[TH_LEV, 0:4] = np.eye(4) * p.coil_turns * p.converter_gain / p.coil_time_constant
        b[TH_PROP, 4:8] = (np.eye(4) * p.drive_turns * p.drive_converter_gain
                           / p.drive_time_constant)
        b[V, 8] = m_inv @ f_const
        e = np.zeros((N_STATE, N_DOF))
        e[V] = m_inv
        self.mass, self.a, self.b, self.e = m, a, b, e
        # contact: stiffest corner mode and the damping that gives the set ratio on it
        corner_compliance = np.linalg.eigvalsh(kin.gap @ m_inv @ kin.gap.T).max()
        self.contact_omega = math.sqrt(p.contact_stiffness * corner_compliance)
        self.contact_damping = limits.contact_damping(p, 1.0 / corner_compliance)
        # the largest corner acceleration the saturated magnets and gravity can cause
        strongest = MagnetModel(p).force(np.array(p.coil_turns * p.converter_gain
                                                  * p.converter_command_limit), np.array(0.0))
        self.corner_acceleration = corner_compliance * (
            4.0 * float(strongest) + m[2, 2] * p.gravity)
        self._steps: dict[float, ExponentialQuadrature] = {}

    def stepper(self, h: float) -> ExponentialQuadrature:
        if h not in self._steps:
            if len(self._steps) > 16:
                self._steps.clear()
            self._steps[h] = ExponentialQuadrature(self.a, self.b, self.e, h)
        return self._steps[h]


class Plant:
    """The conveyor vehicle: reset, step by communication intervals, or evaluate the rhs.

    Parameters
    ----------
    params : PlantParameters, optional
        Physical data; defaults to the documented estimates.
    """

    def __init__(self, params: PlantParameters | None = None) -> None:
        self.params = params if params is not None else PlantParameters()
        p = self.params
        self.kin = Kinematics.of(p)
        self.magnets = MagnetModel(p)
        self.drives = DriveModel(p)
        self.sensors = GapSensors(p)
        self._gap_t = np.ascontiguousarray(self.kin.gap.T)
        # local coordinates: drive x (4) and gap deviations (4), where the nonlinear forces
        # act (magnets pull up), then the magnets' x (4) for the gap sensors
        self._to_local = np.ascontiguousarray(
            np.vstack([self.kin.drive_x, self.kin.gap, self.kin.magnet_x]).T)
        self._to_forces = np.ascontiguousarray(self._to_local[:, :8])
        self._from_local = np.vstack([self.kin.drive_x, -self.kin.gap])
        d, m = self.drives, self.magnets
        self.laws = np.zeros(1, LAW_DTYPE)
        for name, value in dict(
                to_forces=self._to_forces, to_local=self._to_local, gap_t=self._gap_t,
                from_local=self._from_local, wavenumber=d.wavenumber, drive_offsets=d.offsets,
                k_peak=d.k_peak, drive_scales=d.scales, cog1=d.cog1, cog2=d.cog2,
                nonlinear=m.nonlinear, f0=m.f0, k_theta=m.k_theta, k_d=m.k_d, d0=m.d0,
                k_rel=m.k_rel, pm_mmf=m.pm_mmf, d_pm=m.d_pm,
                contact_stiffness=p.contact_stiffness, skid_gap=p.skid_gap,
                coil_turns=p.coil_turns, drive_turns=p.drive_turns,
                lev_limit=p.converter_command_limit, prop_limit=p.drive_command_limit,
                track_offset=self.sensors.track_offset, joint_offset=p.rail_joint_offset,
                joint_pitch=p.rail_joint_pitch, joint_amplitude=p.joint_error_amplitude,
                joint_width=p.joint_error_width, resolution=p.position_resolution,
                drag_coefficient=losses.iron_drag(p, 1.0), losses=loss_constants(p)).items():
            self.laws[0][name] = value
        self._linear: dict[Payload, LinearPart] = {}
        #: the state record, for the plant's life (`reset`), as one element for the kernels
        self.records = np.zeros(1, STATE_DTYPE)
        self.record = self.records.reshape(())
        self.reset()

    @property
    def state(self) -> np.ndarray:
        """The state s (22, a view into `record`)."""
        return self.record["state"]

    @property
    def time(self) -> float:
        """The time stepped since `reset`, s."""
        return float(self.record["time"])

    @property
    def payload(self) -> Payload:
        """The payload of the last step."""
        return Payload(*self.record["payload"].tolist())

    @property
    def outputs(self) -> PlantOutputs:
        """The outputs after the last step (copies)."""
        r = self.record
        return PlantOutputs(r["outputs"].copy(), r["sectors"].copy(), bool(r["contact"]))

    # ----- model -----
    def linear_part(self, payload: Payload) -> LinearPart:
        """Linear matrices for a payload (cached: a payload change rebuilds them once)."""
        if payload not in self._linear:
            payload.check(self.params)
            if len(self._linear) > 8:
                self._linear.clear()
            self._linear[payload] = LinearPart(self.params, self.kin, payload)
        return self._linear[payload]

    def local_forces(self, states: np.ndarray, commutation: tuple[np.ndarray, np.ndarray],
                     contacts: bool, contact_damping: float) -> np.ndarray:
        """Nonlinear local forces (r, 8) for states (r, 22), N (`local_forces_of`)."""
        return local_forces_of(np.asarray(states, dtype=float), self.laws[0], commutation[0],
                               commutation[1], contacts, contact_damping)

    def nonlinear_force(self, states: np.ndarray, commutation: tuple[np.ndarray, np.ndarray],
                        contacts: bool, contact_damping: float) -> np.ndarray:
        """Generalized nonlinear forces (r, 7), N and N m (through the point Jacobians)."""
        return self.local_forces(states, commutation, contacts, contact_damping) @ self._from_local

    def rhs(self, t: float, state: np.ndarray, inputs: PlantInputs) -> np.ndarray:
        """Pure right-hand side s' = f(t, s, inputs) for a reference integrator."""
        inputs.check()
        lin = self.linear_part(inputs.payload)
        s = np.asarray(state, dtype=float)
        commutation = self.drives.commutation(inputs.comm)
        n = self.nonlinear_force(s[None, :], commutation, True, lin.contact_damping)
        return lin.a @ s + lin.b @ self._input_vector(inputs) + lin.e @ n[0]

    def _input_vector(self, inputs: PlantInputs) -> np.ndarray:
        """(u_lev, u_prop, 1) as the converters apply them: each command saturates at
        its converter's command limit (a +-10 V range gives the 10 A current limit)."""
        p = self.params
        return held_inputs(np.asarray(inputs.u_lev, dtype=float),
                           np.asarray(inputs.u_prop, dtype=float), p.converter_command_limit,
                           p.drive_command_limit)

    # ----- simulation -----
    def _skids_rest(self, s: np.ndarray, inputs: PlantInputs) -> np.ndarray:
        """The levitation DOFs (z, alpha, beta, delta) of the static rest on the skids
        from state ``s``, with zero coil current."""
        lev = list(LEVITATION_DOFS)

        def lev_accel(q_lev: np.ndarray) -> np.ndarray:
            trial = s.copy()
            trial[lev] = q_lev
            return self.rhs(0.0, trial, inputs)[V][lev] * 1e-3

        from scipy.optimize import fsolve  # 0.3-0.6 s of imports: where no rest is kept

        guess = np.zeros(4)
        guess[0] = self.params.skid_gap - self.params.nominal_gap
        q_lev, _, ok, msg = fsolve(lev_accel, guess, full_output=True, xtol=1e-13)
        if ok != 1:
            raise InputError(f"no static rest on the skids: {msg}")
        return q_lev

    def reset(self, initial: str = "levitating", x: float = 0.0, speed: float = 0.0,
              payload: Payload = Payload()) -> PlantOutputs:
        """Start levitating at the operating point (static coil MMFs) or resting on the skids.

        Levitating: all gaps at the nominal gap, coil MMFs that balance gravity,
        cogging and drag at (x, speed) in z, alpha, beta and delta (zero for a
        centred mass). Skids: static rest on the four skids with zero coil current.
        """
        if initial not in INITIAL_CONDITIONS:
            raise InputError(f"initial condition must be one of {INITIAL_CONDITIONS}, "
                             f"got {initial!r}")
        for name, value in (("initial x", x), ("initial speed", speed)):
            if not math.isfinite(value):
                raise InputError(f"{name} must be finite, got {value!r}")
        lin = self.linear_part(payload)
        #: the payload inputs of the last step and their linear part
        self._last_payload: tuple[tuple, LinearPart] | None = None
        #: the last step's (dt, substeps, stepper), or None
        self.last_stepper: tuple[float, int, ExponentialQuadrature] | None = None
        self.sensors.reset()
        s = np.zeros(N_STATE)
        s[0], s[7] = x, speed
        inputs = PlantInputs(payload_mass=payload.mass, payload_x=payload.x,
                             payload_y=payload.y)
        lev = list(LEVITATION_DOFS)
        if initial == "levitating":
            # generalized force of all but the magnets, which pull up: f - J_gap^T F = 0
            d_nominal = np.full(4, self.params.nominal_gap)
            f_total = lin.mass @ self.rhs(0.0, s, inputs)[V]
            f_other = f_total + self.kin.gap.T @ self.magnets.force(np.zeros(4), d_nominal)
            f_magnets = np.linalg.solve(self.kin.gap[:, lev].T, f_other[lev])
            s[TH_LEV] = self.magnets.mmf_for_force(f_magnets, d_nominal)
        else:
            key = repr(("skids rest", self.params, payload, float(x), float(speed))).encode()
            rest = store.get(key, {"q_lev": (4,)},
                             lambda: {"q_lev": self._skids_rest(s, inputs)})
            s[lev] = rest["q_lev"]
        r = self.record
        r[()] = np.zeros((), STATE_DTYPE)
        r["state"], r["payload"] = s, (payload.mass, payload.x, payload.y)
        cos_c, sin_c = self.drives.commutation(r["comm"])
        r["thrust_average"] = float(self.local_forces(s[None, :], (cos_c, sin_c), False,
                                                      0.0)[0, :4].sum())
        real, _, sectors, end_force, extremes = output_vector(
            r["state"], self.laws, cos_c, sin_c, self.sensors.noise(),
            float(r["thrust_average"]), 0.0)
        r["outputs"], r["sectors"], r["end_force"], r["gap_range"] = (real, sectors, end_force,
                                                                      extremes)
        r["contact"] = extremes[0] <= 0.0 or extremes[1] >= self.params.skid_gap
        r["end_current"] = True
        return self.outputs

    def step(self, inputs: PlantInputs, dt: float) -> PlantOutputs:
        """Advance one communication step of ``dt`` seconds with inputs held; return outputs.

        Raises `InputError` for bad inputs and `StepRefused` for a step beyond the work
        budget or with a non-finite result; the plant is then unchanged.
        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0.0):
            raise InputError(f"step size must be a finite positive number of seconds, got {dt!r}")
        key = (inputs.payload_mass, inputs.payload_x, inputs.payload_y)
        last = self._last_payload
        if last is None or key != last[0] or not inputs.kernel_typed():
            inputs.check()  # other sequences, or a new payload (the kernel checks commands)
        if last is None or key != last[0]:
            last = self._last_payload = (key, self.linear_part(Payload(*key)))
        lin = last[1]
        comm = np.asarray(inputs.comm, dtype=np.int64)
        contacts = self._near_limits(dt, lin)
        n_sub = self._substeps(dt, abs(float(self.state[7])),
                               lin.contact_omega if contacts else 0.0)
        stepper = lin.stepper(dt / n_sub)
        status = advance(self.records, np.asarray(inputs.u_lev, dtype=float),
                         np.asarray(inputs.u_prop, dtype=float), comm, self.sensors.upcoming(),
                         stepper.predictor, stepper.corrector, n_sub, self.laws, contacts,
                         lin.contact_damping, dt)
        if status == BAD_INPUT:
            inputs.check()  # raises, naming the input
            raise InputError("a command is not finite or a commutation state is not 0..5")
        if status == NOT_FINITE:
            raise StepRefused(f"the state or the outputs would not be finite after the step at "
                              f"t={self.time} s")
        self.sensors.consume()
        self.record["payload"] = key
        self.last_stepper = (dt, n_sub, stepper)
        return self.outputs

    @staticmethod
    def _substeps(dt: float, speed: float, contact_omega: float) -> int:
        """Substeps for a step (`substeps_needed`), refused beyond the budget."""
        needed = substeps_needed(dt, speed, contact_omega)
        if not needed <= MAX_SUBSTEPS:
            raise StepRefused(
                f"a step of {dt:g} s at {speed:g} m/s needs {needed:.3g} substeps, more than "
                f"the budget of {MAX_SUBSTEPS}: use a smaller communication step")
        return math.ceil(needed)  # the largest of the three counts (ceil is monotonic)

    # ----- state as plain numbers (the FMU state) -----
    def snapshot(self) -> np.ndarray:
        """Everything a step changes, as a record of `STATE_DTYPE` (a copy of `record`):
        `restore` on a plant of the same parameters continues bitwise identically."""
        self.record["noise"] = self.sensors.noise_state()
        return self.record.copy()

    def restore(self, items: Any) -> None:
        """Take over a `snapshot` (or a mapping of its fields; already validated: shapes
        and finiteness)."""
        for name in STATE_DTYPE.names or ():
            self.record[name] = items[name]
        self._last_payload = None
        self.last_stepper = None
        self.sensors.set_noise_state(self.record["noise"])

    def _near_limits(self, dt: float, lin: LinearPart) -> bool:
        """`near_limits` from the gap range at the end of the last step."""
        low, high, rate = self.record["gap_range"].tolist()
        return near_limits(low, high, rate, dt, lin.corner_acceleration, self.params.skid_gap)
