"""What a run's summary.json records of the code and the host: the DEM version and the processor (a scenario's
summary itself is its own: `dem.silo.run_summary`, `dem.heap.run_heap`)."""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path

import dem


def code_version() -> str:
    """Package version plus the last git commit that changed `dem/` (so commits elsewhere in the project
    do not change the DEM's version), with `.dirty` if `dem/` has uncommitted changes."""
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
