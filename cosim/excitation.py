"""A master part that excites a closed loop at its summing point: a periodic multisine
d added to what connections pass to a plant's inputs (u = c + into d), the passed
values c recorded at every communication step (`Excitation`).

A multisine over whole periods with Schroeder phases (a flat spectrum at a low crest
factor: phi_k = -pi k (k - 1) / K, M. R. Schroeder, "Synthesis of low-peak-factor signals
and binary sequences with low autocorrelation", IEEE Trans. Inf. Theory 16 (1970)) leaks
nothing into the lines between its own, so one period's FFT gives the response at each
excited line; averaging several periods takes out noise (R. Pintelon, J. Schoukens,
"System Identification: A Frequency Domain Approach", 2nd ed., Wiley 2012, ch. 2-3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .observers import Observer, RunView
from .wiring import ConfigurationError


@dataclass(frozen=True)
class Multisine:
    """Cosines at the harmonics ``lines`` of 1/``period`` with Schroeder phases and the
    ``amplitudes`` (in the unit of the excited inputs), from ``start`` (s) on; zero
    before."""

    period: float  # s
    lines: tuple[int, ...]  # harmonic numbers, increasing
    amplitudes: tuple[float, ...]  # per line
    start: float  # s

    @classmethod
    def log_spaced(cls, period: float, band: tuple[float, float], per_decade: float,
                   amplitude: float, start: float, step: float,
                   rise_above: float | None = None) -> "Multisine":
        """Lines spread evenly in log frequency over ``band`` (Hz), about ``per_decade``
        of them a decade (every harmonic where they are denser than 1/period); the period
        a whole number of communication steps ``step`` (s), the band below Nyquist. Each
        line has ``amplitude``; with ``rise_above`` (Hz) the amplitude grows in proportion
        to the frequency above it (where a loop's gain falls, its plant barely moves and
        noise would hide a flat excitation)."""
        samples = period / step
        if not (math.isfinite(samples) and samples >= 4 and abs(samples - round(samples))
                < 1e-9 * samples):
            raise ConfigurationError(f"excitation period {period!r} s must be a whole number "
                                     f"(at least 4) of communication steps of {step!r} s")
        low, high = band
        nyquist = 0.5 / step
        if not (math.isfinite(low) and math.isfinite(high) and 1 / period <= low < high
                < nyquist):
            raise ConfigurationError(f"excitation band {low:g}-{high:g} Hz must lie within "
                                     f"1/period = {1 / period:g} Hz and the Nyquist frequency "
                                     f"{nyquist:g} Hz")
        if not (math.isfinite(amplitude) and amplitude > 0 and math.isfinite(per_decade)
                and per_decade > 0):
            raise ConfigurationError(f"excitation amplitude {amplitude!r} and lines per "
                                     f"decade {per_decade!r} must be positive numbers")
        count = max(2, math.ceil(per_decade * math.log10(high / low)) + 1)
        harmonics = np.unique(np.round(np.geomspace(low * period, high * period, count)))
        if rise_above is not None and not (math.isfinite(rise_above) and rise_above > 0):
            raise ConfigurationError(f"excitation rise_above {rise_above!r} Hz must be a "
                                     f"positive number")
        weights = (np.ones(len(harmonics)) if rise_above is None
                   else np.maximum(1.0, harmonics / period / rise_above))
        return cls(period, tuple(int(h) for h in harmonics),
                   tuple(float(amplitude * w) for w in weights), start)

    @property
    def rms(self) -> float:
        """The signal's rms over a period."""
        return math.sqrt(0.5 * sum(a * a for a in self.amplitudes))

    @property
    def frequencies(self) -> np.ndarray:
        """The excited frequencies, Hz."""
        return np.array(self.lines) / self.period

    def values(self, time: np.ndarray) -> np.ndarray:
        """The signal at ``time`` (s)."""
        k = np.arange(1, len(self.lines) + 1)
        phases = -np.pi * k * (k - 1) / len(self.lines)
        tau = np.asarray(time, dtype=float) - self.start
        out = np.zeros_like(tau)
        for line, phase, amplitude in zip(self.lines, phases, self.amplitudes):
            out += amplitude * np.cos(2 * np.pi * line * tau / self.period + phase)
        return np.where(tau >= 0, out, 0.0)


class Excitation(Observer):
    """Adds ``into[i] * d(t)`` to what its connection passes to input ``inputs[i]``
    ("component.variable") at each communication point t_k; ``passed[k, i]`` keeps the
    value the connection passed (the controller's command c; nan at the stop time, where
    no step starts) and ``signal[k]`` d(t_k)."""

    def __init__(self, inputs: Sequence[str], into: Sequence[float], signal: Multisine
                 ) -> None:
        if len(inputs) != len(into) or not inputs:
            raise ConfigurationError(f"an excitation needs one weight per input (got "
                                     f"{len(inputs)} inputs, {len(into)} weights)")
        self.inputs, self.into, self.multisine = list(inputs), np.asarray(into, float), signal
        self.signal = np.zeros(0)
        self.passed = np.zeros((0, len(inputs)))

    def attach(self, run: RunView) -> None:
        t0, h, n_steps, _ = run.time_base
        self.signal = self.multisine.values(t0 + h * np.arange(n_steps + 1))
        self.passed = np.full((n_steps + 1, len(self.inputs)), np.nan)
        for i, name in enumerate(self.inputs):
            component, _, variable = name.partition(".")
            run.modify_input(component, variable, self._adder(i, t0, h))

    def _adder(self, i: int, t0: float, h: float) -> Callable[[float, float], float]:
        weight, signal, passed = float(self.into[i]), self.signal, self.passed[:, i]

        def add(t: float, value: float) -> float:
            k = round((t - t0) / h)
            passed[k] = value
            return value + weight * signal[k]
        return add
