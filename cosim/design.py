"""Loop analysis of the levitation design: per DOF (z, alpha, beta, delta)
the design model P, the controller's sampled law K and the loop gain L = -K P, as discrete
`control.StateSpace` systems at the controller's sample time Ts, with the margins L
predicts (`cosim.margins`, the rule the co-simulation's measured margins use too).

- ``plant`` P: the DOF model of eq. 22 (`controller.design.DofModel`: x = (q, q', Theta)),
  ZOH at Ts, from the DOF command u_j (V) to the measured (q_j, Theta_j) (m or rad, A).
- ``controller`` K: what `controller.levitation.levitation_sample` does for one DOF, from
  (q_j, Theta_j) to the DOF command c_j (V), saturation left out (small signals), the
  reference 0. Its state is (x_pred, xi[, u_prev]): x_pred = x_hat_k|k-1 the Kalman
  prediction (q, q', Theta, F_d) made with the command the controller itself holds for
  the plant (its c_k-1; with ``delay_steps = 1`` its c_k-2), xi the integral, u_prev =
  c_k-1 the delay state of ``delay_steps = 1``. Within sample k:

      x_hat_k  = x_pred_k + M (y_k - C x_pred_k)                (current estimator)
      c_k      = -K_x x_hat_k[:3] - K_i xi_k - K_u u_prev_k
      xi_k+1   = xi_k + Ts (0 - x_hat_k[0])     (zero-power mode: - x_hat_k[2])
      x_pred_k+1 = A_e x_hat_k + b_e (c_k, or u_prev_k with delay_steps = 1)
      u_prev_k+1 = c_k

- ``loop`` L = -K P z^-master_delay, broken at the plant input: with u = c + d the loop
  gain is -c/u, so the closed loop is 1 / (1 + L). ``master_delay`` counts the samples
  the master adds between the controller's output and the plant's input: 0 for the
  Gauss-Seidel master (the controller acts on the plant's outputs of the same
  communication point), 1 for a Jacobi master (every connection lags one step; this
  counts it as one sample Ts, which holds when the communication step is Ts).

The predicted margins are those of L(exp(j 2 pi f Ts)) on `GRID_POINTS` log-spaced
frequencies from `GRID_LOW_HZ` to just below the Nyquist frequency 1 / (2 Ts).
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, Mapping

import control
import numpy as np

from controller import ControllerParameters, store
from controller.design import MEASURED, DofDesign, DofModel, integral_output
from controller.errors import ControllerError
from controller.interface import INPUTS, OUTPUTS, parameter_variables
from controller.levitation import MODES  # the levitation modes the design covers

from .catalog import did_you_mean
from .checks import ValueCheckError, checked_value
from .errors import UsageError
from .margins import Margins, margins

if TYPE_CHECKING:
    from .scenario import Scenario

COMPONENT = "controller"  # the controller's component name in the product system
PREFIX = COMPONENT + "."
GRID_POINTS = 2000
GRID_LOW_HZ = 0.1  # Hz
NYQUIST_FRACTION = 0.999  # the grid's top, of the Nyquist frequency 1 / (2 Ts)
SUFFIXES = (".npz", ".mat")
#: the export's ``description``
DESCRIPTION = (
    "maglev design: per levitation DOF (z, alpha, beta, delta) discrete state-space systems "
    "(A, B, C, D) at the sample time Ts (s): DOF_plant the design model from the DOF command "
    "u_j (V) to (q_j (m or rad), Theta_j (A)); DOF_controller the controller's law from "
    "(q_j, Theta_j) to the DOF command c_j (V); DOF_loop the loop gain L = -K P z^-master_delay "
    "broken at the plant input (closed loop 1 / (1 + L)). DOF_K_x, DOF_K_i, DOF_K_u: the "
    "PI-state gains (c = -K_x x_hat[:3] - K_i xi - K_u u_prev), DOF_M the current-estimator "
    "gain (4x2, state (q, q', Theta, F_d)). Margins predicted from L on a log grid from "
    "0.1 Hz to just below 1 / (2 Ts): crossover (Hz), phase margin (deg), gain margins (dB, "
    "one per phase crossover), delay margin (s), modulus margin min |1 + L|.")


class LoopDesignError(UsageError):
    """A parameter name or value, a master delay, a mode or an export file the loop
    analysis cannot take; the message names it."""


@dataclass(frozen=True)
class LoopDesign:
    """One DOF's sampled loop (see the module docstring for the conventions).

    Attributes
    ----------
    dof, mode : str
        "z", "alpha", "beta" or "delta"; "gap" or "zero_power".
    ts : float
        Sample time Ts (s), the ``dt`` of the three systems.
    master_delay : int
        Samples of delay the master adds (0 Gauss-Seidel, 1 Jacobi).
    delay_steps : int
        The controller's own delay assumption (its parameter).
    plant, controller, loop : control.StateSpace
        P (V -> (m or rad, A)), K ((m or rad, A) -> V), L = -K P z^-master_delay (1).
    gains : dict of numpy.ndarray
        "K_x" (3,: V/m or V/rad, V s/m or V s/rad, V/A), "K_i" (V/(m s) or V/(rad s)),
        "K_u" (1, zero without the delay state).
    estimator_gain : numpy.ndarray
        M (4x2) of x_hat = x_pred + M (y - C x_pred).
    poles : numpy.ndarray
        Closed-loop poles in the z-plane (1 + L = 0), all states of the interconnection.
    predicted : Margins
        The margins of L on the grid (`frequency_grid`).
    """

    dof: str
    mode: str
    ts: float
    master_delay: int
    delay_steps: int
    plant: control.StateSpace
    controller: control.StateSpace
    loop: control.StateSpace
    gains: dict[str, np.ndarray]
    estimator_gain: np.ndarray
    poles: np.ndarray
    predicted: Margins

    @property
    def spectral_radius(self) -> float:
        """max |z| of the closed-loop poles (below 1: stable)."""
        return float(np.abs(self.poles).max())

    def response(self, frequency_hz: np.ndarray) -> np.ndarray:
        """L(exp(j 2 pi f Ts)) (complex, 1) at the frequencies ``frequency_hz`` (Hz)."""
        return frequency_response(self.loop, frequency_hz)

    def plant_response(self, frequency_hz: np.ndarray) -> np.ndarray:
        """q_j / u_j of the design model (complex, m/V or rad/V) at ``frequency_hz`` (Hz)."""
        return frequency_response(self.plant, frequency_hz, output=0)


def frequency_grid(ts: float) -> np.ndarray:
    """The frequencies (Hz) the predicted margins are taken on: `GRID_POINTS` log-spaced
    from `GRID_LOW_HZ` to `NYQUIST_FRACTION` of 1 / (2 ``ts``) (``ts`` in s)."""
    return np.geomspace(GRID_LOW_HZ, NYQUIST_FRACTION * 0.5 / ts, GRID_POINTS)


def frequency_response(system: Any, frequency_hz: np.ndarray, output: int = 0,
                       input_: int = 0) -> np.ndarray:
    """C (z I - A)^-1 B + D of one channel of a discrete ``system`` at z = exp(j 2 pi f dt)
    (``frequency_hz`` in Hz, dt of the system in s); complex, the channel's unit."""
    f = np.asarray(frequency_hz, dtype=float)
    z = np.exp(2j * np.pi * f * system.dt)
    a, b = np.asarray(system.A), np.asarray(system.B)[:, input_]
    c, d = np.asarray(system.C)[output], np.asarray(system.D)[output, input_]
    if a.shape[0] == 0:
        return np.full(z.shape, complex(d))
    resolvent = z[..., None, None] * np.eye(a.shape[0]) - a
    x = np.linalg.solve(resolvent, np.broadcast_to(b[:, None], (*z.shape, a.shape[0], 1)))
    return x[..., 0] @ c + d


