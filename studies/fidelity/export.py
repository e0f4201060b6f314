"""The study's paired runs as an experiment reads them (issue 10 item 4):

    python -m studies.fidelity pairs --experiment experiments/E.toml --out experiments/pairs.csv

writes one row per pair of PAIRS_DESIGN and PAIRS_FINE_MODEL runs at the same point of the pairs point set,
in the experiment's parameter names and units (`[correction] paired_runs`, read by
bayescal.experiment.paired_runs), with the row's point as its group (for a pair that repeats another's frictions at
another density or restitution, that point: the two are held out together). Before writing, each design run's DEM
model is compared field by field with the experiment's DEM model at that run's parameters: a ratio learnt
on another design model would correct the wrong rate, so any difference stops the command in one line
naming the field.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from bayescal.experiment.paired_runs import GROUP, RATES, STDERRS
from dem import atomic
from studies.fidelity.pairs import PAIRS_DESIGN, PAIRS_FINE_MODEL, paired_runs, ratio_box, ratio_length_scale_min
from studies.fidelity.study import run_config

IGNORED_FIELDS = ("run.seed",)  # a pair's design run has its own seed; every other field must agree


def _flat(cfg) -> dict:
    from dem.config import config_to_dict

    return {f"{section}.{key}": value for section, values in config_to_dict(cfg).items()
            for key, value in values.items()}


def pairs_rows(doc: dict, runs: list, experiment) -> list[dict]:
    """The pairs of the study as rows of the experiment's CSV (see module doc)."""
    from dem.config import config_from_dict, with_overrides

    if experiment.dem_model is None:
        raise SystemExit(f"studies.fidelity pairs: {experiment.source}: has no DEM model ([dem] config) to check "
                         "the design runs against")
    pairs = paired_runs(doc, runs).get("fine", {}).get(PAIRS_FINE_MODEL, [])
    if not pairs:
        raise SystemExit(f"studies.fidelity pairs: no done pairs of {PAIRS_DESIGN} and {PAIRS_FINE_MODEL} yet "
                         "(`status` lists them)")
    base = config_from_dict(experiment.dem_model)
    by_name = {r.name: r for r in runs}
    rows = []
    for p in pairs:
        design = _flat(run_config(doc, by_name[p["design_run"]]))
        params = {spec.name: float(design[spec.dem_field]) for spec in experiment.parameters}
        expected = _flat(with_overrides(base, experiment.dem_overrides(params)))
        for key, value in expected.items():
            if key not in IGNORED_FIELDS and design[key] != value:
                raise SystemExit(
                    f"studies.fidelity pairs: design run {p['design_run']} is not {experiment.source}'s DEM model at "
                    f"its parameters: {key} = {design[key]!r} in the run, {value!r} in the experiment; point the "
                    f"experiment's [dem] config at the model of series {PAIRS_DESIGN} (or rerun that series)")
        rows.append({**params, RATES[0]: p["design_rate_kg_s"], RATES[1]: p["fine_rate_kg_s"],
                     STDERRS[0]: p["design_se_kg_s"], STDERRS[1]: p["fine_se_kg_s"], GROUP: p["group"]})
    return rows


def pairs_csv(rows: list[dict], names: list[str]) -> str:
    buf = io.StringIO()
    buf.write(f"# paired runs of studies/fidelity (python -m studies.fidelity pairs): design {PAIRS_DESIGN}, "
              f"fine {PAIRS_FINE_MODEL}, one group per point\n")
    w = csv.DictWriter(buf, fieldnames=[*names, *RATES, *STDERRS, GROUP], lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def check_over(doc: dict, path: str | Path, experiment) -> None:
    """The experiment's ``[correction] over`` must name the parameters of the study's ratio model
    (``ratio_box``): the CSV's groups are its points, and a model over other fields would be fitted on pairs
    grouped for another."""
    import tomllib

    with open(path, "rb") as fh:
        correction = tomllib.load(fh).get("correction", {})
    over = correction.get("over")
    fields = {spec.name: spec.dem_field for spec in experiment.parameters}
    want = list(ratio_box(doc))
    have = [fields.get(n, n) for n in (over if over is not None else fields)]
    if sorted(have) != sorted(want):
        raise SystemExit(f"studies.fidelity pairs: --experiment {path}: [correction] over is {have} as DEM fields, the "
                         f"study's ratio model (point_sets.pairs.ratio_box) is over {want}; make them the same")
    from bayescal.emulator.surrogate import LENGTH_SCALE_BOUNDS

    floor = float(correction.get("ratio_length_scale_min", LENGTH_SCALE_BOUNDS[0]))
    if floor != ratio_length_scale_min(doc):
        raise SystemExit(f"studies.fidelity pairs: --experiment {path}: [correction] ratio_length_scale_min is "
                         f"{floor:g}, the study's (point_sets.pairs.ratio_length_scale_min) {ratio_length_scale_min(doc):g}; "
                         "make them the same")


def load_for_pairs(path: str | Path):
    """The experiment without the pairs of its correction: the file this command writes may be the one its
    ``[correction] paired_runs`` names, and need not exist yet (everything else is checked as usual)."""
    import tomllib

    from bayescal.errors import ExperimentConfigError
    from bayescal.experiment.config import experiment_from_dict

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
        for key in ("paired_runs", "pairs", "pairs_file", "pairs_sha256", "over", "factor_by", "ratio_length_scale_min"):
            doc.get("correction", {}).pop(key, None)
        return experiment_from_dict(doc, base_dir=path.resolve().parent, source=str(path))
    except (OSError, tomllib.TOMLDecodeError, ExperimentConfigError) as e:
        raise SystemExit(f"studies.fidelity pairs: --experiment {path}: {e}") from None


def cmd_pairs(doc: dict, runs: list, args) -> int:
    experiment = load_for_pairs(args.experiment)
    check_over(doc, args.experiment, experiment)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise SystemExit(f"studies.fidelity pairs: --out {out}: folder {out.parent} does not exist")
    rows = pairs_rows(doc, runs, experiment)
    atomic.write_text(out, pairs_csv(rows, experiment.names))
    print(f"{out}: {len(rows)} pairs")
    return 0
