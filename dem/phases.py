"""What the scenarios (`dem.silo`, `dem.heap`) share to run their phases: the grains' radii drawn from the
size distribution, a phase run in chunks with its progress bar and VTK frames, and the frame writer."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from dem import engine, output
from dem.config import HeapConfig, SiloConfig
from dem.simulation import Simulation


def particle_radii_m(cfg: SiloConfig | HeapConfig, n: int, seed: int) -> np.ndarray:
    p = cfg.particles
    if p.diameter_spread == 0.0:
        return np.full(n, 0.5 * p.diameter_m)
    rng = np.random.default_rng(seed)
    return 0.5 * p.diameter_m * (1.0 + rng.uniform(-p.diameter_spread, p.diameter_spread, n))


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
            if self.bar is not None:
                self.bar.update(report.steps * sim.dt_s)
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
