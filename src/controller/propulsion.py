"""Propulsion: PI cascade position -> speed -> thrust with six-step commutation (IV.B).

- Position and speed from the 1 cm increments: a steady-state Kalman filter of a
  double integrator (`control.dlqe`) on the quantized count; quantization is treated as
  white noise of variance res^2/12.
- The target is the 6 cm rest position nearest to x_ref (rest positions of the
  currentless drives, IV.B), so the vehicle never stops where current must hold it.
- Position loop P with a speed limit; speed loop PI with thrust saturation and
  conditional-integration anti-windup. Within half a count of the target and below
  `hold_speed` the drives switch off and the cogging holds the vehicle.
- Thrust split equally over the four drives; drive i gets u = F/4 / (k_mean N K) with
  the mean six-step thrust constant k_mean = 3/pi k_peak. Commutation state of drive i
  = its light-barrier sector, advanced by the sectors travelled during half a sample
  plus the current loop's lag; the rear drives' sectors already carry their 180 deg.
"""
from __future__ import annotations

import math

import numpy as np

from .compiled import kernel
from .parameters import ControllerParameters


@kernel
def feed_commands(position: float, speed: float, integral: float, target: float,
                  sectors: np.ndarray, prop_on: bool, lead_time: float, resolution: float,
                  hold_speed: float, speed_limit: float, position_gain: float,
                  speed_gain: float, speed_integral_time: float, thrust_feedforward: float,
                  thrust_limit: float, ts: float, volts_per_newton: float
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """Drive commands (V), commutation states and the speed integral after this sample.

    Commutation: the sector advanced by the sectors travelled during the lead time
    (rounded half to even, as Python's round). Position loop P with the speed limit,
    speed loop PI with the thrust limit and conditional-integration anti-windup; within
    half a count of the target and below `hold_speed` the drives are off.
    """
    lead = np.int64(np.rint(speed * lead_time / resolution))
    comm = (sectors + lead) % 6
    error = target - position
    if not prop_on or (abs(error) < resolution / 2 and abs(speed) < hold_speed):
        return np.zeros(4), comm, 0.0
    speed_ref = max(-speed_limit, min(speed_limit, position_gain * error))
    speed_error = speed_ref - speed
    thrust = speed_gain * (speed_error + integral / speed_integral_time)
    thrust += thrust_feedforward * speed_ref
    if abs(thrust) > thrust_limit:
        thrust = thrust_limit if thrust > 0.0 else -thrust_limit
    else:
        integral += ts * speed_error
    return np.full(4, thrust * volts_per_newton), comm, integral


def feed_estimator_gain(p: ControllerParameters) -> np.ndarray:
    """Steady-state Kalman gain (position, speed) of the feed on the 1 cm counts."""
    import control

    ts = p.Ts
    a = np.array([[1.0, ts], [0.0, 1.0]])
    g = np.array([[ts * ts / 2.0], [ts]])
    c = np.array([[1.0, 0.0]])
    rn = np.array([[(p.electrical_period / 6.0) ** 2 / 12.0]])
    qn = np.array([[p.feed_acceleration_noise ** 2]])
    _, cov, _ = control.dlqe(a, g, c, qn, rn)
    return (cov @ c.T / (c @ cov @ c.T + rn))[:, 0]


class PropulsionControl:
    """State and control law of the feed x; ``gain`` is `feed_estimator_gain` (computed
    here when not given)."""

    def __init__(self, p: ControllerParameters, gain: np.ndarray | None = None) -> None:
        self.p = p
        self.resolution = p.electrical_period / 6.0
        ts = p.Ts
        self.a = np.array([[1.0, ts], [0.0, 1.0]])
        self.m = feed_estimator_gain(p) if gain is None else gain
        self.volts_per_newton = 1.0 / (4.0 * 3.0 / math.pi * p.thrust_constant * p.drive_turns
                                       * p.drive_converter_gain)
        self.lead_time = ts / 2.0 + p.drive_time_constant
        self.reset()

    def reset(self) -> None:
        self.x_hat = np.zeros(2)  # position, speed
        self.started = False
        self.integral = 0.0
        self.target = 0.0

    def estimate(self, x_meas: float | None) -> None:
        """Kalman prediction and correction with the count (skipped when invalid)."""
        if self.started:
            self.x_hat = self.a @ self.x_hat
        if x_meas is not None:
            if not self.started:
                self.x_hat = np.array([x_meas, 0.0])
            self.x_hat = self.x_hat + self.m * (x_meas - self.x_hat[0])
        self.started = True

    def quantize(self, x_ref: float) -> float:
        """The 6 cm rest position nearest to x_ref."""
        period, offset = self.p.electrical_period, self.p.rest_offset
        return offset + period * math.floor((x_ref - offset) / period + 0.5)

    def step(self, x_ref: float, sectors: np.ndarray, prop_on: bool
             ) -> tuple[np.ndarray, np.ndarray]:
        """Drive commands (V) and commutation states for this sample (`feed_commands`)."""
        p = self.p
        self.target = self.quantize(x_ref)
        u, comm, self.integral = feed_commands(
            float(self.x_hat[0]), float(self.x_hat[1]), float(self.integral), self.target,
            np.asarray(sectors, dtype=np.int64), bool(prop_on), self.lead_time,
            self.resolution, p.hold_speed, p.speed_limit, p.position_gain, p.speed_gain,
            p.speed_integral_time, p.thrust_feedforward, p.thrust_limit, p.Ts,
            self.volts_per_newton)
        return u, comm
