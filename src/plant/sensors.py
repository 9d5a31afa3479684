"""Sensors: eddy-current gap sensors, optical incremental position, light barriers.

Gap sensors sit at the magnets (Fig. 2). The rails are assembled from pieces of
``rail_joint_pitch``; over a joint the eddy-current response is discontinuous and
the sensor reads a larger gap, modelled as a Gaussian bump of
``joint_error_amplitude`` and ``joint_error_width`` (VI.A, Fig. 8b). Noise is
white, Gaussian, drawn per sample from a generator seeded by ``sensor_seed``.
The incremental position counts the 60 deg sectors of drive 1 (IV.B): 1 cm
steps, switching halfway between rest positions. Its electronics time-stamp
every count edge (a capture timer, as motor controllers have): `x_edge_age` is
the time since the newest edge. The sectors themselves come from `drives.sector`.
"""
from __future__ import annotations

import numpy as np

from .compiled import kernel
from .parameters import PlantParameters
from .transforms import corner_positions


@kernel
def joint_error_at(track_position: np.ndarray, offset: float, pitch: float, amplitude: float,
                   width: float) -> np.ndarray:
    """Reading error at rail-track positions (m) from the nearest rail joint, m."""
    phase = np.mod(track_position - offset, pitch)
    distance = np.minimum(phase, pitch - phase)
    relative = distance / width  # (kernels write products: `test_compiled.py`)
    return amplitude * np.exp(-(relative * relative))


@kernel
def counted_position(x_drive1: float, resolution: float) -> float:
    """Optical incremental position from drive 1's x displacement (`resolution` steps), m."""
    return resolution * np.floor(x_drive1 / resolution + 0.5)


#: points at which a step's path of drive 1 is checked for count edges (cubic Hermite)
EDGE_SEARCH_POINTS = 32


@kernel
def last_edge_age(x0: float, v0: float, x1: float, v1: float, dt: float, resolution: float,
                  age: float) -> float:
    """Time since the newest count edge at the end of a step of ``dt`` s, s.

    Drive 1 moves from (x0, v0) to (x1, v1) (m, m/s); between them its path is the cubic
    Hermite interpolant, exact to the jerk of the step. The newest edge is where the path
    last entered the final count: found on `EDGE_SEARCH_POINTS` points, then by bisection
    to 1e-12 of the step. Without an edge in the step the age grows by ``dt``.
    """
    final = np.floor(x1 / resolution + 0.5)
    d0, d1 = v0 * dt, v1 * dt

    def count_at(tau: float) -> float:
        rest = 1.0 - tau
        h00 = (1.0 + 2.0 * tau) * (rest * rest)
        h10 = tau * (rest * rest)
        h01 = tau * tau * (3.0 - 2.0 * tau)
        h11 = tau * tau * (tau - 1.0)
        return np.floor((h00 * x0 + h10 * d0 + h01 * x1 + h11 * d1) / resolution + 0.5)

    outside = -1
    for j in range(EDGE_SEARCH_POINTS - 1, -1, -1):
        if count_at(j / EDGE_SEARCH_POINTS) != final:
            outside = j
            break
    if outside < 0:
        return age + dt
    low, high = outside / EDGE_SEARCH_POINTS, (outside + 1.0) / EDGE_SEARCH_POINTS
    while high - low > 1e-12:
        middle = 0.5 * (low + high)
        if count_at(middle) != final:
            low = middle
        else:
            high = middle
    return (1.0 - high) * dt


#: noise samples drawn from the generator at a time (one call per this many steps instead
#: of one per step); the samples, and so the readings, are the same as one draw per step
NOISE_BLOCK = 256


