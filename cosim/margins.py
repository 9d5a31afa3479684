"""Stability margins of a loop gain L(j omega) given on a grid of frequencies: measured
(`cosim.loops`) or predicted by the design model (`cosim.design`), by one rule.

With the loop broken at the plant input and u = c + d, L = -C/U (the two-signal
method), so the closed loop is 1 / (1 + L):

- gain crossover: |L| = 1; phase margin = 180 deg + arg L there (the worst crossing);
- phase crossover: arg L = -180 deg (mod 360); gain margin = -20 log10 |L| there, one
  per crossing (an open-loop unstable plant, like a levitation magnet, has a lower
  margin, negative in dB: the gain may fall by that much; and an upper one);
- delay margin = phase margin (rad) / crossover frequency (rad/s);
- modulus margin = min |1 + L| over the grid (the distance of the Nyquist curve to -1).

Between grid points log |L| and the unwrapped phase are interpolated linearly in log f.
Definitions as in K. J. Astrom, R. M. Murray, "Feedback Systems", 2nd ed., Princeton 2021,
sec. 10.3 (gain, phase and delay margins; the modulus margin as the inverse of the peak
sensitivity).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import UsageError


class MarginError(UsageError):
    """The response cannot give margins: too few points, not finite, frequencies not
    increasing."""


@dataclass(frozen=True)
class Margins:
    """Margins of one loop (see the module docstring); nan where the loop has no such
    crossing on the grid."""

    crossover_hz: float  # gain crossover of the worst phase margin
    phase_margin_deg: float
    delay_margin_s: float
    gain_margins_db: tuple[float, ...]  # one per phase crossover, in frequency order
    phase_crossovers_hz: tuple[float, ...]
    modulus_margin: float  # min |1 + L|
    modulus_hz: float  # where it is smallest

    @property
    def gain_margin_db(self) -> float:
        """The gain margin nearest to 0 dB (nan without a phase crossover)."""
        if not self.gain_margins_db:
            return math.nan
        return min(self.gain_margins_db, key=abs)

    @property
    def lower_gain_margin_db(self) -> float:
        """The gain reduction (dB, negative) nearest to 0 that destabilizes an open-loop
        unstable loop (nan if there is none)."""
        return max((g for g in self.gain_margins_db if g < 0), default=math.nan)

    @property
    def upper_gain_margin_db(self) -> float:
        """The gain increase (dB, positive) nearest to 0 that destabilizes the loop (nan
        if there is none)."""
        return min((g for g in self.gain_margins_db if g > 0), default=math.nan)

    def as_dict(self) -> dict[str, float | list[float]]:
        return {"crossover_hz": self.crossover_hz, "phase_margin_deg": self.phase_margin_deg,
                "delay_margin_s": self.delay_margin_s, "gain_margin_db": self.gain_margin_db,
                "lower_gain_margin_db": self.lower_gain_margin_db,
                "upper_gain_margin_db": self.upper_gain_margin_db,
                "gain_margins_db": list(self.gain_margins_db),
                "phase_crossovers_hz": list(self.phase_crossovers_hz),
                "modulus_margin": self.modulus_margin, "modulus_hz": self.modulus_hz}


def _crossings(log_f: np.ndarray, values: np.ndarray, level: float
               ) -> list[tuple[int, float]]:
    """(interval index k, interpolated log f) where ``values`` crosses ``level`` between
    grid points k and k + 1."""
    shifted = values - level
    out = []
    for k in np.flatnonzero(np.signbit(shifted[:-1]) != np.signbit(shifted[1:])):
        w = shifted[k] / (shifted[k] - shifted[k + 1])
        out.append((int(k), log_f[k] + w * (log_f[k + 1] - log_f[k])))
    return out


def _at(log_f: np.ndarray, values: np.ndarray, where: float) -> float:
    return float(np.interp(where, log_f, values))


def margins(frequency_hz: np.ndarray, loop: np.ndarray) -> Margins:
    """The margins of the loop gain ``loop`` (complex) at ``frequency_hz`` (increasing)."""
    f = np.asarray(frequency_hz, dtype=float)
    L = np.asarray(loop, dtype=complex)
    if f.ndim != 1 or f.shape != L.shape or len(f) < 2:
        raise MarginError(f"margins need one loop value per frequency, at least two "
                          f"(got {f.shape} frequencies, {L.shape} values)")
    if not (np.isfinite(f).all() and np.isfinite(L).all()) or (L == 0).any():
        raise MarginError("margins need finite, nonzero loop values at finite frequencies")
    if not (f[0] > 0 and (np.diff(f) > 0).all()):
        raise MarginError("margins need positive, strictly increasing frequencies")
    log_f, gain = np.log10(f), 20 * np.log10(np.abs(L))
    phase = np.degrees(np.unwrap(np.angle(L)))
    pm, wc = math.nan, math.nan
    for _, at in _crossings(log_f, gain, 0.0):
        candidate = (_at(log_f, phase, at) + 180.0 + 180.0) % 360.0 - 180.0
        if math.isnan(pm) or abs(candidate) < abs(pm):
            pm, wc = candidate, 10 ** at
    gms, pcs = [], []
    for n in range(math.floor(phase.min() / 360.0) - 1, math.ceil(phase.max() / 360.0) + 1):
        for _, at in _crossings(log_f, phase, -180.0 + 360.0 * n):
            gms.append(-_at(log_f, gain, at))
            pcs.append(10 ** at)
    order = np.argsort(pcs)
    distance = np.abs(1 + L)
    k = int(np.argmin(distance))
    return Margins(
        crossover_hz=float(wc), phase_margin_deg=float(pm),
        delay_margin_s=(float(math.radians(pm) / (2 * math.pi * wc)) if not math.isnan(pm)
                        else math.nan),
        gain_margins_db=tuple(float(gms[i]) for i in order),
        phase_crossovers_hz=tuple(float(pcs[i]) for i in order),
        modulus_margin=float(distance[k]), modulus_hz=float(f[k]))
