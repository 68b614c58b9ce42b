"""The machine a flight ran on: its CPU-dependent kernel choices, pinned, and what logs record.

`stack_math_env` is the environment `sitl.stack` gives the vehicle and the autopilot;
`host_info` is the `host` metadata record of every flight log (gcs/recorder.py), so that a
figure can be traced to the machine and library versions that produced it.
"""
from __future__ import annotations

import functools
import os
import platform


def _cpuinfo(field: str) -> str | None:
    """The first `field : value` line of /proc/cpuinfo (Linux), or None."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(field):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _x86_flags() -> set[str]:
    return set((_cpuinfo("flags") or "").split())


def reproducible_math() -> dict[str, str]:
    """Kernel choices that would otherwise follow the CPU model, pinned for the stack's processes.

    A lockstep flight is bit-identical on one machine, but numpy and OpenBLAS pick their kernels
    by CPU at import, and the last bits they produce feed a chaotic landing: the same seed landed
    on one machine and tipped over on another. Measured on one (AMD EPYC, AVX2) machine: OpenBLAS's
    Sandybridge kernels instead of its Haswell ones change the README flight's J in the fourth
    digit (17.0854 -> 17.0697), and so does glibc's libm without its FMA variants (GLIBC_TUNABLES:
    17.4699). So on an x86-64 CPU with AVX2 and FMA, OpenBLAS runs its Haswell kernels and numpy
    its AVX2 (X86_V3) loops, never AVX-512 ones, which should give the same arithmetic on every
    such CPU (glibc's libm picks its FMA variants on all of them). These are that machine's own
    choices, so its flights are unchanged; not yet compared on a second CPU model. A value set
    by the user wins."""
    flags = _x86_flags()
    if not {"avx2", "fma"} <= flags:
        return {}
    env = {"OPENBLAS_CORETYPE": "Haswell"}
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__
    except ImportError:                      # numpy < 2
        try:
            from numpy.core._multiarray_umath import __cpu_dispatch__
        except ImportError:
            return env
    above = [f for f in __cpu_dispatch__ if "AVX512" in f or f == "X86_V4"]
    if above:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(above)
    return env


#: Both processes do small linear algebra (30x30 at most) on a 1 kHz loop. A multi-threaded
#: BLAS keeps worker threads spinning after each call: in real time the autopilot's took most
#: of a core from the vehicle on a 2-core machine, the proposed cycle went from ~0.1 ms to
#: 1.3 ms, the loop ran at ~500 Hz and the flight hit at 3.5 m/s instead of 0.8. Results are
#: bit-identical either way (lockstep J unchanged). A value set by the user wins.
SINGLE_THREADED_MATH = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def stack_math_env() -> dict[str, str]:
    """The math environment of the stack's processes: single-threaded BLAS and the pinned
    kernels, each overridden by the user's own value of that variable."""
    return {k: os.environ.get(k, v) for k, v in {**SINGLE_THREADED_MATH,
                                                  **reproducible_math()}.items()}


def _cpu_model() -> str:
    return _cpuinfo("model name") or platform.processor() or "unknown"


def host_info() -> dict[str, str]:
    """CPU, core count, Python and the numeric libraries' versions, and the math environment
    (read once per process: the package look-ups take ~0.2 s)."""
    return dict(_read_host())


@functools.cache
def _read_host() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"machine": platform.machine(), "cpu": _cpu_model(), "cores": str(os.cpu_count()),
           "python": platform.python_version()}
    for pkg in ("numpy", "numba", "llvmlite", "pybullet", "osqp"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    out["math_env"] = " ".join(f"{k}={v}" for k, v in sorted(stack_math_env().items()))
    return out
