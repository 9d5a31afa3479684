"""DOF-wise PI-state design: Riccati, then fine adjustment by pole placement (paper IV.A).

Per DOF j of q~ = (z alpha beta delta) (eq. 16), with the four magnets driven by the
back-transform of eq. 23, the DOFs decouple (eq. 19) into eq. 20-22:

    m_j q''  = -c_j k_d q - (k_s,j) q - d_j q' - c_j k_theta Theta_j
    Theta_j' = (N K / T) u_j - Theta_j / T                                   (eq. 10)

with c_j the squared column norm of J~_BA (4, a^2, l^2, a^2/4; the paper's eq. 20 prints
a^2 for delta, but with delta from the gaps by eq. 13 and the forces by eq. 15 the delta
column of J~_BA is (a/4)(-1, 1, -1, 1), whose squared norm is a^2/4), m_j the DOF's mass or
inertia, k_s the frame's torsion stiffness (delta only; the paper's eq. 20 leaves it
out, our frame is stiffer than the magnets' negative torsion stiffness) and d_j the
eddy-current (and torsion) damping. The sign convention is the plant's: q is positive
in the gap-opening direction, so a positive MMF pulls the DOF back.

The state (q, q', Theta) is augmented with the integral xi of the position error (PI-
state), or, in zero-power mode, of -Theta (VI.B: the gap floats until the permanent
magnets carry the load alone). Steps:

1. Riccati: `control.lqr` with `integral_action` on the continuous model, Bryson
   weights; it yields fast poles (the coil and the mechanics) and slow ones.
2. Fine adjustment: the slowest poles are replaced by the specified ones, a dominant
   pair (omega, zeta) for z, alpha and beta, one slow real pole for the torsion delta
   (which keeps the frame's stiffness: the torsion control only trims); `control.place`
   gives the gains.
3. Sampled design: `control.c2d` (ZOH at Ts), augmented with the discrete integrator
   and, for a Jacobi master, one sample of input delay; `control.dlqr`, then the same
   fine adjustment with the poles mapped by z = exp(s Ts).
4. Estimator: rates are not measured; a steady-state Kalman filter (`control.dlqe`)
   on (q, Theta) measurements in current-estimator form estimates (q, q', Theta) and a
   constant disturbance force (the static loads the DOF-wise model leaves out).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ControllerError
from .parameters import DOFS, ControllerParameters


class DesignError(ControllerError):
    """The design weights do not give the pole structure the fine adjustment needs."""


@dataclass(frozen=True)
class DofModel:
    """Eq. 22 for one DOF: x = (q, q', Theta_j), u = u_j (V)."""

    name: str
    a: np.ndarray  # 3x3, 1/s
    b: np.ndarray  # 3x1
    position_scale: float  # Bryson scale of q (m or rad)
    position_noise: float  # std of q from the gap sensors (m or rad)
    mmf_noise: float  # std of Theta_j (A)
    force_noise: float  # std of the generalized force (N or N m)
    inertia: float  # m_j (kg or kg m^2)


@dataclass(frozen=True)
class DofDesign:
    """Gains, poles and estimator of one DOF in one mode ('gap' or 'zero_power')."""

    model: DofModel
    mode: str
    lqr_poles: np.ndarray  # continuous Riccati poles
    poles: np.ndarray  # continuous poles after fine adjustment
    gain: np.ndarray  # continuous: u = -gain @ (x, xi)
    lqr_poles_sampled: np.ndarray  # z-plane poles of control.dlqr
    poles_sampled: np.ndarray  # z-plane poles after fine adjustment
    gain_sampled: np.ndarray  # u_k = -gain_sampled @ (x_k, xi_k[, u_{k-1}])
    ad: np.ndarray  # 3x3 ZOH transition over Ts
    bd: np.ndarray  # 3x1
    estimator_a: np.ndarray  # 4x4: (q, q', Theta, F_d) over Ts
    estimator_b: np.ndarray  # 4x1
    estimator_gain: np.ndarray  # 4x2, x_k|k = x_k|k-1 + M (y_k - C x_k|k-1)


MEASURED = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])  # q and Theta are measured


def geometry_factors(p: ControllerParameters) -> np.ndarray:
    """Squared column norms c_j of J~_BA for (z alpha beta delta)."""
    a, l = p.magnet_spacing_lateral, p.magnet_spacing_longitudinal  # noqa: E741 (the paper's a, l)
    return np.array([4.0, a * a, l * l, a * a / 4.0])


