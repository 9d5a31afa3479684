"""Parameter record of the controller: its design model and its tuning.

The design model is what the engineer believes the plant is (paper IV.A works on
the DOF-wise model eq. 20-22); a test keeps its defaults equal to the plant's
nominal values. Every field carries unit and source like the plant's record.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from maglev_interface import check_fields
from maglev_interface import param as field_with_bounds

from .errors import ControllerError


class ControllerParameterError(ControllerError):
    """A controller parameter is not finite or outside its range."""


def param(default: Any, unit: str, source: str, minimum: float | None = 0.0,
          exclusive: bool = True, maximum: float | None = None) -> Any:
    """`maglev_interface.param`, the lower bound 0 unless said otherwise (exclusive
    unless said otherwise, the upper one inclusive)."""
    return field_with_bounds(default, unit, source, minimum=minimum, exclusive=exclusive,
                             maximum=maximum)


DOFS = ("z", "alpha", "beta", "delta")


@dataclass(frozen=True)
class ControllerParameters:
    """Design model, sample time, levitation and propulsion tuning (SI units)."""

    # --- sampling ---
    Ts: float = param(1e-3, "s", "design: 0.5-1 ms; 0.1 ms works", maximum=0.1)
    delay_steps: int = param(
        0, "1", "design: extra samples between measurement and actuation. 0 for the "
        "Gauss-Seidel master (plant then controller), 1 for Jacobi masters such as libcosim",
        minimum=0, exclusive=False)

    # --- design model (defaults = plant nominal values) ---
    mass: float = param(100.0, "kg", "design model: vehicle mass (plant: 2 x 50 kg)", maximum=1e4)
    inertia_roll: float = param(38.0, "kg m^2", "design model: about x, both halves", maximum=1e4)
    inertia_pitch: float = param(13.0, "kg m^2", "design model: about y, both halves "
                                 "(2 x (2 + 50 x 0.3^2))", maximum=1e4)
    inertia_torsion: float = param(9.5, "kg m^2", "design model: (I_front + I_rear)/4 "
                                   "for the relative roll delta", maximum=1e4)
    torsion_stiffness: float = param(1.5e5, "N m/rad", "design model: frame torsion")
    torsion_damping: float = param(48.0, "N m s/rad", "design model: frame torsion",
                                   exclusive=False)
    eddy_damping: float = param(20.0, "N s/m", "design model: per magnet", exclusive=False)
    magnet_spacing_lateral: float = param(1.6, "m", "paper: eq. 13, a = 1.6 m", maximum=10.0)
    magnet_spacing_longitudinal: float = param(1.2, "m", "design model: plant geometry", maximum=10.0)
    nominal_gap: float = param(3e-3, "m", "paper: 3 mm operating gap (VI.A)", maximum=0.05)
    k_theta: float = param(0.16, "N/A", "design model: eq. 4, per magnet")
    k_d: float = param(-2 * 245.25 / 4.6e-3, "N/m", "design model: eq. 4, per magnet",
                       minimum=None)
    coil_turns: float = param(300.0, "1", "design model: N of eq. 10")
    converter_gain: float = param(1.0, "A/V", "design model: K of eq. 10")
    coil_time_constant: float = param(1e-3, "s", "design model: T of eq. 10", maximum=1.0)

    # --- levitation tuning (Riccati, then pole placement) ---
    lqr_position_scale: float = param(
        1e-3, "m", "design: Bryson scale of the gap deviation (1 mm of the 3 mm gap); "
        "angles use the gap motion at the corners")
    lqr_rate_bandwidth: float = param(
        30.0, "rad/s", "design: rate scale = position scale x this; weights the velocity so "
        "that the Riccati design separates two fast and two slow poles")
    lqr_integral_time: float = param(0.01, "s", "design: integral scale = position scale x "
                                     "this", maximum=10.0)
    lqr_voltage_scale: float = param(5.0, "V", "design: Bryson scale of the converter command")
    fast_omega: float = param(
        24.0, "rad/s", "design: dominant pair of z, alpha, beta; paper VI.A: 1 mm in about "
        "0.1 s: first reach at (pi - acos zeta)/(omega sqrt(1 - zeta^2)) = 0.10 s", maximum=1e3)
    fast_zeta: float = param(0.5, "1", "design: 16 % overshoot, the paper's ~15 % (VI.A)")
    torsion_time_constant: float = param(
        0.13, "s", "design: the deliberately slow torsion loop (IV.A); one slow real pole at "
        "-1/T on top of the frame's own stiffness: the control adds no dynamic stiffness, the "
        "step settles within 2 % after 3.9 T = 0.5 s (VI.A: about 0.5 s for 1 mrad)", maximum=10.0)
    torsion_lqr_integral_time: float = param(
        0.1, "s", "design: integral scale of the torsion's Riccati weights; slow enough that "
        "the integral is its slowest (real) pole", maximum=10.0)
    zero_power_omega: float = param(
        12.0, "rad/s", "design: dominant pair in zero-power mode (integral on the coil "
        "MMF); slower, since the gap floats", maximum=1e3)
    zero_power_zeta: float = param(0.7, "1", "design: zero-power mode")
    gap_noise_std: float = param(2e-6, "m", "design: gap sensor noise for the Kalman filter",
                                 exclusive=False)
    mmf_noise_std: float = param(1.0, "A", "design: coil MMF reading noise (3 mA x 300)")
    force_noise_std: float = param(
        5.0, "N", "design: Kalman process noise, unmodelled force per magnet (cross-coupling "
        "of the unbalanced mass, thrust, model error)")
    voltage_limit: float = param(10.0, "V", "design: converter command saturation", maximum=1e3)
    liftoff_rate: float = param(
        0.01, "m/s", "design: reference ramp after lev_on: 3 mm in 0.3 s, slow enough that "
        "the integrators never pull the vehicle into the rail")
    landing_voltage: float = param(
        -2.0, "V", "design: safe output after a persistent sensor fault; weakens the "
        "permanent magnets so the vehicle settles on its skids", minimum=None)
    fault_tolerance_samples: int = param(
        3, "1", "design: samples bridged by the estimator's prediction before landing",
        minimum=0, exclusive=False, maximum=1000)

    # --- propulsion (PI cascade, IV.B) ---
    electrical_period: float = param(0.06, "m", "paper: 6 cm, rest positions every 6 cm")
    rest_offset: float = param(0.0, "m", "design: position of a rest position in the "
                               "incremental frame", minimum=None)
    thrust_constant: float = param(0.06, "N/A", "design model: peak thrust per ampere-turn "
                                   "of a front drive")
    rear_drive_ratio: float = param(0.5, "1", "design model: thrust constant of the rear "
                                    "drives relative to the front ones, and of their cogging",
                                    maximum=1.0)
    cogging_fundamental: float = param(3.0, "N", "design model: cogging amplitude of a front "
                                       "drive at one electrical period", exclusive=False)
    cogging_second_harmonic: float = param(0.3, "N", "design model: cogging amplitude of a "
                                           "front drive at half the period", exclusive=False)
    drive_turns: float = param(100.0, "1", "design model: drive winding")
    drive_converter_gain: float = param(1.0, "A/V", "design model: drive converter")
    drive_time_constant: float = param(0.5e-3, "s", "design model: drive current loop", maximum=1.0)
    position_gain: float = param(3.0, "1/s", "design: position loop, P (half the speed "
                                 "loop's 6 rad/s)")
    speed_limit: float = param(1.0, "m/s", "design: feed speed of the positioning move", maximum=20.0)
    braking: float = param(0.5, "m/s^2", "design: deceleration the position loop plans for "
                           "(half the thrust limit's on the mass)")
    final_braking: float = param(
        0.1, "m/s^2", "design: deceleration of the last ~2 cm (the last count, 5 mm without "
        "an edge, crossed in about 0.3 s instead of the position loop's creep of over a second)")
    speed_ramp_share: float = param(
        0.8, "1", "design: the speed reference rises at this share of the thrust limit's "
        "acceleration of the feed's mass (the speed loop stays out of saturation)", maximum=1.0)
    speed_gain: float = param(600.0, "N s/m", "design: speed loop P (6 rad/s on 100 kg; "
                              "scaled with the feed's estimated mass)")
    speed_integral_time: float = param(0.3, "s", "design: speed loop I", maximum=100.0)
    thrust_limit: float = param(100.0, "N", "design: 4 drives x 25 N")
    rest_tolerance: float = param(
        0.15e-3, "m", "design: the drives are switched off, and the cogging holds the vehicle, "
        "when the swing it would be left with in the rest position's well is below this",
        maximum=0.03)
    feed_acceleration_noise: float = param(
        0.05, "m/s^2", "design: process noise of the speed estimator (Kalman filter on the 1 cm "
        "counts); lower is smoother, higher follows faster")
    edge_position_noise: float = param(
        0.1e-3, "m", "design: standard deviation of an edge of the incremental position "
        "(edge positions of the flux guides, capture timing)")
    feed_disturbance_noise: float = param(
        0.1, "m/s^3", "design: random walk of the speed estimator's disturbance acceleration "
        "(load, model error); lower is smoother, higher follows faster")
    drag_coefficient: float = param(5.0, "N s/m", "design model: iron-loss drag per speed "
                                    "(500 W at 10 m/s, VI.B)", exclusive=False)
    thrust_feedforward: float = param(
        0.0, "N s/m", "design: speed feedforward of the drag (5 N s/m for the iron losses)",
        exclusive=False)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise `ControllerParameterError` naming the first bad field."""
        check_fields(self, ControllerParameterError)
        if self.delay_steps not in (0, 1):
            raise ControllerParameterError(f"delay_steps must be 0 or 1, got {self.delay_steps}")
        if self.k_d >= 0:
            raise ControllerParameterError(f"k_d must be negative (magnets attract), got {self.k_d}")
        for name in ("fast_zeta", "zero_power_zeta"):
            if not 0 < getattr(self, name) < 1:
                raise ControllerParameterError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        if self.landing_voltage > 0:
            raise ControllerParameterError(
                f"landing_voltage must be <= 0 V (it must weaken the magnets), got {self.landing_voltage}")

    def replace(self, **changes: Any) -> "ControllerParameters":
        """Copy with some fields changed; unknown names raise `ControllerParameterError`."""
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ControllerParameterError(f"unknown controller parameter(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

