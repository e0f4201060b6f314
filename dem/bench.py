"""Speed benchmark on the reference case `silo-8k` (docs/benchmark.md).

    python -m dem.bench [--threads N] [--settle-steps 80000] [--discharge-steps 60000]

Prints one JSON line per phase: particle-steps (sum over steps of the spheres in the system, as LIGGGHTS
counts them), wall time, particle-steps per second, peak resident memory, threads and the processor. Compilation is
done (or loaded from Numba's cache) by a short warm-up run first, so it is not timed.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numba

from dem.config import load_config
from dem.silo import PLUG_WALL, build_simulation
from dem.summary import cpu_model

REFERENCE_CONFIG = Path(__file__).resolve().parent.parent / "experiments" / "silo-8k.toml"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _phase(sim, name: str, n_steps: int, threads: int) -> dict:
    ps0 = sim.particle_steps
    t0 = time.perf_counter()
    report, _ = sim.run(n_steps)
    wall = time.perf_counter() - t0
    if not report.ok:
        raise SystemExit(f"dem.bench: {name} phase failed: {report.reason}")
    ps = sim.particle_steps - ps0
    return {"phase": name, "particle_steps": ps, "wall_s": round(wall, 3),
            "particle_steps_per_s": round(ps / wall), "peak_rss_mb": round(peak_rss_mb(), 1),
            "threads": threads, "particles_end": sim.n_active, "cpu": cpu_model()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dem.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS, help="Numba threads")
    ap.add_argument("--settle-steps", type=int, default=80_000)
    ap.add_argument("--discharge-steps", type=int, default=60_000)
    ap.add_argument("--config", type=Path, default=REFERENCE_CONFIG, help="case (default: experiments/silo-8k.toml)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    warm, _ = build_simulation(cfg, threads=args.threads, seed=args.seed)
    warm.run(20)  # compile or load the cache outside the timed phases
    sim, _ = build_simulation(cfg, threads=args.threads, seed=args.seed)
    settle = _phase(sim, "settle", args.settle_steps, args.threads)
    settle["bytes_per_particle_state"] = round(sim.state_bytes_per_particle())
    print(json.dumps(settle), flush=True)
    sim.set_wall_active(PLUG_WALL, False)
    print(json.dumps(_phase(sim, "discharge", args.discharge_steps, args.threads)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
