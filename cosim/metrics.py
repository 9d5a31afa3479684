"""Step-response and run metrics used by tests and the report."""
from __future__ import annotations

import numpy as np


def first_reach(time: np.ndarray, value: np.ndarray, start: float, target: float) -> float:
    """Time after ``start`` at which ``value`` first reaches ``target`` (inf if never), s."""
    after = time >= start
    reached = (value[after] >= target) if target >= 0 else (value[after] <= target)
    if not reached.any():
        return float("inf")
    return float(time[after][np.argmax(reached)] - start)


def overshoot(time: np.ndarray, value: np.ndarray, start: float, initial: float,
              target: float) -> float:
    """Peak beyond the target after ``start``, relative to the step size (0.15 = 15 %)."""
    after = value[time >= start]
    step = target - initial
    peak = after.max() if step >= 0 else after.min()
    return float((peak - target) / step)


def window(time: np.ndarray, value: np.ndarray, start: float, stop: float = np.inf
           ) -> np.ndarray:
    """Values with start <= t <= stop."""
    return value[(time >= start) & (time <= stop)]


def first_within(time: np.ndarray, value: np.ndarray, start: float, target: float,
                 tolerance: float) -> float:
    """Time after ``start`` at which ``value`` first comes within ``tolerance`` of
    ``target`` (inf if never), s: 'reaching' a set point without overshoot."""
    after = time >= start
    inside = np.abs(value[after] - target) <= tolerance
    if not inside.any():
        return float("inf")
    return float(time[after][np.argmax(inside)] - start)
