"""Wall time of one design run: a head-study run of studies/fidelity (default: the 12000-grain steady column
of the EDEM modified set, seed 1) from fill to fitted rate, at one thread, without checkpoints.

    python -m bench.design_run_time [--run head_edem_modified_n12000-d3-s1] [--threads 1] [--label TEXT]   # from the repository root

Prints one JSON line (wall time, rate, steps, particle-steps/s, DEM version). For a before/after
comparison run it from two worktrees at the same time, one per core (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default="head_edem_modified_n12000-d3-s1", help="a run name of studies/fidelity")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--label", default="", help="free text copied into the output (e.g. the commit)")
    args = ap.parse_args(argv)
    from dem.silo import run_silo
    from studies.fidelity import study

    doc, runs = study.load_study()
    by_name = {r.name: r for r in runs}
    if args.run not in by_name:
        raise SystemExit(f"design_run_time: no run {args.run!r} in studies/fidelity/study.toml")
    run = by_name[args.run]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        s = run_silo(study.run_config(doc, run), out_dir=Path(out), threads=args.threads, seed=run.seed).summary
    print(json.dumps({"label": args.label, "run": run.name, "threads": args.threads,
                      "wall_s": round(time.perf_counter() - t0, 1), "rate_kg_s": s["rate_kg_s"], "steps": s["steps"],
                      "particle_steps_per_s": s["particle_steps_per_s"], "dem_version": s["dem_version"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
