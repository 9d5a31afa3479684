"""Propulsion: PI cascade position -> speed -> thrust; commutation by the drives (IV.B).

- Position and speed from the 1 cm increments and their edge times: a Kalman filter of
  the feed (`feed_estimate`), state (x, v, a_d, g, c). It predicts with what the controller
  knows, the thrust it commanded times the estimated thrust gain g, the cogging at the
  estimated position times the estimated cogging scale c and the iron-loss drag
  (`known_acceleration`), on the vehicle's mass plus the payload the levitation finds (its
  z disturbance force over g); a_d takes up the rest (model error). Why a gain: an additive
  a_d learnt while braking at 50 N stays when the thrust goes to a few N in the last count,
  where no edge corrects it; a gain does not (see src/controller/README.md). Each count
  edge is a measurement of where the vehicle was ``x_edge_age`` s ago (the capture timer):
  at 10 m/s that pins the position every sample, and in the last count before a rest
  position the estimate runs on the model from the last edge. Between
  edges the count only bounds the position. Treating the count as a noisy position
  instead, as a filter without edge times must, makes its quantization error a slow
  sawtooth whenever v Ts is near a whole number of counts, and the speed loop hunts
  on it (sigma_v 0.01-0.02 m/s at 10 m/s).
- The target is the 6 cm rest position nearest to x_ref (rest positions of the
  currentless drives, IV.B), so the vehicle never stops where current must hold it.
- Position loop with a speed limit, a braking profile and, in the last ~2 cm, a constant
  deceleration ``final_braking`` (the last count, 5 mm without an edge, is crossed in about
  0.3 s instead of the P law's exponential creep of over a second); speed loop PI with the
  reference's rate limited (``speed_ramp_share``) and fed forward, thrust saturation and
  conditional-integration anti-windup, its gain scaled with the mass so that a load keeps
  the loop's bandwidth; commands divided by the estimated thrust gain. The drives switch
  off when the swing the cogging well would be left with, sqrt(e^2 + (v/omega_well)^2),
  is below `rest_tolerance`: the well then holds the vehicle without being excited. They
  stay off while the estimate stays within `HOLD_COUNTS` of the target (at rest in the
  target's count the estimate is the target, `at_rest`); a new target switches them on.
- Thrust split equally over the four drives; drive i gets u = F / (k_mean N K (2 + 2 s))
  with the mean six-step thrust constant k_mean = 3/pi k_peak and the rear drives'
  ratio s.
- Commutation: the drive electronics switch the phase pair at every light-barrier edge
  (`plant.drives`), so the commutation mean k_mean holds at any speed and sampling time.
  Switched by a controller sampled at Ts, a pair would be held for v Ts of travel (a whole
  sector per sample at 10 m/s and 1 ms): the thrust per ampere, and so the copper loss,
  would depend on Ts. The controller sends the advance 0: the phase currents switch
  instantly, only their amplitude lags, and an advance does not make up for that.
"""
from __future__ import annotations

import math

import numpy as np

from .compiled import kernel
from .parameters import ControllerParameters
from .record import RecordField, RecordPart

NO_ADVANCE = np.zeros(4, dtype=np.int64)  # commutation advance of the drive electronics
HOLD_COUNTS = 1.5  # counts from the target within which the drives stay off once holding
SECTOR = math.pi / 3.0  # 60 deg electrical: one count
#: variance, in counts^2, of "not beyond the boundary" when an estimate crosses it before
#: the edge is seen: the vehicle may be anywhere behind it, so the pull is soft (an exact
#: measurement, repeated every sample, would stop the estimate there)
BOUNDARY_VARIANCE_COUNTS = 1.0 / 16.0
INITIAL_SPEED_STD = 0.1  # m/s: the feed's speed is unknown at the first sample (at rest)
INITIAL_DISTURBANCE_STD = 0.01  # m/s^2: nor is the drag or load
GRAVITY = 9.81  # m/s^2
#: the feed's mass relative to the empty vehicle's: a payload adds up to 200 kg (the
#: plant's input range), and an estimate below half the vehicle is a fault, not a load
MASS_RANGE = (0.5, 3.0)
#: the filter also estimates the thrust constant and the cogging amplitude
#: relative to the design model's (states 4 and 5: gain g and scale c, both 1 nominal);
#: their initial standard deviations and random walks (1/sqrt(s))
GAIN_STD, COGGING_STD = 0.05, 0.25
GAIN_WALK, COGGING_WALK = 1e-3, 1e-3
#: a thrust constant or cogging beyond these ranges is a fault, not a tolerance
GAIN_RANGE, COGGING_RANGE = (0.5, 2.0), (0.0, 3.0)
N_FEED = 5  # states of the feed filter: x, v, a_d, g, c


