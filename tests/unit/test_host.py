"""The pinned math environment of the stack's processes and the host record of the logs."""
from __future__ import annotations

import os
import subprocess
import sys

from landing_contract import host


def test_no_pinning_without_avx2_and_fma(monkeypatch):
    monkeypatch.setattr(host, "_x86_flags", lambda: {"sse2", "avx"})
    assert host.reproducible_math() == {}


def test_avx2_fma_cpus_get_the_haswell_kernels_and_no_avx512_loops(monkeypatch):
    monkeypatch.setattr(host, "_x86_flags", lambda: {"sse2", "avx", "avx2", "fma", "avx512f"})
    env = host.reproducible_math()
    assert env["OPENBLAS_CORETYPE"] == "Haswell"
    disabled = env.get("NPY_DISABLE_CPU_FEATURES", "").split()
    assert all("AVX512" in f or f == "X86_V4" for f in disabled)


def test_the_users_own_value_wins(monkeypatch):
    monkeypatch.setattr(host, "_x86_flags", lambda: {"avx2", "fma"})
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Sandybridge")
    env = host.stack_math_env()
    assert env["OPENBLAS_CORETYPE"] == "Sandybridge" and env["OPENBLAS_NUM_THREADS"] == "1"


def test_numpy_imports_cleanly_under_the_pinned_environment():
    """numpy refuses to disable a baseline feature and warns about unknown ones: neither here."""
    env = {**os.environ, **host.stack_math_env()}
    code = "import numpy as np; print(np.ones((30, 30)) @ np.ones(30))"
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stderr == "", r.stderr


def test_host_info_names_the_machine_and_the_libraries():
    info = host.host_info()
    keys = {"machine", "cpu", "cores", "python", "numpy", "numba", "llvmlite", "pybullet", "osqp", "math_env"}
    assert keys <= set(info)
    assert all(isinstance(v, str) and v for v in info.values())