class GapSensors:
    """The four gap sensors; ``read`` draws one noise sample per sensor."""

    def __init__(self, p: PlantParameters) -> None:
        self.p = p
        self.track_offset = corner_positions(p)[:, 0]  # sensor x relative to the vehicle
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence from ``sensor_seed``."""
        self.rng = np.random.default_rng(self.p.sensor_seed)
        self._block = np.zeros((0, 4))  # samples drawn ahead, the next at row `_used`
        self._block_start = self.rng.bit_generator.state  # the generator before the block
        self._used = 0

    def noise_state(self) -> np.ndarray:
        """Where the noise sequence stands, as eleven integers: the generator's state
        (PCG64: 128-bit state and increment, buffered word) before the samples drawn
        ahead, each below 2**32, and how many of those samples were used."""
        ahead = self._used < len(self._block)  # samples drawn and not yet used
        st = self._block_start if ahead else self.rng.bit_generator.state
        used = self._used if ahead else 0
        words = [(st["state"][key] >> (32 * k)) & 0xFFFFFFFF
                 for key in ("state", "inc") for k in range(4)]
        return np.array(words + [st["has_uint32"], st["uinteger"], used], dtype=np.int64)

    def set_noise_state(self, words: np.ndarray) -> None:
        """Continue the noise sequence from `noise_state` (any integers are taken: each
        generator word modulo 2**32, the count of used samples clipped to the block)."""
        w = [int(v) & 0xFFFFFFFF for v in words[:10]]
        state = sum(w[k] << (32 * k) for k in range(4))
        inc = sum(w[4 + k] << (32 * k) for k in range(4))
        self.rng.bit_generator.state = {"bit_generator": "PCG64",
                                        "state": {"state": state, "inc": inc},
                                        "has_uint32": w[8] & 1, "uinteger": w[9]}
        self._block, self._used = np.zeros((0, 4)), 0
        self._block_start = self.rng.bit_generator.state
        used = min(max(int(words[10]), 0), NOISE_BLOCK)
        if used and self.p.gap_noise_std > 0.0:
            self._draw()
            self._used = used

    def _draw(self) -> None:
        self._block_start = self.rng.bit_generator.state
        self._block = self.p.gap_noise_std * self.rng.standard_normal((NOISE_BLOCK, 4))
        self._used = 0

    def joint_error(self, track_position: np.ndarray) -> np.ndarray:
        """Reading error at rail-track positions (m) from the nearest rail joint, m."""
        p = self.p
        return joint_error_at(np.asarray(track_position, dtype=float), p.rail_joint_offset,
                              p.rail_joint_pitch, p.joint_error_amplitude, p.joint_error_width)

    def upcoming(self) -> np.ndarray:
        """The next noise sample per sensor without using it up, m (zeros without noise)."""
        if not self.p.gap_noise_std > 0.0:
            return np.zeros(4)
        if self._used == len(self._block):
            self._draw()
        return self._block[self._used]

    def ahead(self) -> tuple[np.ndarray, int] | None:
        """The samples drawn ahead and the row of the next, or None without noise."""
        return (self._block, self._used) if self.p.gap_noise_std > 0.0 else None

    def consume(self) -> None:
        """Use up the `upcoming` sample."""
        if self._used < len(self._block):
            self._used += 1

    def used_ahead(self, used: int) -> None:
        """Take the samples drawn ahead as used up to row ``used`` (by steps taken
        elsewhere: the FMU's compiled step reads them from `ahead`)."""
        self._used = min(max(used, self._used), len(self._block))

    def noise(self) -> np.ndarray:
        """One noise sample per sensor, m (zeros without noise)."""
        sample = self.upcoming()
        self.consume()
        return sample

    def read(self, gap: np.ndarray, x_displacement: np.ndarray) -> np.ndarray:
        """Readings (m, never negative) for true gaps and the magnets' x displacements."""
        reading = gap + self.joint_error(self.track_offset + x_displacement)
        return np.maximum(reading + self.noise(), 0.0)


def incremental_position(p: PlantParameters, x_drive1: float) -> float:
    """Optical incremental position from drive 1's x displacement, 1 cm steps, m."""
    return float(counted_position(float(x_drive1), p.position_resolution))
