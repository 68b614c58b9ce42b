"""Compiled kernels of the 1 kHz path (numba's nopython mode).

A kernel is compiled for the signature it declares, so a caller passing an int where a float is
declared is converted, not recompiled in flight. The machine code is cached beside the source
(`__pycache__/*.nbi, *.nbc`): the first process after a change compiles (about a second), the
others load it. numba keys that cache on the kernel's own file only, so a kernel calls only
helpers defined in its own module. `error_model="numpy"`: a division by zero gives inf or nan,
as numpy does, not an exception in the middle of a control cycle.
"""
from __future__ import annotations

import numba
from numba import types

__all__ = ["kernel", "helper", "types", "F8", "B1", "VEC", "MAT"]

F8 = types.float64
B1 = types.boolean
VEC = types.float64[::1]          # a C-contiguous float64 vector
MAT = types.float64[:, ::1]       # a C-contiguous float64 matrix


def kernel(signature):
    """A compiled function with a fixed signature, cached on disk."""
    return numba.njit(signature, cache=True, nogil=True, error_model="numpy")


def helper(fn):
    """A function called from kernels and callable from Python (LLVM inlines the small ones;
    numba-level inlining, `inline="always"`, made their cold compile ~40 % longer)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