@kernel
def feed_commands(position: float, speed: float, integral: float, target: float,
                  holding: bool, prop_on: bool, resolution: float, rest_tolerance: float,
                  well_omega: float, speed_limit: float, braking: float, position_gain: float,
                  speed_gain: float, speed_integral_time: float, thrust_feedforward: float,
                  thrust_limit: float, ts: float, volts_per_newton: float,
                  final_braking: float, ramp_share: float, ramp: float, mass: float,
                  gain: float) -> tuple[np.ndarray, float, bool, float]:
    """Drive commands (V), the speed integral, whether the drives hold off (the
    cogging holds the vehicle at the target) and the speed reference after this sample.

    The speed reference rises at most at ``ramp_share`` of what the thrust
    limit gives the mass (so the speed loop does not saturate and a short move does not
    run ahead of its braking profile into the last count), its rate is fed forward as
    mass times acceleration, and the commands are divided by the estimated thrust gain.

    Position loop P with the speed limit, speed loop PI with the thrust limit and
    conditional-integration anti-windup. The drives go off when the swing the cogging
    well would be left with, sqrt(error^2 + (speed / well_omega)^2), is below
    ``rest_tolerance``, and stay off within `HOLD_COUNTS` of the target.
    """
    error = target - position
    if not prop_on:
        return np.zeros(4), 0.0, False, 0.0
    if (holding and abs(error) < HOLD_COUNTS * resolution) or (
            math.hypot(error, speed / well_omega) < rest_tolerance):
        return np.zeros(4), 0.0, True, 0.0
    # P near the target; further out the speed from which braking at `braking` m/s^2
    # stops at the target (the P law alone would ask for more than the thrust limit)
    distance = abs(error)
    speed_ref = min(speed_limit, math.sqrt(2.0 * braking * distance),
                    max(position_gain * distance, math.sqrt(2.0 * final_braking * distance)))
    speed_ref = speed_ref if error >= 0.0 else -speed_ref
    rise = ramp_share * thrust_limit / mass * ts
    if speed_ref > ramp + rise and speed_ref > 0.0:
        speed_ref = max(ramp + rise, 0.0)
    elif speed_ref < ramp - rise and speed_ref < 0.0:
        speed_ref = min(ramp - rise, 0.0)
    speed_error = speed_ref - speed
    thrust = speed_gain * (speed_error + integral / speed_integral_time)
    thrust += thrust_feedforward * speed_ref + mass * (speed_ref - ramp) / ts
    if abs(thrust) > thrust_limit:
        thrust = thrust_limit if thrust > 0.0 else -thrust_limit
    else:
        integral += ts * speed_error
    return np.full(4, thrust * volts_per_newton / gain), integral, False, speed_ref


