"""Figures of a loop analysis: Bode and Nyquist plots of each loop gain (measured points,
the design model's line) and the plant's measured response beside the design model's."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .loop_analysis import LoopAnalysis, LoopResult  # noqa: E402


def _db(values: np.ndarray) -> np.ndarray:
    return 20 * np.log10(np.abs(values))


def _phase(values: np.ndarray) -> np.ndarray:
    """Phase in deg, unwrapped, shifted so that it starts within -360..0 deg."""
    phase = np.degrees(np.unwrap(np.angle(values)))
    return phase - 360.0 * np.ceil(phase[0] / 360.0)


def _pair(axes: np.ndarray, f: np.ndarray, measured: np.ndarray, trusted: np.ndarray,
          predicted: np.ndarray | None, label: str) -> None:
    """Gain and phase of ``measured`` at ``f`` (filled where trusted), ``predicted`` as a
    line."""
    gain, phase = axes
    for ax, values in ((gain, _db(measured)), (phase, _phase(measured))):
        ax.semilogx(f[trusted], values[trusted], "o", ms=3, label=f"{label}, measured")
        if not trusted.all():
            ax.semilogx(f[~trusted], values[~trusted], "o", ms=3, mfc="none", color="0.6",
                        label="measured, coherence < 0.9")
    if predicted is not None:
        gain.semilogx(f, _db(predicted), "-", lw=1.2, label="design model")
        phase.semilogx(f, _phase(predicted), "-", lw=1.2, label="design model")
    gain.set_ylabel("gain (dB)")
    phase.set_ylabel("phase (deg)")
    phase.set_xlabel("frequency (Hz)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)


def _bode(result: LoopResult, axes: np.ndarray) -> None:
    m = result.measured
    _pair(axes, m.frequency_hz, m.loop, m.trusted, result.predicted_loop, "L")
    axes[0].axhline(0.0, color="k", lw=0.6)
    axes[1].axhline(-180.0, color="k", lw=0.6)
    pm, wc = m.margins.phase_margin_deg, m.margins.crossover_hz
    gains = ", ".join(f"{g:+.3g}" for g in (m.margins.lower_gain_margin_db,
                                            m.margins.upper_gain_margin_db) if g == g)
    axes[0].set_title(f"loop {result.name}: crossover {wc:.3g} Hz, phase margin {pm:.3g} deg\n"
                      f"gain margins {gains or '-'} dB (measured)", fontsize=9)
    axes[0].legend(fontsize=7)


def bode(analysis: LoopAnalysis, path: Path) -> Path:
    """One column per loop: |L| and arg L over frequency."""
    n = len(analysis.loops)
    fig, axes = plt.subplots(2, n, figsize=(5.2 * n, 5.6), sharex="col", squeeze=False)
    for k, result in enumerate(analysis.loops):
        _bode(result, axes[:, k])
    fig.suptitle(f"loop gains L = -C/U, scenario {analysis.scenario}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def nyquist(analysis: LoopAnalysis, path: Path) -> Path:
    """L in the complex plane near -1, with the unit circle and the modulus margin."""
    n = len(analysis.loops)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.2), squeeze=False)
    circle = np.exp(1j * np.linspace(0, 2 * np.pi, 200))
    for ax, result in zip(axes[0], analysis.loops):
        m = result.measured
        if result.predicted_loop is not None:
            ax.plot(result.predicted_loop.real, result.predicted_loop.imag, "-", lw=1.0,
                    label="design model")
        ax.plot(m.loop.real[m.trusted], m.loop.imag[m.trusted], "o", ms=3, label="measured")
        ax.plot(circle.real, circle.imag, ":", color="0.5", lw=0.8)
        r = m.margins.modulus_margin
        ax.plot(-1 + r * circle.real, r * circle.imag, "--", color="C3", lw=0.8,
                label=f"modulus margin {r:.2f}")
        ax.plot([-1], [0], "k+", ms=10)
        ax.set_xlim(-3, 1.5)
        ax.set_ylim(-2.25, 2.25)
        ax.set_aspect("equal")
        ax.set_xlabel("Re L")
        ax.set_ylabel("Im L")
        ax.set_title(f"loop {result.name}", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plant(analysis: LoopAnalysis, path: Path) -> Path | None:
    """The plant's measured response per loop beside the design model's."""
    shown = [r for r in analysis.loops if r.measured.plant is not None]
    if not shown:
        return None
    fig, axes = plt.subplots(2, len(shown), figsize=(5.2 * len(shown), 5.6), sharex="col",
                             squeeze=False)
    for k, result in enumerate(shown):
        m = result.measured
        assert m.plant is not None and m.plant_coherence is not None
        _pair(axes[:, k], m.frequency_hz, m.plant, m.plant_coherence >= 0.9,
              result.design_plant, "P")
        axes[0, k].set_title(f"plant of loop {result.name}: measured output / u", fontsize=9)
        axes[0, k].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figures(analysis: LoopAnalysis, folder: Path) -> list[Path]:
    """bode.png, nyquist.png and plant.png in ``folder``."""
    made = [bode(analysis, folder / "bode.png"), nyquist(analysis, folder / "nyquist.png"),
            plant(analysis, folder / "plant.png")]
    return [p for p in made if p is not None]
