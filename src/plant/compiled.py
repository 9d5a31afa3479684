"""The plant's compiled per-step kernels (`maglev_kernels`): a whole plant step is one
call into compiled code, so the per-step cost is arithmetic, not the overhead of ~100
numpy calls on 4-element arrays."""
from __future__ import annotations

from maglev_kernels import CAN_COMPILE, Kernels

__all__ = ["CAN_COMPILE", "KERNELS", "compile_kernels", "kernel"]

#: the plant's kernels
KERNELS = Kernels()
kernel = KERNELS.kernel
compile_kernels = KERNELS.compile
