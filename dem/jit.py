"""Numba compilation options shared by the kernels, and serial + parallel builds of one kernel.

A parallel region costs a thread wake-up per launch (tens of microseconds with the workqueue layer), which
dominates a one-thread run of a small system, so each parallel kernel also exists as a plain serial build
(`prange` then runs as `range`), picked at run time by the thread count. The serial build is compiled from
a renamed copy of the same function so that Numba's on-disk cache keeps the two apart.
"""

from __future__ import annotations

import hashlib
import os
import types
from pathlib import Path

import numba
from numba import njit

# The compiled loop launches two parallel regions per time step from inside compiled code, so the launch
# cost decides how a multi-threaded run scales. Measured on silo-8k with 2 threads (2026-12-13): OpenMP
# (GNU) 18.8e6 particle-steps/s, workqueue 9.8e6 (slower than one serial thread: every launch wakes
# sleeping threads), TBB leaked ~14 KB per step and slowed as it grew. Hence OpenMP first. OpenMP threads
# spin while they wait, so give a multi-threaded run its cores to itself (one-thread runs use serial
# kernels and no threading layer). A user's NUMBA_THREADING_LAYER(_PRIORITY) wins.
if "NUMBA_THREADING_LAYER" not in os.environ and "NUMBA_THREADING_LAYER_PRIORITY" not in os.environ:
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

# Numba's on-disk cache is invalidated only by the file that defines a function, not by the kernels it calls
# (a changed contact law would otherwise keep running from a stale cached loop). Caching in a folder named
# by a hash of all of dem/'s sources makes any change to them start a fresh cache.
if "NUMBA_CACHE_DIR" not in os.environ:
    _sources = sorted(Path(__file__).parent.glob("*.py"))
    _digest = hashlib.sha1(b"".join(p.read_bytes() for p in _sources)).hexdigest()[:16]
    _cache_home = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    numba.config.CACHE_DIR = str(_cache_home / "bayescal" / f"numba-{_digest}")

# fastmath without 'nnan'/'ninf' so NaN blow-ups stay detectable, without 'reassoc' so results do not
# depend on vectorisation choices, and without 'contract': with it LLVM fused multiply-adds differently in a
# freshly compiled process and in one that loaded the same kernels from the on-disk cache, so a run's numbers
# depended on whether the cache was warm (measured: positions apart by 1e-10 m after 11k steps of the tiny
# silo, rates 6 % apart by the end). error_model="numpy" drops Python's zero-division checks.
FASTMATH = {"afn", "arcp", "nsz"}
KERNEL = dict(fastmath=FASTMATH, error_model="numpy", cache=True)


def _renamed(func, suffix: str, global_names=None):
    namespace = func.__globals__ if global_names is None else {**func.__globals__, **global_names}
    copy = types.FunctionType(func.__code__, namespace, func.__name__ + suffix, func.__defaults__,
                              func.__closure__)
    copy.__qualname__ = func.__qualname__ + suffix
    copy.__doc__ = func.__doc__
    copy.__module__ = func.__module__
    return copy


def serial_and_parallel(func, **options):
    """(serial, parallel) Numba builds of `func`, a kernel written with `prange`."""
    opts = {**KERNEL, **options}
    return njit(**opts)(_renamed(func, "_serial")), njit(parallel=True, **opts)(func)


def with_kernels(func, suffix: str, kernels: dict):
    """A renamed copy of `func` in which the global names in `kernels` refer to the given builds, or values.

    Lets one loop body be compiled against the serial or the parallel kernels (the names it calls are
    looked up when Numba compiles it), or with a switch as a constant of the build (Numba freezes globals).
    """
    return _renamed(func, suffix, kernels)
