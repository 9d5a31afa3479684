"""The sampled levitation control law: eq. 17 in, DOF-wise PI-state, eq. 23 out.

Per sample Ts:

1. Measurement transform (eq. 17): q~ = J~_AB (d_meas - d0), Theta~ = J~_AB N i_meas.
2. Kalman filter per DOF (current-estimator form, gains from `design`): predict with
   the command the plant really got (saturated; one sample older on a Jacobi master),
   correct with (q, Theta). Rates come only from here; a disturbance-force state takes
   up the static loads, so the first sample starts the filter in balance.
3. References: after lev_on the internal references ramp from where the vehicle is
   (on its skids) to the user's references at `liftoff_rate`; afterwards they follow
   the user's references (a step stays a step).
4. PI-state law u_j = -K_x x_hat_j - K_i xi_j (- K_u u_prev), xi_j += Ts (r_j - q_j),
   or in zero-power mode xi_j += Ts (0 - Theta_j) (VI.B). Mode switches and the first
   sample are bumpless: xi is set so that the command continues.
5. Back-transform to the magnets (eq. 23), converter saturation; while a magnet
   saturates the integrators hold (conditional-integration anti-windup).
"""
from __future__ import annotations

import numpy as np

from .compiled import kernel
from .design import MEASURED, J_lev_AB, J_lev_BA, LevitationDesign, geometry_factors
from .parameters import ControllerParameters
from .record import RecordField, RecordPart

MEASURED_T = np.ascontiguousarray(MEASURED.T)


@kernel
def measured_dofs(jab: np.ndarray, gaps: np.ndarray, currents: np.ndarray, nominal_gap: float,
                  coil_turns: float) -> np.ndarray:
    """(q~, Theta~) per DOF, 4x2, from the gaps (m) and coil currents (A) (eq. 17)."""
    y = np.empty((4, 2))
    y[:, 0] = jab @ (gaps - nominal_gap)
    y[:, 1] = jab @ (currents * coil_turns)
    return y


@kernel
def predicted(ad: np.ndarray, bd: np.ndarray, x_hat: np.ndarray, u_applied: np.ndarray
              ) -> np.ndarray:
    """Kalman prediction per DOF j: x_j <- A_j x_j + b_j u_j (4x4)."""
    out = np.empty_like(x_hat)
    for j in range(4):
        out[j] = ad[j] @ x_hat[j] + bd[j] * u_applied[j]
    return out


@kernel
def corrected(m: np.ndarray, x_hat: np.ndarray, y: np.ndarray, measured_t: np.ndarray
              ) -> np.ndarray:
    """Kalman correction per DOF j with the measured (q, Theta): x_j + M_j (y_j - C x_j)."""
    innovation = y - x_hat @ measured_t
    out = np.empty_like(x_hat)
    for j in range(4):
        out[j] = x_hat[j] + m[j] @ innovation[j]
    return out


