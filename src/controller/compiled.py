"""The controller's compiled per-step kernels (`maglev_kernels`): the usual sample is two
calls into compiled code (levitation and feed) instead of tens of numpy calls on
4-element arrays."""
from __future__ import annotations

from maglev_kernels import CAN_COMPILE, Kernels

__all__ = ["CAN_COMPILE", "KERNELS", "compile_kernels", "kernel"]

#: the controller's kernels
KERNELS = Kernels()
kernel = KERNELS.kernel
compile_kernels = KERNELS.compile
