"""What the scenarios (`dem.silo`, `dem.heap`) share to run their phases: the grains' radii drawn from the
size distribution, a run's start (outputs, checkpoint, wall clock, VTK series), a phase run in chunks with its
progress bar and VTK frames, and the frame writer."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dem import engine, output
from dem.checkpoint import RunCheckpoint, new_run_state
from dem.config import HeapConfig, SiloConfig
from dem.simulation import Simulation


def particle_radii_m(cfg: SiloConfig | HeapConfig, n: int, seed: int) -> np.ndarray:
    p = cfg.particles
    if p.diameter_spread == 0.0:
        return np.full(n, 0.5 * p.diameter_m)
    rng = np.random.default_rng(seed)
    return 0.5 * p.diameter_m * (1.0 + rng.uniform(-p.diameter_spread, p.diameter_spread, n))


@dataclasses.dataclass
class RunStart:
    """A run between its build and its phases (`start_run`)."""

    out: Path | None
    ckpt: RunCheckpoint | None
    run_state: dict
    vtk: output.VtkSeriesWriter | None
    wall_s: Callable[[], float]  # the run's wall time so far, earlier sessions of a resumed run included


def start_run(sim: Simulation, cfg: SiloConfig | HeapConfig, *, out_dir, checkpoint, checkpoint_every_s: float,
              seed: int, version: str, resume_across_versions: bool, vtk_every: int | None,
              t_start: float) -> RunStart:
    """The output folder checked writable (a run that could not save its outputs stops before computing
    them), the checkpoint opened (and resumed from when it exists), the wall clock carried over from the
    earlier sessions of a resumed run, the VTK series opened with a fresh run's first frame."""
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        output.ensure_writable_dir(out)
    ckpt = None
    if checkpoint is not None:
        ckpt = RunCheckpoint.open(checkpoint, checkpoint_every_s, sim, cfg, seed=seed, version=version,
                                  resume_across_versions=resume_across_versions)
    run_state = new_run_state() if ckpt is None else ckpt.run_state
    wall_before_s = run_state["wall_before_s"]

    def wall_s() -> float:
        return wall_before_s + (time.perf_counter() - t_start)

    vtk = None
    if out is not None and vtk_every:
        vtk = output.VtkSeriesWriter(out, frames=run_state["vtk_frames"])
        if ckpt is None or ckpt.resumed_phase is None:
            write_frame(vtk, sim)
    return RunStart(out, ckpt, run_state, vtk, wall_s)


class Phase:
    """Runs a phase in calls of `chunk` steps, with a progress bar and VTK frames."""

    def __init__(self, sim: Simulation, name: str, progress: bool, vtk: output.VtkSeriesWriter | None,
                 vtk_every: int | None, total_time_s: float):
        self.sim, self.vtk, self.vtk_every = sim, vtk, vtk_every
        self.bar = None
        if progress:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=round(total_time_s, 6), desc=name, unit="s", unit_scale=False,
                            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.3f}/{total:.3f} s simulated "
                                       "[{elapsed}<{remaining}]")
        self.start_s = time.perf_counter()
        self.start_ps = sim.particle_steps
        self.steps = 0

    def run(self, n_steps, **kw):
        sim = self.sim
        done = 0
        report = None
        while done < n_steps:
            todo = n_steps - done
            if self.vtk is not None and self.vtk_every:
                step_now = int(sim.counters[engine.C_STEPS])
                todo = min(todo, self.vtk_every - step_now % self.vtk_every)
            report, n_rec = sim.run(todo, **kw)
            done += report.steps
            self.steps += report.steps
            if self.bar is not None:  # never past its total: the rounded total can sit below n_max * dt
                self.bar.update(min(report.steps * sim.dt_s, self.bar.total - self.bar.n))
            if self.vtk is not None and self.vtk_every and int(sim.counters[engine.C_STEPS]) % self.vtk_every == 0:
                write_frame(self.vtk, sim)
            if not report.ok:
                break
        # the whole call's step count, not just that of the last chunk after a VTK frame
        return dataclasses.replace(report, steps=done) if report is not None else None

    def close(self) -> dict:
        if self.bar is not None:
            self.bar.close()
        wall = time.perf_counter() - self.start_s
        ps = self.sim.particle_steps - self.start_ps
        return {"steps": self.steps, "wall_s": wall, "particle_steps": ps,
                "particle_steps_per_s": ps / wall if wall > 0 else None}


def write_frame(vtk: output.VtkSeriesWriter, sim: Simulation) -> None:
    alive = np.flatnonzero(sim.active == engine.ACTIVE)
    vtk.write(int(sim.counters[engine.C_STEPS]), sim.time_s, sim.pos[alive], sim.vel[alive], sim.radius[alive],
              sim.ids[alive])