@kernel
def pi_state_command(kx: np.ndarray, ki: np.ndarray, ku: np.ndarray, x_hat: np.ndarray,
                     xi: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """u_j = -K_x x_hat_j - K_i xi_j - K_u u_prev_j, per DOF (V)."""
    return -(kx * x_hat[:, :3]).sum(axis=1) - ki * xi - ku * u_prev


@kernel
def magnet_commands(jba: np.ndarray, u_dof: np.ndarray, limit: float
                    ) -> tuple[np.ndarray, bool]:
    """The magnets' commands of eq. 23, saturated at the converters' limit (V), and
    whether any magnet saturates."""
    u_local = jba @ u_dof
    return np.minimum(np.maximum(u_local, -limit), limit), np.abs(u_local).max() > limit


#: the numbers `levitation_sample` needs: one record (a structured array of one element,
#: which compiled code takes without unpacking fields); fields: name, shape
LAW_FIELDS = (
    ("jab", (4, 4)), ("jba", (4, 4)),  # eq. 17 and eq. 23
    ("nominal_gap", ()), ("coil_turns", ()),
    ("ad", (4, 4, 4)), ("bd", (4, 4)), ("m", (4, 4, 2)),  # the Kalman filters per DOF
    ("kx_gap", (4, 3)), ("ki_gap", (4,)), ("ku_gap", (4,)),  # PI-state gains per mode
    ("kx_zero_power", (4, 3)), ("ki_zero_power", (4,)), ("ku_zero_power", (4,)),
    ("ramp_step", (4,)), ("voltage_limit", ()), ("ts", ()), ("delay", ()),
)
LAW_DTYPE = np.dtype([(name, np.float64, shape) for name, shape in LAW_FIELDS])


@kernel
def levitation_law(laws: np.ndarray, x_hat: np.ndarray, xi: np.ndarray, u_prev: np.ndarray,
                   reference: np.ndarray, ramping: bool, references: np.ndarray,
                   gap_mode: bool, new_xi: np.ndarray, new_u_prev: np.ndarray,
                   new_u_applied: np.ndarray, new_reference: np.ndarray, u_local: np.ndarray
                   ) -> bool:
    """Steps 3-5 of the module docstring on the estimate ``x_hat``: the references (ramping
    at `liftoff_rate` while ``ramping``), the PI-state law of the mode, eq. 23 with the
    converter limit, conditional integration, and the command held for the estimator and
    the delay state. The new state goes into ``new_*``, the magnets' commands (V) into
    ``u_local``; returns whether the references still ramp."""
    law = laws[0]
    if ramping:
        step = law["ramp_step"]
        r = reference + np.minimum(np.maximum(references - reference, -step), step)
        ramping = not (np.abs(r - references) <= 1e-12).all()  # np.allclose, atol only
    else:
        r = references.copy()
    if gap_mode:
        kx, ki, ku = law["kx_gap"], law["ki_gap"], law["ku_gap"]
    else:
        kx, ki, ku = law["kx_zero_power"], law["ki_zero_power"], law["ku_zero_power"]
    u, saturated = magnet_commands(law["jba"], pi_state_command(kx, ki, ku, x_hat, xi, u_prev),
                                   law["voltage_limit"])  # eq. 23
    if saturated:  # conditional integration
        new_xi[:] = xi
    else:
        new_xi[:] = xi + law["ts"] * (r - x_hat[:, 0] if gap_mode else -x_hat[:, 2])
    held = law["jab"] @ u
    new_u_applied[:] = u_prev if law["delay"] else held
    new_u_prev[:] = held
    new_reference[:], u_local[:] = r, u
    return ramping


@kernel
def levitation_sample(laws: np.ndarray, x_hat: np.ndarray, xi: np.ndarray, u_prev: np.ndarray,
                      u_applied: np.ndarray, reference: np.ndarray, ramping: bool,
                      gaps: np.ndarray, currents: np.ndarray, references: np.ndarray,
                      gap_mode: bool, new_x_hat: np.ndarray, new_xi: np.ndarray,
                      new_u_prev: np.ndarray, new_u_applied: np.ndarray,
                      new_reference: np.ndarray, u_local: np.ndarray) -> bool:
    """One sample of running levitation (started, lev_on, no mode switch) in one call:
    steps 1-2 (`measured_dofs`, `predicted`, `corrected`: what `LevitationControl.estimate`
    does with valid measurements), then `levitation_law`. The new state goes into
    ``new_*``; returns whether the references still ramp."""
    law = laws[0]
    y = measured_dofs(law["jab"], gaps, currents, law["nominal_gap"], law["coil_turns"])
    x = corrected(law["m"], predicted(law["ad"], law["bd"], x_hat, u_applied), y, MEASURED_T)
    new_x_hat[:] = x
    return levitation_law(laws, x, xi, u_prev, reference, ramping, references, gap_mode,
                          new_xi, new_u_prev, new_u_applied, new_reference, u_local)


def _gain_fields(mode: str, designs: tuple) -> dict[str, np.ndarray]:
    """The four DOFs' gains of one mode as `LAW_FIELDS` (K_u zero without a delay state)."""
    k = np.array([d.gain_sampled[0] for d in designs])
    return {f"kx_{mode}": k[:, :3], f"ki_{mode}": k[:, 3],
            f"ku_{mode}": k[:, 4] if k.shape[1] > 4 else np.zeros(4)}


#: the levitation's modes; the state record holds the position of one
MODES = ("gap", "zero_power")


class LevitationControl(RecordPart):
    """State and control law of the four levitation DOFs (z, alpha, beta, delta).

    Parameters
    ----------
    p : ControllerParameters
    design : LevitationDesign
    record : numpy.ndarray, optional
        Where the state is kept (`RecordPart.use_record`): the controller's record.
    """

    PREFIX = "levitation."
    x_hat = RecordField(np.float64, (4, 4))  # (q, q', Theta, F_d) per DOF
    xi = RecordField(np.float64, (4,))
    u_prev = RecordField(np.float64, (4,))  # last DOF command (the delay state)
    u_applied = RecordField(np.float64, (4,))  # what the plant holds in the coming sample
    reference = RecordField(np.float64, (4,))
    mode_index = RecordField(np.int64, name="mode")  # the position of `mode` in `MODES`
    ramping = RecordField(np.bool_)
    active = RecordField(np.bool_)
    started = RecordField(np.bool_)

    def __init__(self, p: ControllerParameters, design: LevitationDesign,
                 record: np.ndarray | None = None) -> None:
        self.use_record(record)
        self.p = p
        self.jab, self.jba = J_lev_AB(p), J_lev_BA(p)
        self.ad = np.array([d.estimator_a for d in design.gap])
        self.bd = np.array([d.estimator_b[:, 0] for d in design.gap])
        self.m = np.array([d.estimator_gain for d in design.gap])
        models = [d.model for d in design.gap]
        # static balance of eq. 22: m q'' = a10 m q + a12 m Theta + F_d = 0
        self._balance = np.array([[-mod.a[1, 0] * mod.inertia, -mod.a[1, 2] * mod.inertia]
                                  for mod in models])
        corner = np.sqrt(geometry_factors(p) / 4.0)  # gap motion per unit DOF
        ramp_rates = p.liftoff_rate / corner
        self.laws = np.zeros(1, LAW_DTYPE)
        fields = dict(jab=self.jab, jba=self.jba, nominal_gap=p.nominal_gap,
                      coil_turns=p.coil_turns, ad=self.ad, bd=self.bd, m=self.m,
                      ramp_step=ramp_rates * p.Ts, voltage_limit=p.voltage_limit, ts=p.Ts,
                      delay=float(p.delay_steps), **_gain_fields("gap", design.gap),
                      **_gain_fields("zero_power", design.zero_power))
        for name, value in fields.items():
            self.laws[0][name] = value
        self.reset()

    @property
    def mode(self) -> str:
        return MODES[int(self.mode_index)]

    @mode.setter
    def mode(self, mode: str) -> None:
        self.mode_index = MODES.index(mode)

    def reset(self) -> None:
        self.clear()  # (mode 0: gap)

    def measure(self, gaps: np.ndarray, currents: np.ndarray) -> np.ndarray:
        """(q~, Theta~) per DOF, 4x2 (eq. 17)."""
        return measured_dofs(self.jab, np.asarray(gaps, dtype=float),
                             np.asarray(currents, dtype=float), self.p.nominal_gap,
                             self.p.coil_turns)

    def estimate(self, y: np.ndarray | None) -> None:
        """Kalman prediction with the held command; correction when y is valid."""
        if self.started:
            self.x_hat = predicted(self.ad, self.bd, self.x_hat, self.u_applied)
        if y is not None:
            if not self.started:  # first sample: at rest where measured, loads balanced
                disturbance = np.einsum("jk,jk->j", self._balance, y)
                self.x_hat = np.stack([y[:, 0], np.zeros(4), y[:, 1], disturbance], axis=1)
            self.x_hat = corrected(self.m, self.x_hat, y, MEASURED_T)
        self.started = True

    def running_sample(self, gaps: np.ndarray, currents: np.ndarray, references: np.ndarray,
                       zero_power: bool) -> np.ndarray | None:
        """`estimate` with valid measurements and `step` with lev_on in one compiled call
        (`levitation_sample`) while levitation runs in the asked mode; None (nothing done)
        otherwise: then the caller takes the two steps."""
        gap_mode = not zero_power
        if not (self.started and self.active and self.mode == ("gap" if gap_mode else "zero_power")):
            return None
        x_hat, xi, u_prev, u_applied, reference, u_local = (
            np.empty((4, 4)), np.empty(4), np.empty(4), np.empty(4), np.empty(4), np.empty(4))
        self.ramping = levitation_sample(self.laws, self.x_hat, self.xi, self.u_prev,
                                         self.u_applied, self.reference, self.ramping, gaps,
                                         currents, references, gap_mode, x_hat, xi, u_prev,
                                         u_applied, reference, u_local)
        self.x_hat, self.xi, self.u_prev, self.u_applied, self.reference = (
            x_hat, xi, u_prev, u_applied, reference)
        return u_local

    def _bumpless(self, u_dof: np.ndarray) -> None:
        """Set xi so that the law gives u_dof now (start, lev_on, mode switch)."""
        law = self.laws[0]
        kx, ki, ku = law[f"kx_{self.mode}"], law[f"ki_{self.mode}"], law[f"ku_{self.mode}"]
        self.xi = -(u_dof + np.einsum("ja,ja->j", kx, self.x_hat[:, :3]) + ku * self.u_prev) / ki

    def step(self, references: np.ndarray, lev_on: bool, zero_power: bool) -> np.ndarray:
        """Commands of the four magnets (V) for this sample; call `estimate` first."""
        p = self.p
        if not lev_on:
            self.active, self.ramping = False, False
            return self._hold(np.zeros(4))
        mode = "zero_power" if zero_power else "gap"
        if not self.active:  # lev_on rose (or first sample): ramp from here, no bump
            self.active, self.mode = True, mode
            self.reference = self.x_hat[:, 0].copy()
            self.ramping = True
            steady = self.x_hat[:, 2] / (p.coil_turns * p.converter_gain)
            self.u_prev = steady  # what the plant holds now
            self._bumpless(steady)
        elif mode != self.mode:
            self.mode = mode
            self._bumpless(self.u_prev)
        xi, u_prev, u_applied, reference, u_local = (np.empty(4) for _ in range(5))
        self.ramping = levitation_law(self.laws, self.x_hat, self.xi, self.u_prev,
                                      self.reference, self.ramping, references,
                                      self.mode == "gap", xi, u_prev, u_applied, reference,
                                      u_local)
        self.xi, self.u_prev, self.u_applied, self.reference = xi, u_prev, u_applied, reference
        return u_local

    def land(self) -> np.ndarray:
        """Safe output after a persistent sensor fault: weaken all magnets."""
        self.active, self.ramping = False, False
        return self._hold(np.full(4, self.p.landing_voltage))

    def _hold(self, u_local: np.ndarray) -> np.ndarray:
        """Book-keep the command for the estimator and the delay state."""
        u_dof = self.jab @ u_local
        self.u_applied = self.u_prev if self.p.delay_steps else u_dof
        self.u_prev = u_dof
        return u_local

    @property
    def estimates(self) -> np.ndarray:
        """Estimated (z, alpha, beta, delta)."""
        return self.x_hat[:, 0].copy()