def plant_model(model: DofModel, ts: float) -> Any:
    """P: ZOH of the DOF model (``model.a``, ``model.b``) at ``ts`` (s), outputs (q, Theta)."""
    return control.c2d(control.ss(model.a, model.b, MEASURED[:, :3], 0), ts, method="zoh")


def law_gains(d: DofDesign, delay_steps: int) -> dict[str, np.ndarray]:
    """K_x, K_i, K_u of the sampled law u = -K_x x_hat[:3] - K_i xi - K_u u_prev."""
    k = d.gain_sampled[0]
    return {"K_x": np.array(k[:3]), "K_i": np.array(k[3]),
            "K_u": np.array(k[4] if delay_steps else 0.0)}


def controller_law(d: DofDesign, ts: float, delay_steps: int) -> Any:
    """K: the controller's law of one DOF as a discrete system from (q, Theta) to c (V),
    state (x_pred (4), xi[, u_prev]) (module docstring); ``ts`` in s."""
    gains = law_gains(d, delay_steps)
    n = 5 + delay_steps
    m = d.estimator_gain
    # each row below maps (state, y) of sample k to one signal of that sample: x_hat the
    # corrected estimate, command c_k, held the command the prediction uses, step the state
    x_hat = np.zeros((4, n + 2))
    x_hat[:, :4] = np.eye(4) - m @ MEASURED
    x_hat[:, n:] = m
    command = -gains["K_x"] @ x_hat[:3]
    command[4] -= gains["K_i"]
    if delay_steps:
        command[5] -= gains["K_u"]
    held = np.eye(n + 2)[5] if delay_steps else command  # the prediction's command
    step = np.zeros((n, n + 2))
    step[:4] = d.estimator_a @ x_hat + d.estimator_b @ held[None, :]
    step[4] = np.eye(n + 2)[4] - ts * np.append(integral_output(d.mode)[0], 0.0) @ x_hat
    if delay_steps:
        step[5] = command
    return control.ss(step[:, :n], step[:, n:], command[None, :n], command[None, n:], ts)


