"""Numba compilation options shared by the kernels, and serial + parallel builds of one kernel.

A parallel region costs a thread wake-up per launch (tens of microseconds with the workqueue layer), which
dominates a one-thread run of a small system, so each parallel kernel also exists as a plain serial build
(`prange` then runs as `range`), picked at run time by the thread count. The serial build is compiled from
a renamed copy of the same function so that Numba's on-disk cache keeps the two apart.
"""

from __future__ import annotations

import os
import types

import numba
from numba import njit

# The compiled loop launches two parallel regions per time step from inside compiled code. With Numba's
# TBB layer that leaked ~14 KB per step and slowed down as it grew (numba 0.68, tbb from PyPI); OpenMP
# spun badly on a loaded 2-core machine. The plain workqueue layer does neither. It is not thread-safe, so
# concurrent runs go in separate processes (as bayescal does). A user's NUMBA_THREADING_LAYER wins.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

# fastmath without 'nnan'/'ninf' so NaN blow-ups stay detectable, and without 'reassoc' so results do not
# depend on vectorisation choices; error_model="numpy" drops Python's zero-division checks.
FASTMATH = {"contract", "afn", "arcp", "nsz"}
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
    """A renamed copy of `func` in which the global names in `kernels` refer to the given builds.

    Lets one loop body be compiled against the serial or the parallel kernels (the names it calls are
    looked up when Numba compiles it).
    """
    return _renamed(func, suffix, kernels)
