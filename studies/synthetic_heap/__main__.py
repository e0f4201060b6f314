"""A synthetic heap-angle measurement (issue 30 item 3), made by one DEM run at a parameter set on the silo
calibration's ridge that the joint fit is not told:

    python -m studies.synthetic_heap            # picks the set, runs the heap there, writes the run folder

The set: one draw of the shipped silo posterior (`results/proppant_column/validation/posterior.nc`, all
chains and draws flattened in ArviZ's order), its index drawn by numpy's default_rng(SEED); every calibrated
parameter of `experiments/proppant_heap.toml` is set to that draw (rho too, though the angle does not depend
on it). The run: the heap's design model (`experiments/design-heap.toml`, the same model as the heap campaign,
so the model-to-experiment factor is 1 by construction: this tests the calibration's logic, not the 3 mm ->
1 mm mapping) at RUN_SEED, one thread, checkpointed (rerunning the command resumes). Output:
`results/proppant_heap/synthetic/` with the set (`truth.json`), the resolved DEM config and the run's
`summary.json`, whose `angle_deg` experiments/proppant_heap.toml's [measurement] takes, labelled synthetic.
"""

from __future__ import annotations

import json
from pathlib import Path

import arviz as az
import numpy as np

from dem import atomic
from dem.config import config_to_toml, load_config, with_overrides
from dem.heap import run_heap

REPO = Path(__file__).resolve().parents[2]
POSTERIOR = REPO / "results" / "proppant_column" / "validation" / "posterior.nc"
EXPERIMENT = REPO / "experiments" / "proppant_heap.toml"
OUT = REPO / "results" / "proppant_heap" / "synthetic"
SEED = 20261225
RUN_SEED = 7


def truth() -> dict:
    import tomllib

    posterior = az.from_netcdf(POSTERIOR).posterior
    spec = tomllib.loads(EXPERIMENT.read_text())
    names = list(spec["parameters"])
    flat = {n: posterior[n].values.reshape(-1) for n in names}
    index = int(np.random.default_rng(SEED).integers(flat[names[0]].size))
    return {"posterior": str(POSTERIOR.relative_to(REPO)), "flat_index": index, "index_seed": SEED,
            "parameters": {n: float(flat[n][index]) for n in names},
            "dem_fields": {n: spec["parameters"][n]["dem_field"] for n in names}}


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    t = truth()
    kept = OUT / "truth.json"
    if kept.exists() and json.loads(kept.read_text())["parameters"] != t["parameters"]:
        raise SystemExit(f"studies.synthetic_heap: {kept} holds another set than today's {POSTERIOR.name} gives (the "
                         "posterior was refitted): move the folder away to make a new synthetic measurement")
    atomic.write_text(kept, json.dumps(t, indent=2) + "\n")
    import tomllib

    dem_config = tomllib.loads(EXPERIMENT.read_text())["dem"]["config"]
    cfg = with_overrides(load_config(EXPERIMENT.parent / dem_config),
                         {t["dem_fields"][n]: v for n, v in t["parameters"].items()})
    atomic.write_text(OUT / "config.toml", config_to_toml(cfg))
    res = run_heap(cfg, out_dir=OUT / "run", threads=1, seed=RUN_SEED, checkpoint=OUT / "run",
                   checkpoint_every_s=0.05)
    print(f"synthetic heap angle at {t['parameters']}: {res.angle_deg} +- {res.angle_stderr_deg} deg ({res.status} "
          f"{res.reason}), {res.wall_s:.0f} s")
    return 0 if res.status == "ok" else 1


if __name__ == "__main__":
    raise SystemExit(main())
