"""dem: a Numba discrete element model of the silo discharge of the seed paper."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("bayescal")  # the distribution that ships both `dem` and `bayescal`
except PackageNotFoundError:  # running from a checkout that was never installed
    __version__ = "0+unknown"

import os as _os

import numba as _numba

# The compiled loop launches two parallel regions per time step from inside compiled code. With Numba's
# TBB layer that leaked ~14 KB per step and slowed down as it grew (numba 0.68, tbb from PyPI); OpenMP
# spun badly on a loaded 2-core machine. The plain workqueue layer does neither. It is not thread-safe, so
# concurrent runs go in separate processes (as bayescal does). A user's NUMBA_THREADING_LAYER wins.
if "NUMBA_THREADING_LAYER" not in _os.environ:
    _numba.config.THREADING_LAYER = "workqueue"
