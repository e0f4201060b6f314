#!/bin/bash
# Speed of our DEM and LIGGGHTS 3.8 on the reference case silo-8k, one after the other on the same machine:
# ours at 1 and 2 threads (python -m dem.bench), LIGGGHTS at 1 and 2 MPI processes (bench/liggghts/in.silo,
# its cone mesh written by bench/liggghts/make_cone_stl.py; the case is described in docs/benchmark.md).
# LIGGGHTS on 2 processes runs on a 2 x 1 x 1 processor grid: its default for this tall box, 1 x 1 x 2,
# gains almost nothing from the second process. Ends with the table of ratios ours / LIGGGHTS per phase.
# Run it on a quiet machine; it prints everything to stdout (about 15 minutes per repeat on 2 cores).
# Each pair (ours, then LIGGGHTS, at one core count) runs REPEATS times, alternating, and the table takes each
# code's best: on a virtual machine a neighbour's load can slow one run by 15 % (measured 2026-12-16: our
# 2-thread settle at 17.3e6 in one sitting, 20.4-20.6e6 in four runs around it), and the best of the
# repeats is the least disturbed measure of both codes.
# Usage: bench/side_by_side.sh [SETTLE_STEPS] [DISCHARGE_STEPS] [REPEATS]
set -eu
repo=$(cd "$(dirname "$0")/.." && pwd)
lig=$repo/bench/liggghts
nsettle=${1:-80000} ndis=${2:-60000} repeats=${3:-2}
results=$(mktemp)
trap 'rm -f "$results"' EXIT
date -u; nproc; lscpu | grep -m1 "Model name"
liggghts_run() {  # $1 = MPI processes, $2 $3 $4 = processor grid
  work=$(mktemp -d); (cd "$work" && python3 "$lig/make_cone_stl.py" --out cone.stl >/dev/null &&
    mpirun --allow-run-as-root --oversubscribe -np "$1" liggghts -in "$lig/in.silo" -var dp 0.003 -var ztop 0.09 \
      -var skin 0.0015 -var dt 2.5e-6 -var rho 2500 -var np 8000 -var seed 49979687 -var thstep 2000 \
      -var nsettle "$nsettle" -var ndis "$ndis" -var px "$2" -var py "$3" -var pz "$4" -echo none -log log.silo \
      >/dev/null && python3 "$repo/bench/liggghts_loop_rate.py" log.silo "$1")
  rm -rf "$work"
}
for cores in 1 2; do
  for rep in $(seq "$repeats"); do
    echo "# ours, $cores thread(s), repeat $rep ($(date -u +%H:%M:%S))"
    python -m dem.bench --threads "$cores" --settle-steps "$nsettle" --discharge-steps "$ndis" | tee -a "$results"
    echo "# LIGGGHTS, $cores process(es), processors $cores 1 1, repeat $rep ($(date -u +%H:%M:%S))"
    liggghts_run "$cores" "$cores" 1 1 | tee -a "$results"
  done
done
python3 - "$results" <<'EOF'
import json, sys
rate, runs = {}, {}
for line in open(sys.argv[1]):
    row = json.loads(line)
    code = "LIGGGHTS" if row.get("code", "").startswith("LIGGGHTS") else "ours"
    key = code, row.get("threads", row.get("processes")), row["phase"]
    rate[key] = max(rate.get(key, 0), row["particle_steps_per_s"])  # the best of the repeats
    runs[key] = runs.get(key, 0) + 1
print(f"\nbest of {max(runs.values())} run(s) per code, core count and phase")
print("\n| cores | phase | ours (particle-steps/s) | LIGGGHTS (particle-steps/s) | ours / LIGGGHTS |")
print("|---|---|---|---|---|")
for cores in (1, 2):
    for phase in ("settle", "discharge"):
        ours, theirs = rate[("ours", cores, phase)], rate[("LIGGGHTS", cores, phase)]
        print(f"| {cores} | {phase} | {ours:.3g} | {theirs:.3g} | {ours / theirs:.2f} |")
EOF
