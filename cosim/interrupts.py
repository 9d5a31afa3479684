"""Ctrl-C during a run: SIGINT is held, and the run stops at the next safe point.

Python FMUs (pythonfmu) run their code in this interpreter, so a KeyboardInterrupt
raised inside one would come back as the FMU's fatal status. While a run holds SIGINT
(`held_interrupts`), the first Ctrl-C only sets a flag that the master checks at every
communication point (and between the initialization calls); a second Ctrl-C still
raises at once (a hung FMU).
"""
from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager
from typing import Any, Iterator

import numpy as np


class Interrupt:
    """What Ctrl-C did while SIGINT was held (see `held_interrupts`). ``flag[0]`` is 1
    once it was pressed: compiled code (`cosim.compiled_steps`) reads it there."""

    def __init__(self) -> None:
        self.flag = np.zeros(1, dtype=np.uint8)
        self.escalate = True  # a second Ctrl-C raises at once; off while cleaning up

    @property
    def requested(self) -> bool:
        return bool(self.flag[0])

    @requested.setter
    def requested(self, value: bool) -> None:
        self.flag[0] = value

    def handle(self, signum: int, frame: Any) -> None:
        if self.requested and self.escalate:
            raise KeyboardInterrupt
        self.requested = True

    def check(self) -> None:
        """Raise KeyboardInterrupt here, at a safe point, if Ctrl-C was pressed."""
        if self.requested:
            raise KeyboardInterrupt


_HELD: list[Interrupt] = []


def _caused_by_ctrl_c(error: BaseException | None) -> bool:
    """True for a KeyboardInterrupt, also one wrapped by the C function it hit (a handler
    raising inside ``dict.get`` comes out as SystemError "returned a result with an
    exception set", the KeyboardInterrupt as its context)."""
    seen: set[int] = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False


@contextmanager
def held_interrupts() -> Iterator[Interrupt]:
    """Hold SIGINT: the first Ctrl-C only sets ``requested`` (see `Interrupt`).

    Nested uses share the outermost holder. Off the main thread, or when the program has
    its own SIGINT handler, nothing is held and KeyboardInterrupt behaves as usual.
    """
    if _HELD:
        yield _HELD[-1]
        return
    interrupt = Interrupt()
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield interrupt
        return
    unraisable = sys.unraisablehook

    def swallow(info: Any) -> None:
        # a KeyboardInterrupt raised in a ctypes callback (the FMU logger) cannot
        # propagate; ctypes would print it as a traceback
        if _caused_by_ctrl_c(info.exc_value):
            interrupt.requested = True
        else:
            unraisable(info)

    previous = signal.signal(signal.SIGINT, interrupt.handle)
    sys.unraisablehook = swallow
    _HELD.append(interrupt)
    try:
        yield interrupt
    finally:
        _HELD.pop()
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = unraisable