def J_lev_BA(p: ControllerParameters) -> np.ndarray:
    """Gap deviations from (z alpha beta delta); the corner order of the plant (1..4 =
    front-left, front-right, rear-right, rear-left, z down)."""
    a, l = p.magnet_spacing_lateral, p.magnet_spacing_longitudinal  # noqa: E741 (the paper's a, l)
    return np.array([[1.0, -a / 2, -l / 2, -a / 4],
                     [1.0, a / 2, -l / 2, a / 4],
                     [1.0, a / 2, l / 2, -a / 4],
                     [1.0, -a / 2, l / 2, a / 4]])


def J_lev_AB(p: ControllerParameters) -> np.ndarray:
    """Eq. 17: (z alpha beta delta) from the gap deviations; J~_BA has orthogonal columns."""
    jba = J_lev_BA(p)
    return jba.T / geometry_factors(p)[:, None]


def dof_models(p: ControllerParameters) -> list[DofModel]:
    """The four models of eq. 20-22 from the design record."""
    c = geometry_factors(p)
    inertia = np.array([p.mass, p.inertia_roll, p.inertia_pitch, p.inertia_torsion])
    stiffness = np.array([0.0, 0.0, 0.0, p.torsion_stiffness])
    damping = p.eddy_damping * c + np.array([0.0, 0.0, 0.0, p.torsion_damping])
    gain = p.coil_turns * p.converter_gain / p.coil_time_constant
    models = []
    for j, name in enumerate(DOFS):
        m = inertia[j]
        a = np.array([[0.0, 1.0, 0.0],
                      [-(c[j] * p.k_d + stiffness[j]) / m, -damping[j] / m, -c[j] * p.k_theta / m],
                      [0.0, 0.0, -1.0 / p.coil_time_constant]])
        b = np.array([[0.0], [0.0], [gain]])
        corner = np.sqrt(c[j] / 4.0)  # gap motion at a corner per unit of q_j
        models.append(DofModel(name, a, b, p.lqr_position_scale / corner,
                               p.gap_noise_std / np.sqrt(c[j]), p.mmf_noise_std / np.sqrt(c[j]),
                               p.force_noise_std * np.sqrt(c[j]), m))
    return models


def python_control() -> Any:
    """python-control, imported when a design is computed (it takes ~2 s to import, and a
    stored design needs none of it: `store`)."""
    import control
    return control


