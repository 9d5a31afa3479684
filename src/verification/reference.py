"""The plant's step against a solve_ivp reference (the accuracy the tests and the
benchmark quote)."""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import expm, solve_discrete_are

from plant.model import Plant, PlantInputs
from plant.mechanics import Payload
from plant.parameters import PlantParameters


def closed_loop_errors(model: str, speed: float, h: float, horizon: float = 0.2
                       ) -> tuple[float, float]:
    """Max gap and x error of `step` against solve_ivp (rtol 1e-10) over the horizon.

    The open-loop plant is unstable (heave 65 rad/s, pitch 108 rad/s): over 0.2 s any
    difference, solve_ivp's own tolerance included, would grow by e^(108*0.2) ~ 2e9,
    which measures the problem's conditioning, not the integrator. So both runs get
    the same prescribed inputs (random levitation voltages, a thrust command; the drive
    electronics commutate on the light barriers, advance 0) plus a sampled LQR feedback
    of their own state, held over each step exactly like a controller's output.
    """
    plant = Plant(PlantParameters(magnet_model=model))
    plant.reset(speed=speed)
    s0 = plant.state.copy()
    lin = plant.linear_part(Payload())
    n = lin.a.shape[0]
    z = np.zeros((n + 4, n + 4))
    z[:n, :n], z[:n, n:] = lin.a, lin.b[:, :4]
    f = expm(z * h)
    ad, bd = f[:n, :n], f[:n, n:]
    lev = [2, 3, 4, 6, 9, 10, 11, 13, 14, 15, 16, 17]  # design on the levitation states
    weights = np.diag([1e8] * 4 + [1e2] * 4 + [0.0] * 4)
    ad_lev, bd_lev = ad[np.ix_(lev, lev)], bd[lev]
    riccati = solve_discrete_are(ad_lev, bd_lev, weights, np.eye(4))
    gain = np.zeros((4, n))
    gain[:, lev] = np.linalg.solve(np.eye(4) + bd_lev.T @ riccati @ bd_lev,
                                   bd_lev.T @ riccati @ ad_lev)
    steps = int(round(horizon / h))
    rng = np.random.default_rng(1)
    prescribed = s0[14:18] / 300.0 + 0.3 * rng.standard_normal((steps, 4))
    u_prop = np.full(4, 2.2)  # ~38 N against the 50 N drag at 10 m/s

    def inputs(k: int, state: np.ndarray) -> PlantInputs:
        deviation = state - s0
        deviation[0] = 0.0
        return PlantInputs(u_lev=prescribed[k] - gain @ deviation, u_prop=u_prop,
                           comm=np.zeros(4, dtype=np.int64))

    ours, reference = [], []
    atol = np.r_[np.full(14, 1e-13), np.full(8, 1e-8)]
    state = s0.copy()
    for k in range(steps):
        plant.step(inputs(k, plant.state), h)
        ours.append(plant.state.copy())
        held = inputs(k, state)
        state = solve_ivp(lambda t, y, held=held: plant.rhs(t, y, held), (0.0, h), state, method="DOP853",
                          rtol=1e-10, atol=atol).y[:, -1]
        reference.append(state)
    ours_q, ref_q = np.array(ours)[:, :7], np.array(reference)[:, :7]
    gap_error = np.abs((ours_q - ref_q) @ plant.kin.gap.T).max()
    x_error = np.abs(ours_q[:, 0] - ref_q[:, 0]).max()
    travelled = np.abs((ours_q - s0[:7]) @ plant.kin.gap.T).max()
    if not travelled > 5e-6:  # else the comparison would measure nothing
        raise RuntimeError(f"the reference run moved the gaps by only {travelled} m")
    return gap_error, x_error
