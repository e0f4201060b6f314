"""What a run's summary.json records of the code and the host: the DEM version, the library versions, the host and
its processor, the date (a scenario's summary itself is its own: `dem.silo.run_summary`, `dem.heap.run_heap`;
both take `provenance()` from here, so the two record the same)."""

from __future__ import annotations

import functools
import os
import platform
import subprocess
import time
from pathlib import Path

import numba
import numpy as np

import dem


@functools.cache
def code_version() -> str:
    """Package version plus the last git commit that changed `dem/` (so commits elsewhere in the project
    do not change the DEM's version), with `.dirty` if `dem/` has uncommitted changes. Read once per process,
    at its first run: a long-lived process (a study runner, a Dask worker) keeps the code it imported, so a
    commit made while it runs must not relabel its later runs."""
    here = Path(__file__).parent
    try:
        commit = subprocess.run(["git", "log", "-1", "--format=%h", "--", "."], cwd=here,
                                capture_output=True, text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    return f"{dem.__version__}+g{commit}{'.dirty' if dirty else ''}" if commit else dem.__version__


def cpu_model() -> str:
    """The processor's model name (Linux: /proc/cpuinfo; elsewhere `platform.processor()`), "" if unknown:
    speeds are comparable only on the same processor."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def provenance() -> dict:
    """The summary's record of where and when it ran: Python / NumPy / Numba versions, the host, its processor
    and logical cores, the UTC date (speeds and rounding are comparable only with these the same)."""
    return {"versions": {"python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__},
            "host": platform.node(), "cpu": {"model": cpu_model(), "logical_cores": os.cpu_count()},
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