def delay_line(samples: int, ts: float) -> Any:
    """z^-samples as a discrete system of ``samples`` states (``ts`` in s)."""
    a = np.eye(samples, k=-1)
    b = np.eye(samples, 1)
    c = np.eye(1, samples, samples - 1)
    return control.ss(a, b, c, 0, ts)


def loop_gain(plant: Any, law: Any, master_delay: int) -> Any:
    """L = -K P z^-master_delay (u -> -c), the loop broken at the plant input."""
    loop = -(law * plant)
    return loop * delay_line(master_delay, plant.dt) if master_delay else loop


def closed_loop_poles(loop: Any) -> np.ndarray:
    """The z-plane poles of 1 / (1 + L): eigenvalues of A - B (1 + D)^-1 C."""
    a, b, c, d = (np.asarray(m) for m in (loop.A, loop.B, loop.C, loop.D))
    return np.linalg.eigvals(a - b @ np.linalg.solve(np.eye(1) + d, c))


# ----- parameters: the controller FMU's names and checks -----
def _parameter_table() -> dict[str, Any]:
    """The controller FMU's parameters by name, as its model description declares them
    (type, unit, min, max: `controller.interface`, what the FMU is built from)."""
    return {v.name: SimpleNamespace(name=v.name, type=v.type, unit=v.unit, description="",
                                    min=v.minimum, max=v.maximum)
            for v in parameter_variables()}


def _field_name(name: str, table: dict[str, Any], where: str) -> str:
    """The parameter's name without the "controller." prefix; an input, another
    component's name or an unknown name raise `LoopDesignError` (nearest names)."""
    full = name if name.startswith(PREFIX) else PREFIX + name
    tail = full[len(PREFIX):]
    if tail in table:
        return tail
    known = [PREFIX + n for n in table]
    for kind, variables in (("an input", INPUTS), ("an output", OUTPUTS)):
        if tail in {v.name for v in variables}:
            raise LoopDesignError(f"{where}{full}: {kind} of the controller, not a parameter "
                                  f"(the loop analysis takes controller parameters only)")
    component, dot, _ = name.partition(".")
    if dot and not name.startswith(PREFIX) and component.isidentifier():
        raise LoopDesignError(f"{where}{name}: not a controller parameter (the design model "
                              f"is the controller's own: controller.NAME)"
                              f"{did_you_mean(name, known)}")
    raise LoopDesignError(f"{where}{full}: the controller has no parameter {tail!r}"
                          f"{did_you_mean(full, known)}")


