"""Where a time step of silo-8k goes, kernel by kernel, at 1 and 2 threads.

    python -m bench.profile_kernels [--settle-steps 40000] [--flow-steps 4000] [--repeats 300]   # from the repository root

Brings silo-8k (experiments/silo-8k.toml) to a flowing state (settle, then open the plug), then times
each kernel of the compiled loop on copies of that state, called from Python `--repeats` times: the
serial build and the parallel build at 2 threads. Also reports how often the list is rebuilt while the
silo flows, so the rebuild kernels can be weighted per step. Numbers are per call, in microseconds; the
Python call overhead (~2 us) is included in each. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import copy
import json
import time

import numba
import numpy as np

from dem import engine, neighbors, walls
from dem.bench import REFERENCE_CONFIG
from dem.config import load_config
from dem.silo import PLUG_WALL, build_simulation


def _time(fn, repeats: int) -> float:
    fn()  # compile / warm
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1e6


def profile(sim, threads: int, repeats: int) -> dict:
    """Per-call microseconds of each kernel on copies of sim's state."""
    s = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in sim.__dict__.items()}
    n = s["pos"].shape[0]
    numba.set_num_threads(threads)
    n_chunks = threads if threads > 1 else 1
    bounds = np.linspace(0, n, n_chunks + 1).astype(np.int64)
    fbuf = np.zeros((n_chunks, n, 3))
    tbuf = np.zeros((n_chunks, n, 3))
    stats = np.zeros((n_chunks, engine.N_STATS))
    kind = "parallel" if threads > 1 else "serial"
    pair_forces = getattr(engine, f"pair_forces_{kind}")
    update = getattr(engine, f"update_particles_{kind}")
    count = getattr(neighbors, f"count_neighbours_{kind}")
    fill = getattr(neighbors, f"fill_neighbours_{kind}")
    cell_size = 2.0 * s["radius"].max() + s["skin_m"]
    lo, dims = neighbors.grid_shape(s["pos"], s["active"], s["domain_lo"], s["domain_hi"], cell_size)
    cell_start, cell_items = neighbors.bin_spheres(s["pos"], s["active"], lo, dims, cell_size)
    row_start = s["row_start"].copy()
    n_pairs = count(s["pos"], s["radius"], s["active"], s["skin_m"], lo, dims, cell_size, cell_start, cell_items,
                    row_start)
    nbr = np.zeros(int(n_pairs * 1.3), dtype=np.int32)
    hist = np.zeros((nbr.shape[0], s["hist"].shape[1]))
    fill(s["pos"], s["radius"], s["active"], s["skin_m"], lo, dims, cell_size, cell_start, cell_items, row_start,
         nbr, s["row_start"], s["nbr"], s["hist"], hist)
    if n_chunks > 1:
        engine._balance_chunks(s["active"], row_start, hist, bounds)
    reach = np.empty(n_chunks, dtype=np.int64)
    engine._chunk_reach(row_start, nbr, bounds, reach)
    wall_near = np.zeros(n, dtype=np.int64)
    walls.near_walls(s["pos_ref"], s["radius"], s["active"], s["walls"], 0.5 * s["skin_m"], wall_near)
    # update_particles moves the spheres: give it its own copies so the force kernels see the same state
    u = {k: s[k].copy() for k in ("pos", "vel", "omega", "active", "wall_hist")}
    rows = {
        "pair_forces": lambda: pair_forces(s["pos"], s["vel"], s["omega"], s["radius"], s["inv_mass"],
                                           s["inv_inertia"], s["active"], row_start, nbr, hist, s["law_pp"],
                                           s["dt_s"], bounds, fbuf, tbuf, stats, False),
        "update_particles": lambda: update(u["pos"], u["vel"], u["omega"], s["radius"], s["mass"], s["inv_mass"],
                                           s["inv_inertia"], u["active"], s["pos_ref"], s["walls"], wall_near,
                                           u["wall_hist"], s["law_pw"], s["gravity"], s["local_damping"],
                                           s["dt_s"], bounds, reach, fbuf, tbuf, stats, s["exit_z_m"],
                                           s["domain_hi"][0], s["domain_hi"][2], False),
        "grid_shape": lambda: neighbors.grid_shape(s["pos"], s["active"], s["domain_lo"], s["domain_hi"], cell_size),
        "bin_spheres": lambda: neighbors.bin_spheres(s["pos"], s["active"], lo, dims, cell_size),
        "count_neighbours": lambda: count(s["pos"], s["radius"], s["active"], s["skin_m"], lo, dims, cell_size,
                                          cell_start, cell_items, row_start),
        "fill_neighbours": lambda: fill(s["pos"], s["radius"], s["active"], s["skin_m"], lo, dims, cell_size,
                                        cell_start, cell_items, row_start, nbr, s["row_start"], s["nbr"],
                                        s["hist"], hist),
        "balance_chunks": lambda: engine._balance_chunks(s["active"], row_start, hist, bounds.copy()),
        "near_walls": lambda: walls.near_walls(s["pos_ref"], s["radius"], s["active"], s["walls"],
                                               0.5 * s["skin_m"], wall_near),
    }
    return {name: round(_time(fn, repeats), 1) for name, fn in rows.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--settle-steps", type=int, default=40_000)
    ap.add_argument("--flow-steps", type=int, default=4_000)
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--loop-steps", type=int, default=3000)
    args = ap.parse_args(argv)
    cfg = load_config(REFERENCE_CONFIG)
    sim, _ = build_simulation(cfg, threads=1, seed=1)
    sim.run(args.settle_steps)
    sim.set_wall_active(PLUG_WALL, False)
    rebuilds0, steps0 = sim.counters[engine.C_REBUILDS], sim.counters[engine.C_STEPS]
    sim.run(args.flow_steps)
    steps_per_rebuild = (sim.counters[engine.C_STEPS] - steps0) / max(1.0, sim.counters[engine.C_REBUILDS] - rebuilds0)
    out = {"spheres": sim.n_active, "pairs": int(sim.row_start[-1]), "steps_per_rebuild": round(steps_per_rebuild, 1)}
    for threads in (1, 2):
        out[f"us_per_call_{threads}_thread"] = profile(sim, threads, args.repeats)
        # the whole compiled loop from the same state, per step
        loop, _ = build_simulation(cfg, threads=threads, seed=1)
        loop.load_state(copy.deepcopy(sim.state()))
        loop.run(10)
        t0 = time.perf_counter()
        loop.run(args.loop_steps)
        out[f"us_per_step_loop_{threads}_thread"] = round((time.perf_counter() - t0) / args.loop_steps * 1e6, 1)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