def kalman_filter(model: DofModel, p: ControllerParameters
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steady-state Kalman filter of (q, q', Theta, F_d) from (q, Theta), sampled at Ts.

    F_d is a constant generalized disturbance force (random walk): the static loads the
    DOF-wise model does not know (gravity moments of the unbalanced mass, a payload, the
    skids before lift-off). Without it the prediction would be biased wherever the coils
    carry a static load, and so would the rate. Returns the 4x4 transition, 4x1 input
    matrix and the 4x2 current-estimator gain M = P C^T (C P C^T + R)^-1.
    """
    control = python_control()
    a = np.zeros((4, 4))
    a[:3, :3] = model.a
    a[1, 3] = 1.0 / model.inertia
    b = np.vstack([model.b, [[0.0]]])
    noise = np.array([[0.0, 0.0], [1.0 / model.inertia, 0.0], [0.0, 0.0], [0.0, 1.0]])
    sys = control.c2d(control.ss(a, np.hstack([b, noise]), np.eye(4), 0), p.Ts, method="zoh")
    ad, bd, g = np.asarray(sys.A), np.asarray(sys.B)[:, :1], np.asarray(sys.B)[:, 1:]
    # white force of force_noise_std; the disturbance drifts by that much within 10 ms
    qn = np.diag([model.force_noise ** 2, model.force_noise ** 2 / 0.01])
    rn = np.diag([model.position_noise ** 2, model.mmf_noise ** 2])
    _, cov, _ = control.dlqe(ad, g, MEASURED, qn, rn)
    gain = cov @ MEASURED.T @ np.linalg.inv(MEASURED @ cov @ MEASURED.T + rn)
    return ad, bd, gain


def integral_output(mode: str) -> np.ndarray:
    """Row C_int of xi' = r - C_int x: the gap, or the MMF in zero-power mode."""
    return np.array([[1.0, 0.0, 0.0]]) if mode == "gap" else np.array([[0.0, 0.0, 1.0]])


def fine_adjust(poles: np.ndarray, targets: np.ndarray, name: str,
                ts: float | None = None) -> np.ndarray:
    """Replace the len(targets) slowest poles by ``targets`` (a conjugate pair or real).

    With ``ts`` the poles are z-plane poles: slowness is |ln z| / Ts and the targets are
    mapped by z = exp(s Ts).
    """
    poles = np.asarray(poles, dtype=complex)
    with np.errstate(divide="ignore"):  # a deadbeat pole z = 0 is infinitely fast
        speed = np.abs(poles) if ts is None else np.abs(np.log(poles)) / ts
    order = np.argsort(speed)
    slow, kept = poles[order[:len(targets)]], poles[order[len(targets):]]
    closed = np.allclose(np.sort_complex(slow), np.sort_complex(np.conj(slow)))
    if not closed:
        raise DesignError(f"{name}: the Riccati poles {np.round(poles, 3)} do not split into "
                          f"{len(targets)} slow and {len(kept)} fast ones without separating a "
                          f"complex pair; change the lqr_* weights")
    kept = np.where(np.abs(kept.imag) < 1e-12, kept.real, kept)
    targets = np.asarray(targets, dtype=complex)
    return np.concatenate([targets if ts is None else np.exp(targets * ts), kept])


def dominant_pair(omega: float, zeta: float) -> np.ndarray:
    """s = -zeta omega +- j omega sqrt(1 - zeta^2)."""
    wd = omega * np.sqrt(1.0 - zeta * zeta)
    return np.array([-zeta * omega + 1j * wd, -zeta * omega - 1j * wd])


def augmented(model: DofModel, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (x, xi) model with xi' = r - C_int x."""
    a = np.zeros((4, 4))
    a[:3, :3] = model.a
    a[3, :3] = -integral_output(mode)
    return a, np.vstack([model.b, [[0.0]]])


def augmented_sampled(ad: np.ndarray, bd: np.ndarray, mode: str, ts: float,
                      delay: int) -> tuple[np.ndarray, np.ndarray]:
    """Discrete (x, xi[, u_prev]) model: xi_{k+1} = xi_k + Ts (r_k - C_int x_k)."""
    n = 4 + delay
    a = np.zeros((n, n))
    b = np.zeros((n, 1))
    a[:3, :3] = ad
    a[3, :3] = -ts * integral_output(mode)
    a[3, 3] = 1.0
    if delay:
        a[:3, 4:5] = bd  # the plant sees last sample's command
        b[4, 0] = 1.0
    else:
        b[:3] = bd
    return a, b


def lqr_weights(model: DofModel, p: ControllerParameters,
                integral_time: float) -> tuple[np.ndarray, np.ndarray]:
    """Bryson weights: position, rate, integral of the position; the command."""
    s = model.position_scale
    q = np.diag([1 / s ** 2, 1 / (s * p.lqr_rate_bandwidth) ** 2, 0.0,
                 1 / (s * integral_time) ** 2])
    return q, np.array([[1 / p.lqr_voltage_scale ** 2]])


def design_dof(model: DofModel, mode: str, targets: np.ndarray, integral_time: float,
               p: ControllerParameters) -> DofDesign:
    """Riccati, fine adjustment to ``targets``, sampled design and Kalman estimator."""
    control = python_control()
    q, r = lqr_weights(model, p, integral_time)
    if mode == "zero_power":  # integral of the MMF: scale it by the MMF of 1 V
        q[3, 3] = 1 / (p.coil_turns * p.converter_gain * p.lqr_integral_time) ** 2
    sys = control.ss(model.a, model.b, np.eye(3), 0)
    _, _, lqr_poles = control.lqr(sys, q, r, integral_action=integral_output(mode))
    poles = fine_adjust(lqr_poles, targets, f"{model.name} ({mode})")
    a_aug, b_aug = augmented(model, mode)
    gain = control.place(a_aug, b_aug, poles)

    ts, delay = p.Ts, p.delay_steps
    sysd = control.c2d(control.ss(model.a, model.b, np.eye(3), 0), ts, method="zoh")
    ad, bd = np.asarray(sysd.A), np.asarray(sysd.B)
    a_d, b_d = augmented_sampled(ad, bd, mode, ts, delay)
    q_d = np.zeros((4 + delay, 4 + delay))
    q_d[:4, :4] = q * ts
    _, _, lqr_z = control.dlqr(a_d, b_d, q_d, r * ts)
    poles_z = fine_adjust(lqr_z, targets, f"{model.name} ({mode}, sampled)", ts)
    gain_d = control.place(a_d, b_d, poles_z)

    estimator_a, estimator_b, estimator = kalman_filter(model, p)
    return DofDesign(model, mode, lqr_poles, poles, np.asarray(gain), lqr_z, poles_z,
                     np.asarray(gain_d), ad, bd, estimator_a, estimator_b, estimator)


@dataclass(frozen=True)
class LevitationDesign:
    """All DOFs in both modes."""

    gap: tuple[DofDesign, ...]
    zero_power: tuple[DofDesign, ...]


def targets(p: ControllerParameters, mode: str) -> list[tuple[np.ndarray, float]]:
    """Per DOF the poles of the fine adjustment and the Riccati integral time."""
    if mode == "zero_power":
        return [(dominant_pair(p.zero_power_omega, p.zero_power_zeta), p.lqr_integral_time)] * 4
    fast = (dominant_pair(p.fast_omega, p.fast_zeta), p.lqr_integral_time)
    return [fast] * 3 + [(np.array([-1.0 / p.torsion_time_constant]),
                          p.torsion_lqr_integral_time)]


def design(p: ControllerParameters) -> LevitationDesign:
    """Design the four DOFs for holding the gap and for zero-power operation."""
    models = dof_models(p)
    gap = tuple(design_dof(m, "gap", poles, ti, p)
                for m, (poles, ti) in zip(models, targets(p, "gap")))
    zero_power = tuple(design_dof(m, "zero_power", poles, ti, p)
                       for m, (poles, ti) in zip(models, targets(p, "zero_power")))
    return LevitationDesign(gap, zero_power)


def closed_loop_sampled(d: DofDesign, p: ControllerParameters) -> np.ndarray:
    """Transition matrix of plant DOF + Kalman filter + control law over one sample.

    State (x, x_hat, xi[, u_prev]) with x the DOF's (q, q', Theta) and x_hat the current
    estimate (q, q', Theta, F_d). Its spectral radius below one is stability of the
    sampled loop including the estimator.
    """
    ad, bd, ae, be, m, c = d.ad, d.bd, d.estimator_a, d.estimator_b, d.estimator_gain, MEASURED
    k = d.gain_sampled[0]
    delay = p.delay_steps
    n = 3 + 4 + 1 + delay
    eye = np.eye(n)
    x, x_hat, xi = eye[0:3], eye[3:7], eye[7]
    u = -k[:3] @ x_hat[:3] - k[3] * xi - (k[4] * eye[8] if delay else 0.0)
    applied = eye[8] if delay else u
    t = np.zeros((n, n))
    t[0:3] = ad @ x + bd @ applied[None, :]
    predicted = ae @ x_hat + be @ applied[None, :]
    t[3:7] = predicted + m @ (c[:, :3] @ t[0:3] - c @ predicted)
    t[7] = xi - p.Ts * integral_output(d.mode)[0] @ x_hat[:3]
    if delay:
        t[8] = u
    return t


def _poles(values: np.ndarray) -> str:
    """Poles as text, conjugate pairs once: '-12 +- 20.8j, -353'."""
    out: list[str] = []
    seen: list[complex] = []
    for v in sorted(np.asarray(values, dtype=complex), key=lambda v: (abs(v), v.imag)):
        if any(np.isclose(v, np.conj(s)) for s in seen) and abs(v.imag) > 1e-9:
            continue
        seen.append(v)
        out.append(f"{v.real:.4g} +- {abs(v.imag):.4g}j" if abs(v.imag) > 1e-9 else f"{v.real:.4g}")
    return ", ".join(out)


def gain_table(p: ControllerParameters) -> str:
    """Markdown tables of models, poles and gains (src/controller/README.md)."""
    d = design(p)
    rows = ["| DOF | mode | c_j | m_j | open loop | Riccati | after fine adjustment | "
            "sampled (s = ln z / Ts) | K_q | K_rate | K_Theta | K_xi |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for designs in (d.gap, d.zero_power):
        for dd, c in zip(designs, geometry_factors(p)):
            m = dd.model
            with np.errstate(divide="ignore"):
                sampled = np.log(dd.poles_sampled.astype(complex)) / p.Ts
            finite = sampled[np.isfinite(sampled)]
            k = dd.gain_sampled[0]
            rows.append(
                f"| {m.name} | {dd.mode} | {c:.4g} | {m.inertia:.4g} | "
                f"{_poles(np.linalg.eigvals(m.a))} | {_poles(dd.lqr_poles)} | {_poles(dd.poles)} | "
                f"{_poles(finite)} | {k[0]:.4g} | {k[1]:.4g} | {k[2]:.4g} | {k[3]:.4g} |")
    est = ["| DOF | estimator poles (s = ln z / Ts) |", "|---|---|"]
    for dd in d.gap:
        z = np.linalg.eigvals((np.eye(4) - dd.estimator_gain @ MEASURED) @ dd.estimator_a)
        est.append(f"| {dd.model.name} | {_poles(np.log(z.astype(complex)) / p.Ts)} |")
    return "\n".join(rows) + "\n\n" + "\n".join(est)
