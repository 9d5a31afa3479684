"""Parameter record of the conveyor vehicle plant.

Every field carries its unit and its source in the dataclass metadata: ``paper``
(the paper, "Mathematical Description and Control Design for the Simultaneous
Levitation and Propulsion of a Conveyor Vehicle", section given) or ``estimate: <reasoning>``.
Derived quantities (``k_d``, the equivalent permanent-magnet MMF, ...) are
properties, so that the linear magnet model (eq. 5) and the nonlinear
reluctance law always share one operating point.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from maglev_interface import check_fields, param

from .errors import PlantError

GRAVITY = 9.81  # m/s^2, standard gravity


class ParameterError(PlantError):
    """A plant parameter is missing, not finite or outside its physical range."""


#: the magnet force laws (the FMU's Integer magnet_model is the index)
MAGNET_MODELS = ("linear", "nonlinear")


@dataclass(frozen=True)
class PlantParameters:
    """Physical data of the vehicle, its magnets, drives, sensors and losses (SI units)."""

    # --- geometry (origin: centre of the magnet rectangle, in the magnet plane;
    #     x forward, y to the right, z down, i.e. in the gap-opening direction) ---
    magnet_spacing_lateral: float = param(
        1.6, "m", "paper: eq. 13 with 'a 1 mrad torsion step moves each gap by 0.4 mm' "
        "(VI.A): each gap moves a/4 per rad, so a = 4 * 0.4 mm / 1 mrad = 1.6 m",
        minimum=0.0, maximum=10.0)
    magnet_spacing_longitudinal: float = param(
        1.2, "m", "estimate: H-frame sized for a large suitcase (platform ~1.2 m long)",
        minimum=0.0, maximum=10.0)
    drive_height: float = param(
        0.04, "m", "estimate: the drives sit below the magnets (Fig. 2); z is positive down",
        minimum=-1.0, exclusive=False, maximum=1.0)
    platform_height: float = param(
        -0.06, "m", "estimate: loading plate on top of the carrier, above the magnet plane",
        minimum=-1.0, exclusive=False, maximum=1.0)

    # --- two-body mechanics (front and rear half of the H-frame) ---
    body_mass: float = param(
        50.0, "kg", "estimate: each half of a 100 kg vehicle (the zero-power point of 4 x ~250 N, "
                    "see magnet_force_nominal)",
        minimum=0.0, maximum=1e4)
    body_cog_distance: float = param(
        0.3, "m", "estimate: centre of gravity of each half midway between axle and centre",
        minimum=0.0, exclusive=False)
    cog_offset_x: float = param(
        0.02, "m", "estimate: unbalanced mass distribution (VI.A); 2 cm forward (the "
        "paper blames it for the z overshoot; here the overshoot is the same without it)",
        minimum=None)
    cog_offset_y: float = param(
        0.015, "m", "estimate: unbalanced mass distribution (VI.A); 1.5 cm to the right",
        minimum=None)
    body_inertia_roll: float = param(
        19.0, "kg m^2", "estimate: two 10 kg heads at +-0.8 m plus 30 kg of frame and plate "
        "over 1.6 m width, per half", minimum=0.0, maximum=1e4)
    body_inertia_pitch: float = param(
        2.0, "kg m^2", "estimate: 50 kg over a 0.6 m long half, about its own centre",
        minimum=0.0, maximum=1e4)
    body_inertia_yaw: float = param(
        21.0, "kg m^2", "estimate: roll plus pitch inertia of a flat half", minimum=0.0, maximum=1e4)
    torsion_stiffness: float = param(
        1.5e5, "N m/rad", "estimate: aluminium H-frame with plate; stiffer than the magnets' "
        "negative torsion stiffness (a^2/4 * abs(k_d) = 6.8e4), so torsion is open-loop stable "
        "and its control can be slow as in IV.A", minimum=0.0)
    torsion_damping: float = param(
        48.0, "N m s/rad", "estimate: 2 % structural damping of the torsion mode",
        minimum=0.0, exclusive=False)

    # --- hybrid levitation magnets (eq. 3-10) ---
    nominal_gap: float = param(3e-3, "m", "paper: nominal air gap 3 mm (VI.A)", minimum=0.0, maximum=0.05)
    magnet_force_nominal: float = param(
        245.25, "N", "estimate: permanent magnets sized so that 100 kg float at 3 mm with "
        "zero coil current (zero-power point, VI.B): 100 kg * g / 4", minimum=0.0)
    pm_equivalent_gap: float = param(
        1.6e-3, "m", "estimate: NdFeB magnet height / mu_r, so k_d = -2 F0/(d0 + d_pm) "
        "= -1.07e5 N/m per magnet", minimum=0.0, maximum=0.05)
    k_theta: float = param(
        0.16, "N/A", "estimate: force per ampere-turn at the operating point "
        "(dF/dTheta, eq. 4)", minimum=0.0)
    coil_turns: float = param(300.0, "1", "estimate: two coils per U-core", minimum=0.0)
    converter_gain: float = param(1.0, "A/V", "estimate: K of eq. 10", minimum=0.0)
    coil_time_constant: float = param(
        1e-3, "s", "estimate: current-controlled converter, T of eq. 10", minimum=0.0, maximum=1.0)
    converter_command_limit: float = param(
        10.0, "V", "estimate: +-10 V analog command range of an industrial current converter; "
        "with K = 1 A/V the coil current saturates at 10 A (lift-off from the skids needs "
        "about 1.6 A)", minimum=0.0, maximum=1e3)
    coil_resistance: float = param(1.3, "ohm", "estimate: both coils of one magnet",
                                   minimum=0.0)
    magnet_eddy_damping: float = param(
        20.0, "N s/m", "estimate: eddy currents the vertical motion induces in the rail, "
        "per magnet", minimum=0.0, exclusive=False)
    lateral_stiffness: float = param(
        2.0e4, "N/m", "estimate: reluctance centring of a U-magnet ~ F0/(4 d0), per magnet",
        minimum=0.0)
    lateral_damping: float = param(20.0, "N s/m", "estimate: eddy currents, per magnet",
                                   minimum=0.0, exclusive=False)
    magnet_model: str = param(
        "linear", "-", "paper: 'linear' is eq. 5; 'nonlinear' is the reluctance law "
        "F = k (Theta_pm + Theta)^2 / (d + d_pm)^2 with the same linearization",
        choices=MAGNET_MODELS)

    # --- homopolar linear drives (eq. 11) ---
    electrical_period: float = param(
        0.06, "m", "paper: 6 cm between stable rest positions; a 1 cm sensor step is "
        "60 deg electrical (II, IV.B)", minimum=0.0)
    drive_turns: float = param(100.0, "1", "estimate", minimum=0.0)
    drive_converter_gain: float = param(1.0, "A/V", "estimate: current-controlled converter",
                                        minimum=0.0)
    drive_time_constant: float = param(
        0.5e-3, "s", "estimate: 'similar description as the hybrid magnet' (III.B)",
        minimum=0.0, maximum=1.0)
    drive_command_limit: float = param(
        10.0, "V", "estimate: +-10 V command range as for the magnets' converters; 10 A at "
        "1 A/V is twice the ~5 A of the rated 30 N per drive", minimum=0.0, maximum=1e3)
    thrust_constant: float = param(
        0.06, "N/A", "estimate: peak thrust per ampere-turn of one drive (6 N/A at 100 "
        "turns), so ~30 N rated thrust per drive", minimum=0.0)
    drive_phase_resistance: float = param(
        0.3, "ohm", "estimate: the paper's 20 W drive copper loss at 50 N (VI.B) as ideal "
        "six-step: equal currents in the four drives, two phases conducting, the rear drives "
        "at rear_drive_ratio: 2 R I^2 x 4 = 20.3 W",
        minimum=0.0, exclusive=False)
    cogging_fundamental: float = param(
        3.0, "N", "estimate: ~10 % of rated thrust (Fig. 6), amplitude at one electrical "
        "period", minimum=0.0, exclusive=False)
    cogging_second_harmonic: float = param(
        0.3, "N", "estimate: 10 % of the fundamental", minimum=0.0, exclusive=False)
    rear_drive_ratio: float = param(
        0.5, "1", "estimate: thrust constant and cogging of the rear drives relative to the "
        "front ones. The paper keeps one stable rest position every 6 cm despite the 180 deg "
        "shift (IV.B), so the front and rear cogging fundamentals cannot cancel (a ratio "
        "below 0.67 leaves no rest position half-way); taken as a larger air gap of the "
        "rear drives, which scales thrust and cogging alike (both are the permeance "
        "variation times the magnets' MMF, see src/plant/README.md)",
        minimum=0.0, exclusive=False, maximum=1.0)
    rear_drive_shift: float = param(math.pi, "rad", "paper: rear motors 180 deg electrical "
                                    "shifted (IV.B)", minimum=None)

    # --- mechanical limits ---
    skid_gap: float = param(
        6e-3, "m", "estimate: landing skids leave 3 mm travel below the operating point",
        minimum=0.0, maximum=0.05)
    contact_stiffness: float = param(
        5e7, "N/m", "estimate: stiff glide pad per corner; 40 um deflection under the 2 kN "
        "a magnet pulls at zero gap", minimum=0.0)
    contact_damping_ratio: float = param(
        0.3, "1", "estimate: restitution 0.37 on the lightest corner mode, 0.59 when the "
        "whole vehicle meets the rail level", minimum=0.0, exclusive=False, maximum=10.0)

    # --- sensors ---
    gap_noise_std: float = param(
        2e-6, "m", "estimate: eddy-current sensor noise", minimum=0.0, exclusive=False)
    rail_joint_pitch: float = param(
        0.5, "m", "estimate: rails assembled from short pieces (VI.A)", minimum=0.0)
    rail_joint_offset: float = param(
        0.25, "m", "estimate: first joint ahead of the start position", minimum=None)
    joint_error_amplitude: float = param(
        0.15e-3, "m", "estimate: eddy-current sensor reads a larger gap over a joint "
        "(Fig. 8b)", minimum=None)
    joint_error_width: float = param(
        4e-3, "m", "estimate: sensor spot size", minimum=0.0)
    sensor_seed: int = param(0, "1", "estimate: seed of the gap-sensor noise", minimum=0,
                             exclusive=False, maximum=2 ** 31 - 1)

    # --- losses (VI.B) ---
    iron_loss_magnets_ref: float = param(200.0, "W", "paper: 200 W at 10 m/s (VI.B.1)",
                                         minimum=0.0, exclusive=False)
    iron_loss_drives_ref: float = param(300.0, "W", "paper: 300 W at 10 m/s (VI.B.2)",
                                        minimum=0.0, exclusive=False)
    iron_loss_ref_speed: float = param(10.0, "m/s", "paper: reference speed (VI.B)",
                                       minimum=0.0, maximum=100.0)
    electronics_power: float = param(
        30.0, "W", "paper: static levitation electronics (VI.B.1)", minimum=0.0,
        exclusive=False)
    periphery_power: float = param(130.0, "W", "paper: electronic periphery (VI.B)",
                                   minimum=0.0, exclusive=False)

    gravity: float = param(GRAVITY, "m/s^2", "standard gravity", minimum=0.0, maximum=100.0)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise `ParameterError` naming the first field that is not finite or out of range."""
        check_fields(self, ParameterError)
        if self.skid_gap <= self.nominal_gap:
            raise ParameterError(f"skid_gap ({self.skid_gap} m) must exceed nominal_gap "
                                 f"({self.nominal_gap} m)")

    def replace(self, **changes: Any) -> "PlantParameters":
        """Copy with some fields changed; unknown names raise `ParameterError`."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ParameterError(f"unknown plant parameter(s): {', '.join(unknown)}")
        return dataclasses.replace(self, **changes)

    # --- derived quantities (one operating point for eq. 5 and the reluctance law) ---
    @property
    def vehicle_mass(self) -> float:
        """Mass of the empty vehicle, kg."""
        return 2.0 * self.body_mass

    @property
    def position_resolution(self) -> float:
        """Resolution of the optical incremental position, m: one 60 deg sector (IV.B)."""
        return self.electrical_period / 6.0

    @property
    def k_d(self) -> float:
        """dF/dd of one magnet at the operating point, N/m (eq. 4); negative."""
        return -2.0 * self.magnet_force_nominal / (self.nominal_gap + self.pm_equivalent_gap)

    @property
    def pm_mmf(self) -> float:
        """Equivalent MMF of the permanent magnets, A (from dF/dTheta = 2 F0 / Theta_pm)."""
        return 2.0 * self.magnet_force_nominal / self.k_theta

    @property
    def reluctance_constant(self) -> float:
        """k of F = k (Theta_pm + Theta)^2 / (d + d_pm)^2, N m^2/A^2."""
        return (self.magnet_force_nominal * (self.nominal_gap + self.pm_equivalent_gap) ** 2
                / self.pm_mmf ** 2)


def describe(params: PlantParameters) -> list[tuple[str, Any, str, str]]:
    """(name, value, unit, source) for every field: the parameter table of the README."""
    return [(f.name, getattr(params, f.name), f.metadata["unit"], f.metadata["source"])
            for f in dataclasses.fields(params)]


def parameter_table(params: PlantParameters | None = None) -> str:
    """The Markdown parameter table of src/plant/README.md."""
    rows = ["| parameter | value | unit | source |", "|---|---|---|---|"]
    for name, value, unit, source in describe(params or PlantParameters()):
        shown = value if isinstance(value, str) else f"{value:g}"
        rows.append(f"| `{name}` | {shown} | {unit} | {source} |")
    return "\n".join(rows)