def feed_model(p: ControllerParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A and b of the sampled feed, state (x, v, a_d) in m, m/s, m/s^2 (a_d the unknown
    rest of the acceleration: model error) with a known acceleration held over the sample,
    and the constants of `known_acceleration`."""
    ts = p.Ts
    a = np.array([[1.0, ts, ts * ts / 2.0], [0.0, 1.0, ts], [0.0, 0.0, 1.0]])
    b = np.array([ts * ts / 2.0, ts, 0.0])
    r = p.rear_drive_ratio
    drives = np.array([2.0 * math.pi / p.electrical_period, p.rest_offset,
                       2.0 * (1.0 - r) * p.cogging_fundamental,
                       2.0 * (1.0 + r) * p.cogging_second_harmonic, p.drag_coefficient])
    return a, b, drives


def feed_process_noise(p: ControllerParameters) -> np.ndarray:
    """Covariance added per sample: white acceleration noise (thrust ripple) and a random
    walk of the disturbance acceleration."""
    ts = p.Ts
    g = np.array([[ts * ts / 2.0, 0.0], [ts, 0.0], [0.0, ts]])
    return g @ np.diag([p.feed_acceleration_noise ** 2, p.feed_disturbance_noise ** 2]) @ g.T


@kernel
def known_acceleration(x: float, v: float, thrust: float, mass: float, drives: np.ndarray,
                       gain: float, cogging: float) -> float:
    """Acceleration (m/s^2) of the mass (kg) by the commanded thrust times ``gain``, the
    cogging at position x times ``cogging`` and the iron-loss drag at speed v.

    ``drives`` = (wavenumber, rest offset, net cogging A1, net cogging A2, drag
    coefficient). The drive electronics switch at the sector edges, so the thrust per
    ampere is cos(psi) / (3/pi) of its mean, psi the angle within the sector (the same for
    front and rear drives, 180 deg apart); the net cogging of the four drives is
    -(A1 sin phi + A2 sin 2 phi) with phi = 0 at the rest positions.
    """
    wavenumber, offset, cog1, cog2, drag = drives
    phi = wavenumber * (x - offset)
    within = phi - SECTOR * np.floor(phi / SECTOR + 0.5)
    shaped = thrust * np.cos(within) * (np.pi / 3.0)
    return (gain * shaped - cogging * (cog1 * np.sin(phi) + cog2 * np.sin(2.0 * phi))
            - drag * v) / mass


@kernel
def acceleration_parts(x: float, thrust: float, mass: float, drives: np.ndarray
                       ) -> tuple[float, float]:
    """d(known acceleration)/d(gain) and /d(cogging scale) at position x (m/s^2)."""
    wavenumber, offset, cog1, cog2, _ = drives
    phi = wavenumber * (x - offset)
    within = phi - SECTOR * np.floor(phi / SECTOR + 0.5)
    shaped = thrust * np.cos(within) * (np.pi / 3.0)
    return shaped / mass, -(cog1 * np.sin(phi) + cog2 * np.sin(2.0 * phi)) / mass


@kernel
def cogging_well_omega(drives: np.ndarray, mass: float) -> float:
    """Natural angular frequency (rad/s) of the vehicle in a rest position's cogging well:
    stiffness (A1 + 2 A2) k of the net cogging at phi = 0 on the mass (kg)."""
    wavenumber, _, cog1, cog2, _ = drives
    return math.sqrt(max((cog1 + 2.0 * cog2) * wavenumber / mass, 1e-12))


@kernel
def feed_estimate(x_hat: np.ndarray, cov: np.ndarray, thrust: float, count: float,
                  previous: float, age: float, a: np.ndarray, b: np.ndarray,
                  process: np.ndarray,
                  mass: float, drives: np.ndarray, resolution: float, edge_variance: float,
                  ts: float) -> tuple[np.ndarray, np.ndarray]:
    """One sample of the feed's Kalman filter: prediction with the held thrust and the
    cogging, then correction with what the light barriers tell.

    - The count changed since the last sample: the newest edge, the boundary the vehicle
      crossed into this count, was passed ``age`` s ago (the capture timer), so
      x(t - age) = x - age v + age^2/2 x'' is that boundary.
    - No edge: the vehicle is still within this count. An estimate beyond the count's
      boundary is pulled back to it; inside, the count tells nothing new (its
      quantization is not noise: taken as white noise it would pull a slow vehicle to
      the middle of the count).
    """
    known = known_acceleration(x_hat[0], x_hat[1], thrust, mass, drives, x_hat[3], x_hat[4])
    dgain, dcog = acceleration_parts(x_hat[0], thrust, mass, drives)
    f = np.eye(N_FEED)
    f[:3, :3] = a
    f[:3, 3], f[:3, 4] = b * dgain, b * dcog
    x = x_hat.copy()
    x[:3] = a @ x_hat[:3] + b * known
    q = np.zeros((N_FEED, N_FEED))
    q[:3, :3] = process
    q[3, 3], q[4, 4] = GAIN_WALK * GAIN_WALK * ts, COGGING_WALK * COGGING_WALK * ts
    p = f @ cov @ f.T + q
    half = resolution / 2.0
    if count != previous and age <= ts * (1.0 + 1e-9):
        c = np.array([1.0, -age, age * age / 2.0, 0.0, 0.0])
        y = count - half * np.sign(count - previous) - age * age / 2.0 * known
        r = edge_variance
    elif abs(x[0] - count) > half:
        c = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        y = count + half * np.sign(x[0] - count)
        r = BOUNDARY_VARIANCE_COUNTS * resolution * resolution
    else:
        return x, p
    pc = p @ c
    k = pc / (c @ pc + r)
    x = x + k * (y - c @ x)
    x[3] = min(max(x[3], GAIN_RANGE[0]), GAIN_RANGE[1])
    x[4] = min(max(x[4], COGGING_RANGE[0]), COGGING_RANGE[1])
    ikc = np.eye(N_FEED) - np.outer(k, c)
    return x, ikc @ p @ ikc.T + r * np.outer(k, k)


#: the numbers `propulsion_sample` needs: one record (see `levitation.LAW_FIELDS`)
LAW_FIELDS = (
    ("a", (3, 3)), ("b", (3,)), ("process", (3, 3)), ("drives", (5,)),  # `feed_model`
    ("resolution", ()), ("edge_variance", ()), ("ts", ()), ("mass", ()),
    ("electrical_period", ()), ("rest_offset", ()), ("rest_tolerance", ()),
    ("speed_limit", ()), ("braking", ()), ("position_gain", ()), ("speed_gain", ()),
    ("speed_integral_time", ()), ("thrust_feedforward", ()), ("thrust_limit", ()),
    ("volts_per_newton", ()), ("final_braking", ()), ("speed_ramp_share", ()),
)
LAW_DTYPE = np.dtype([(name, np.float64, shape) for name, shape in LAW_FIELDS])


@kernel
def quantized_target(x_ref: float, period: float, offset: float) -> float:
    """The rest position (every ``period`` m from ``offset``) nearest to x_ref, m."""
    return offset + period * math.floor((x_ref - offset) / period + 0.5)


@kernel
def feed_mass(laws: np.ndarray, load: float) -> float:
    """The feed's mass (kg): the vehicle's plus the load (N) the levitation carries beyond
    its weight, kept within `MASS_RANGE` of the vehicle's."""
    vehicle = laws[0]["mass"]
    return min(max(vehicle + load / GRAVITY, MASS_RANGE[0] * vehicle), MASS_RANGE[1] * vehicle)


@kernel
def propulsion_command(laws: np.ndarray, position: float, speed: float, mass: float,
                       integral: float, target: float, holding: bool, x_ref: float,
                       prop_on: bool, u: np.ndarray, ramp: float, gain: float
                       ) -> tuple[float, float, float, bool, float]:
    """The drive commands (V, into ``u``) of this sample from the estimated position and
    speed: the rest position nearest to x_ref as the target (a new one switches the drives
    on), then `feed_commands` with the speed gain scaled to the mass (the same speed-loop
    bandwidth with a load). Returns (commanded thrust, speed integral, target, holding)."""
    law = laws[0]
    new_target = quantized_target(x_ref, law["electrical_period"], law["rest_offset"])
    if new_target != target:
        target, holding = new_target, False
    commands, integral, holding, ramp = feed_commands(
        position, speed, integral, target, holding, prop_on, law["resolution"],
        law["rest_tolerance"], cogging_well_omega(law["drives"], mass), law["speed_limit"],
        law["braking"], law["position_gain"], law["speed_gain"] * mass / law["mass"],
        law["speed_integral_time"], law["thrust_feedforward"], law["thrust_limit"], law["ts"],
        law["volts_per_newton"], law["final_braking"], law["speed_ramp_share"], ramp, mass,
        gain)
    u[:] = commands
    return commands[0] / law["volts_per_newton"], integral, target, holding, ramp


@kernel
def at_rest(x_hat: np.ndarray, cov: np.ndarray, target: float, tolerance: float,
            well_omega: float) -> tuple[np.ndarray, np.ndarray]:
    """The estimate of a vehicle the well holds in the target's count: at the
    target at rest, within the swing it was left with (``tolerance``); the disturbance,
    thrust gain and cogging scale as they were (nothing observes them there: the count's
    boundary, 5 mm away, would only teach them the model's own swing)."""
    x = x_hat.copy()
    x[0], x[1] = target, 0.0
    p = cov.copy()
    p[0, :] = 0.0
    p[:, 0] = 0.0
    p[1, :] = 0.0
    p[:, 1] = 0.0
    p[0, 0], p[1, 1] = tolerance * tolerance, (tolerance * well_omega) * (tolerance * well_omega)
    return x, p


@kernel
def propulsion_sample(laws: np.ndarray, x_hat: np.ndarray, cov: np.ndarray, thrust: float,
                      count: float, integral: float, target: float, holding: bool,
                      x_meas: float, edge_age: float, load: float, x_ref: float,
                      prop_on: bool, new_x_hat: np.ndarray, new_cov: np.ndarray,
                      u: np.ndarray, ramp: float
                      ) -> tuple[float, float, float, float, bool, float]:
    """One sample of the started feed with a valid count in one call: `feed_mass` and
    `feed_estimate` (what `PropulsionControl.estimate` does), then `propulsion_command`.
    The new estimate and covariance go into ``new_x_hat`` and ``new_cov`` (`at_rest` once
    the well holds the vehicle in the target's count); returns (mass, commanded thrust,
    speed integral, target, holding, speed reference)."""
    law = laws[0]
    mass = feed_mass(laws, load)
    x, p = feed_estimate(x_hat, cov, thrust, x_meas, count, edge_age, law["a"], law["b"],
                         law["process"], mass, law["drives"], law["resolution"],
                         law["edge_variance"], law["ts"])
    thrust, integral, target, holding, ramp = propulsion_command(
        laws, x[0], x[1], mass, integral, target, holding, x_ref, prop_on, u, ramp, x[3])
    if holding and abs(x_meas - target) < law["resolution"] / 2.0:
        x, p = at_rest(x, p, target, law["rest_tolerance"],
                       cogging_well_omega(law["drives"], mass))
    new_x_hat[:], new_cov[:] = x, p
    return mass, thrust, integral, target, holding, ramp


class PropulsionControl(RecordPart):
    """State and control law of the feed x.

    Parameters
    ----------
    p : ControllerParameters
    record : numpy.ndarray, optional
        Where the state is kept (`RecordPart.use_record`): the controller's record.
    """

    PREFIX = "propulsion."
    x_hat = RecordField(np.float64, (N_FEED,))  # x, v, a_d, gain, cogging
    cov = RecordField(np.float64, (N_FEED, N_FEED))
    count = RecordField(np.float64)  # m: the count of the last sample
    thrust = RecordField(np.float64)  # N: commanded in the last sample, held until this one
    integral = RecordField(np.float64)
    target = RecordField(np.float64)
    ramp = RecordField(np.float64)  # m/s: the speed reference of the last sample
    mass = RecordField(np.float64)  # kg: the vehicle and what it carries
    started = RecordField(np.bool_)
    holding = RecordField(np.bool_)

    def __init__(self, p: ControllerParameters, record: np.ndarray | None = None) -> None:
        self.use_record(record)
        self.p = p
        self.resolution = p.electrical_period / 6.0
        self.a, self.b, self.drives = feed_model(p)
        self.process = feed_process_noise(p)
        self.initial_cov = np.diag([self.resolution ** 2 / 12.0, INITIAL_SPEED_STD ** 2,
                                    INITIAL_DISTURBANCE_STD ** 2, GAIN_STD ** 2,
                                    COGGING_STD ** 2])
        thrust_constant = 3.0 / math.pi * p.thrust_constant * (2.0 + 2.0 * p.rear_drive_ratio)
        self.volts_per_newton = 1.0 / (thrust_constant * p.drive_turns * p.drive_converter_gain)
        self.laws = np.zeros(1, LAW_DTYPE)
        for name, value in dict(
                a=self.a, b=self.b, process=self.process, drives=self.drives,
                resolution=self.resolution, edge_variance=p.edge_position_noise ** 2, ts=p.Ts,
                mass=p.mass, electrical_period=p.electrical_period, rest_offset=p.rest_offset,
                rest_tolerance=p.rest_tolerance, speed_limit=p.speed_limit, braking=p.braking,
                position_gain=p.position_gain, speed_gain=p.speed_gain,
                speed_integral_time=p.speed_integral_time,
                thrust_feedforward=p.thrust_feedforward, thrust_limit=p.thrust_limit,
                volts_per_newton=self.volts_per_newton, final_braking=p.final_braking,
                speed_ramp_share=p.speed_ramp_share).items():
            self.laws[0][name] = value
        self.reset()

    def reset(self) -> None:
        self.clear()
        self.x_hat, self.cov = np.array([0.0, 0.0, 0.0, 1.0, 1.0]), self.initial_cov
        self.mass = self.p.mass

    @property
    def well_omega(self) -> float:
        return cogging_well_omega(self.drives, self.mass)

    def estimate(self, x_meas: float | None, edge_age: float = math.inf,
                 load: float = 0.0) -> None:
        """Kalman prediction, and correction by the count and the age of its newest edge
        (`feed_estimate`); prediction only while the measurement is invalid. ``load`` is
        the weight (N) the levitation carries beyond the vehicle's, the z disturbance
        force its estimator finds: the feed moves the payload too. The mass is kept within
        `MASS_RANGE` of the vehicle's, which bounds what a bad estimate can do."""
        p = self.p
        self.mass = feed_mass(self.laws, load)
        if not self.started:
            if x_meas is not None:
                self.x_hat, self.cov = np.array([x_meas, 0.0, 0.0, 1.0, 1.0]), self.initial_cov
                self.count, self.started = x_meas, True
            return
        count = self.count if x_meas is None else x_meas
        self.x_hat, self.cov = feed_estimate(
            self.x_hat, self.cov, self.thrust, count, self.count,
            math.inf if x_meas is None else edge_age, self.a, self.b, self.process, self.mass,
            self.drives, self.resolution, p.edge_position_noise ** 2, p.Ts)
        self.count = count

    def quantize(self, x_ref: float) -> float:
        """The 6 cm rest position nearest to x_ref."""
        return quantized_target(x_ref, self.p.electrical_period, self.p.rest_offset)

    def running_sample(self, x_meas: float, edge_age: float, load: float, x_ref: float,
                       prop_on: bool) -> np.ndarray | None:
        """`estimate` with a valid count and `step` in one compiled call
        (`propulsion_sample`) once started; None (nothing done) before."""
        if not self.started:
            return None
        x_hat, cov, u = np.empty(N_FEED), np.empty((N_FEED, N_FEED)), np.empty(4)
        (self.mass, self.thrust, self.integral, self.target, self.holding,
         self.ramp) = propulsion_sample(
            self.laws, self.x_hat, self.cov, self.thrust, self.count, self.integral,
            self.target, self.holding, x_meas, edge_age, load, x_ref, prop_on, x_hat, cov, u,
            self.ramp)
        self.x_hat, self.cov, self.count = x_hat, cov, x_meas
        return u

    def step(self, x_ref: float, prop_on: bool) -> tuple[np.ndarray, np.ndarray]:
        """Drive commands (V) and commutation advances (0) for this sample
        (`propulsion_command`)."""
        u = np.empty(4)
        self.thrust, self.integral, self.target, self.holding, self.ramp = propulsion_command(
            self.laws, float(self.x_hat[0]), float(self.x_hat[1]), self.mass,
            float(self.integral), self.target, bool(self.holding), float(x_ref),
            bool(prop_on), u, float(self.ramp), float(self.x_hat[3]))
        if self.holding and abs(self.count - self.target) < self.resolution / 2.0:
            self.x_hat, self.cov = at_rest(self.x_hat, self.cov, self.target,
                                           self.p.rest_tolerance, self.well_omega)
        return u, NO_ADVANCE
