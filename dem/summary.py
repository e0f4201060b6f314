"""The run summary (summary.json) of a silo run, and the DEM version it records."""

from __future__ import annotations

import dataclasses
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

import dem
from dem.config import SiloConfig, config_to_dict

if TYPE_CHECKING:
    from dem.silo import PhaseResults
    from dem.simulation import Simulation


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


def run_summary(cfg: SiloConfig, sim: Simulation, phases: PhaseResults, *, seed: int, version: str,
                build_info: dict, wall_s: float, checkpoint: dict | None) -> dict[str, Any]:
    """Everything summary.json says about a run: its status and rate fit, the fill (`build_info` of
    `dem.silo.build_simulation`), both phases, performance, the parameters, versions and host, and the
    `checkpoint` entry (None for a run without checkpoints)."""
    fit, settle_info, discharge_info = phases.fit, phases.settle_info, phases.discharge_info
    return {
        "status": phases.status,
        "reason": phases.reason,
        "rate_kg_s": fit.rate_kg_s if fit else None,
        "rate_stderr_kg_s": fit.stderr_kg_s if fit else None,
        "rate_fit": dataclasses.asdict(fit) if fit else None,
        "n_particles": build_info["n_particles"],
        "inserted_mass_kg": build_info["particle_mass_kg"],
        "dt_s": build_info["dt_s"],
        "time_step_limits": build_info["time_step_limits"],
        "fill_z_range_m": build_info["fill_z_range_m"],
        "steps": {"settle": round(settle_info["settle_time_s"] / sim.dt_s),
                  "discharge": round(discharge_info.get("discharge_time_s", 0.0) / sim.dt_s)},
        "settle_time_s": settle_info["settle_time_s"],
        "settled_bed_top_m": settle_info["bed_top_m"],
        "settle": settle_info,
        "discharge": discharge_info,
        "wall_s": wall_s,
        "phases": {"settle": phases.settle_perf, "discharge": phases.discharge_perf},
        "particle_steps_per_s": sim.particle_steps / wall_s if wall_s > 0 else None,
        "threads": sim.threads,
        "seed": seed,
        "parameters": config_to_dict(cfg),
        "dem_version": version,
        "package_version": dem.__version__,
        "versions": {"python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__},
        "host": platform.node(),
        "cpu": {"model": cpu_model(), "logical_cores": os.cpu_count()},
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "state_bytes_per_particle": sim.state_bytes_per_particle(),
        "checkpoint": checkpoint,
    }