def checked_parameters(values: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """``values`` (controller FMU parameter names, with or without "controller.", to text
    or numbers) as typed values by field of `ControllerParameters`, each checked against
    its type and range as a run checks it (`cosim.checks.checked_value`); ``where``
    prefixes the errors ("--param ")."""
    table = _parameter_table()
    out: dict[str, Any] = {}
    for name, value in values.items():
        field = _field_name(str(name), table, where)
        try:
            out[field] = checked_value(table[field], value, f"{where}{PREFIX}{field}")
        except ValueCheckError as error:
            raise LoopDesignError(str(error)) from None
    return out


def controller_parameters(parameters: ControllerParameters | Mapping[str, Any] | None = None
                          ) -> ControllerParameters:
    """The parameter record: as given, the defaults, or the defaults with the values of a
    mapping (`checked_parameters`), checked by `ControllerParameters.validate`."""
    if parameters is None:
        return ControllerParameters()
    if isinstance(parameters, ControllerParameters):
        return parameters
    values = checked_parameters(parameters)
    try:
        return ControllerParameters(**values)
    except ControllerError as error:
        raise LoopDesignError(f"{PREFIX}{error}") from None


def scenario_values(scenario: Scenario) -> dict[str, Any]:
    """The controller parameter values a run of ``scenario`` sets, in a run's order
    (`cosim.wiring.given_values`), by field name; other components' values and the
    controller's inputs are left out."""
    from .system import PRODUCT_SYSTEM, load_system
    from .wiring import given_values

    inputs = {v.name for v in INPUTS}
    system = load_system(scenario.system or PRODUCT_SYSTEM, fmus_needed=False)
    out: dict[str, Any] = {}
    for given in given_values(system, scenario):
        if given.name.startswith(PREFIX) and given.name[len(PREFIX):] not in inputs:
            out.update(checked_parameters({given.name: given.value}, given.where))
    return out


# ----- the loops -----
def _checked_options(master_delay: Any, mode: str) -> int:
    """``master_delay`` (samples) as an int if it is a whole number >= 0 and ``mode`` one
    of `MODES`; else `LoopDesignError`."""
    if isinstance(master_delay, bool) or not isinstance(master_delay, (int, np.integer)) \
            or master_delay < 0:
        raise LoopDesignError(f"master_delay must be a whole number of samples >= 0 (0 "
                              f"Gauss-Seidel, 1 Jacobi), got {master_delay!r}")
    if mode not in MODES:
        raise LoopDesignError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    return int(master_delay)


def design_loop(d: DofDesign, p: ControllerParameters, master_delay: int) -> LoopDesign:
    """The `LoopDesign` of one DOF's design ``d`` of the parameters ``p``."""
    plant = plant_model(d.model, p.Ts)
    law = controller_law(d, p.Ts, p.delay_steps)
    loop = loop_gain(plant, law, master_delay)
    grid = frequency_grid(p.Ts)
    return LoopDesign(d.model.name, d.mode, p.Ts, master_delay, p.delay_steps, plant, law,
                      loop, law_gains(d, p.delay_steps), np.array(d.estimator_gain),
                      closed_loop_poles(loop), margins(grid, frequency_response(loop, grid)))


def design_loops(parameters: ControllerParameters | Mapping[str, Any] | None = None,
                 master_delay: int = 0, mode: str = "gap") -> dict[str, LoopDesign]:
    """Per levitation DOF the design model, the controller's law, the loop gain, the
    closed-loop poles and the predicted margins.

    Parameters
    ----------
    parameters : ControllerParameters or mapping, optional
        The controller's parameters: a record, or controller FMU parameter names (with or
        without "controller.") to values (text or numbers), checked as a run checks them
        (`LoopDesignError` naming a bad one); default: the defaults.
    master_delay : int
        Samples the master adds between the controller's output and the plant's input:
        0 Gauss-Seidel (default), 1 Jacobi.
    mode : str
        "gap" (default) or "zero_power" (the integral on the coil MMF).

    Returns
    -------
    dict of str to LoopDesign
        Keys "z", "alpha", "beta", "delta".
    """
    delay = _checked_options(master_delay, mode)
    p = controller_parameters(parameters)
    try:
        designs = getattr(store.get(p), mode)
    except (ControllerError, np.linalg.LinAlgError) as error:
        raise LoopDesignError(f"the controller parameters give no design: {error}") from None
    return {d.model.name: design_loop(d, p, delay) for d in designs}


# ----- the file -----
def export_path(path: str | Path) -> Path:
    """``path`` if its suffix is one `export` writes (.npz, .mat), else `LoopDesignError`."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise LoopDesignError(f"{path}: the loop file must end in .npz (numpy) or .mat "
                              f"(MATLAB), not {path.suffix or 'no suffix'!r}")
    return path


def export_arrays(loops: dict[str, LoopDesign]) -> dict[str, Any]:
    """The export's arrays by key (the layout of `DESCRIPTION`; per DOF also its closed-
    loop poles, phase crossovers and where the modulus margin is)."""
    first = next(iter(loops.values()))
    out: dict[str, Any] = {"description": DESCRIPTION, "Ts": np.float64(first.ts),
                           "master_delay": np.int64(first.master_delay),
                           "delay_steps": np.int64(first.delay_steps), "mode": first.mode,
                           "dofs": ",".join(loops)}
    for dof, loop in loops.items():
        for part in ("plant", "controller", "loop"):
            system = getattr(loop, part)
            for matrix in "ABCD":
                out[f"{dof}_{part}_{matrix}"] = np.array(getattr(system, matrix), dtype=float)
        out.update({f"{dof}_{name}": np.array(gain, dtype=float)
                    for name, gain in loop.gains.items()})
        out[f"{dof}_M"] = loop.estimator_gain
        out[f"{dof}_closed_loop_poles"] = np.array(loop.poles, dtype=complex)
        m = loop.predicted
        out.update({f"{dof}_crossover_hz": m.crossover_hz,
                    f"{dof}_phase_margin_deg": m.phase_margin_deg,
                    f"{dof}_gain_margins_db": np.array(m.gain_margins_db, dtype=float),
                    f"{dof}_phase_crossovers_hz": np.array(m.phase_crossovers_hz, dtype=float),
                    f"{dof}_delay_margin_s": m.delay_margin_s,
                    f"{dof}_modulus_margin": m.modulus_margin,
                    f"{dof}_modulus_hz": m.modulus_hz})
    return out


def export(loops: dict[str, LoopDesign], path: str | Path) -> Path:
    """Write ``loops`` to ``path``: .npz (`numpy.savez`) or .mat (`scipy.io.savemat`),
    by its suffix (another one: `LoopDesignError`); written whole or not at all (a
    temporary file beside it, then renamed). Returns the path."""
    path = export_path(path)
    arrays = export_arrays(loops)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, scratch = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix,
                                       dir=path.parent)
    os.close(handle)
    try:
        with open(scratch, "wb") as file:  # a file, not a name: neither appends a suffix
            if path.suffix.lower() == ".npz":
                np.savez(file, **arrays)
            else:
                from scipy.io import savemat

                savemat(file, arrays, oned_as="column")
        os.replace(scratch, path)
    finally:
        if os.path.exists(scratch):
            os.unlink(scratch)
    return path


# ----- the table `maglev design` prints -----
def _poles_s(poles: np.ndarray, ts: float) -> str:
    """z-plane poles as s = ln z / Ts (1/s), a conjugate pair once, z = 0 as "deadbeat"."""
    shown: list[str] = []
    deadbeat = 0
    for z in sorted(np.asarray(poles, dtype=complex), key=lambda v: (-abs(v), v.imag)):
        if abs(z) < 1e-12:
            deadbeat += 1
        elif z.imag >= 0 or abs(z.imag) < 1e-9 * abs(z):
            s = np.log(z) / ts
            shown.append(f"{s.real:.4g} +- {abs(s.imag):.4g}j" if abs(z.imag) >= 1e-9 * abs(z)
                         else f"{s.real:.4g}")
    if deadbeat:
        shown.append(f"deadbeat (z = 0) x{deadbeat}")
    return ", ".join(shown)


def table_lines(loops: dict[str, LoopDesign], algorithm: str | None = None) -> list[str]:
    """Per DOF the predicted margins, then its closed-loop poles as s = ln z / Ts."""
    first = next(iter(loops.values()))
    how = f" ({algorithm})" if algorithm else ""
    lines = [f"loop gain L = -K P broken at the plant input (closed loop 1/(1+L)); "
             f"Ts = {first.ts * 1e3:g} ms, {first.mode} mode, delay_steps = {first.delay_steps}, "
             f"master delay {first.master_delay} sample(s){how}",
             f"{'DOF':6s} {'crossover Hz':>12s} {'PM deg':>7s}  {'GM dB':16s} "
             f"{'delay margin ms':>15s} {'modulus margin':>14s}  closed loop"]
    for dof, loop in loops.items():
        m = loop.predicted
        gms = ", ".join(f"{g:+.2f}" for g in m.gain_margins_db) or "none"
        radius = loop.spectral_radius
        lines.append(f"{dof:6s} {m.crossover_hz:12.2f} {m.phase_margin_deg:7.1f}  {gms:16s} "
                     f"{m.delay_margin_s * 1e3:15.2f} {m.modulus_margin:14.3f}  "
                     f"{'stable' if radius < 1 else 'UNSTABLE'} (max |z| {radius:.4f})")
    lines.append("closed-loop poles, s = ln z / Ts (1/s):")
    lines += [f"{dof:6s} {_poles_s(loop.poles, loop.ts)}" for dof, loop in loops.items()]
    return lines
