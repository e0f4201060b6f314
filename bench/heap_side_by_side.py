"""Speed of our DEM and LIGGGHTS 3.8 on the heap (lifted-cylinder) test, one after the other, at 1 and 2 cores.

    python -m bench.heap_side_by_side [--series matrix] [--set mid] [--seed 1] [--repeats 2]   # repository root

The case is one run of the heap agreement study (`studies/agreement_heap/study.toml`: its series, set and
seed; by default the 1500-grain mid set), so both codes start from the same grains and run the same phases:
ours `python -m dem run` at N Numba threads, LIGGGHTS `in.heap` at N MPI processes (processor grid N x 1 x 1,
one OpenMP thread each). Each (code, cores) pair runs `--repeats` times, alternating, and the table takes each
code's best (a neighbour's load on a virtual machine slows single runs; bench/side_by_side.sh says why).
Particle-steps count the glued base grains too, in both codes (they sit in every neighbour list). Ours'
time is its phases' wall time (the Numba cache load at the first step included, ~1 s); LIGGGHTS' is its
loops' time from the log. Run it on a quiet machine; prints one JSON line per run, then the table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from studies.agreement_heap.study import (LOG, liggghts_command, liggghts_performance, load_study, parse_heap_log,
                                          run_config, write_liggghts_inputs)


def _ours(cfg, seed: int, cores: int, work: Path) -> dict:
    from dem.config import config_to_toml

    path = work / "heap.toml"
    path.write_text(config_to_toml(cfg))
    out = work / "ours"
    subprocess.run([sys.executable, "-m", "dem", "run", str(path), "--out", str(out), "--threads", str(cores),
                    "--seed", str(seed), "-q"], check=True, stdout=subprocess.DEVNULL)
    summary = json.loads((out / "summary.json").read_text())
    if summary["status"] != "ok":
        raise SystemExit(f"heap_side_by_side: our run failed: {summary['reason']}")
    phases = summary["phases"]
    wall = sum(p["wall_s"] for p in phases.values())
    steps = sum(p["particle_steps"] for p in phases.values())
    return {"code": "ours", "cores": cores, "wall_s": round(wall, 2), "particle_steps": steps,
            "particle_steps_per_s": round(steps / wall), "angle_deg": summary["angle_deg"],
            "phases": {k: {"wall_s": round(p["wall_s"], 2), "particle_steps_per_s": p["particle_steps_per_s"]}
                       for k, p in phases.items()}, "cpu": summary["cpu"]["model"]}


def _liggghts(cfg, seed: int, cores: int, work: Path) -> dict:
    values = write_liggghts_inputs(cfg, seed, work)
    cmd = liggghts_command(values)
    cmd += ["-var", "px", str(cores)]
    if cores > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-np", str(cores)] + cmd
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    if proc.returncode != 0:
        raise SystemExit(f"heap_side_by_side: LIGGGHTS exited with {proc.returncode}: {proc.stderr.strip()[-300:]}")
    perf = liggghts_performance(parse_heap_log((work / LOG).read_text()))
    wall = sum(p["loop_s"] for p in perf.values())
    steps = sum(p["particle_steps"] for p in perf.values())
    return {"code": "LIGGGHTS", "cores": cores, "wall_s": round(wall, 2), "particle_steps": steps,
            "particle_steps_per_s": round(steps / wall),
            "phases": {k: {"wall_s": round(p["loop_s"], 2), "particle_steps_per_s": p["particle_steps_per_s"]}
                       for k, p in perf.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.heap_side_by_side", description=__doc__.split("\n\n")[0])
    ap.add_argument("--series", default="matrix")
    ap.add_argument("--set", dest="set_name", default="mid")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args(argv)
    doc, runs = load_study()
    run = next((r for r in runs if (r.series, r.set_name, r.seed, r.code) == (args.series, args.set_name, args.seed,
                                                                                "ours")), None)
    if run is None:
        raise SystemExit(f"heap_side_by_side: no run of series {args.series!r}, set {args.set_name!r}, seed "
                         f"{args.seed} in studies/agreement_heap/study.toml")
    cfg = run_config(doc, run)
    print(time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()), f"{os.cpu_count()} cores", flush=True)
    best: dict = {}
    for cores in (1, 2):
        for _ in range(args.repeats):
            for code, fn in (("ours", _ours), ("LIGGGHTS", _liggghts)):
                with tempfile.TemporaryDirectory() as tmp:
                    row = fn(cfg, args.seed, cores, Path(tmp))
                print(json.dumps(row), flush=True)
                key = (code, cores)
                if key not in best or row["particle_steps_per_s"] > best[key]["particle_steps_per_s"]:
                    best[key] = row
    print(f"\nbest of {args.repeats} run(s) per code and core count; {run.name.rsplit('-', 2)[0]}, seed {args.seed}")
    print("\n| cores | ours (particle-steps/s) | ours wall (s) | LIGGGHTS (particle-steps/s) | LIGGGHTS wall (s) | "
          "ours / LIGGGHTS |")
    print("|---|---|---|---|---|---|")
    for cores in (1, 2):
        o, t = best[("ours", cores)], best[("LIGGGHTS", cores)]
        print(f"| {cores} | {o['particle_steps_per_s']:.3g} | {o['wall_s']:.0f} | {t['particle_steps_per_s']:.3g} | "
              f"{t['wall_s']:.0f} | {o['particle_steps_per_s'] / t['particle_steps_per_s']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
