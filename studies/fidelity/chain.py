"""Validation of the whole chain (issue 27 item 4): the paper's procedure at posterior members that are no pair
point, against the shipped calibration's corrected prediction f(theta) mu(theta) with its full sd.

    P=results/proppant_column/validation/posterior.nc
    python -m studies.fidelity chain-series --posterior $P [--k 3] [--along mu0]
    python -m studies.fidelity run --series chain_validation      # the DEM runs, ~2-3 h each on one core
    python -m studies.fidelity chain-check --posterior $P --out results/proppant_column/chain

``chain-series`` picks the members (:func:`bayescal.diagnostics.chain.pick_chain_members`: quantiles of
``--along`` across the posterior, none within its stated distance of a pair point) and writes them into
study.toml as ``[point_sets.chain_members]`` (every calibrated DEM field per point) and ``[series.chain_validation]``,
a copy of PAIRS_FINE_MODEL's model (the paper's emptying of 3 mm grains, rate from the linear fit over 20-80 %
discharged) over those points, between the markers below (replaced whole, refused once any of its runs exists
with other points). Its bed holds the paper's 1.7 kg at each member's density (``hold_mass_density_kg_m3``: the
pairs' 60000 grains times their density over the member's), as the experiment did: the chain carries the density
as W ~ rho at a fixed bed with the ratio learnt at the pairs' density, and these runs check that too. It prints
each member's predicted rate and sd and starts no run.

``chain-check`` reads the done runs of that series, each member's rate the mean of its seeds with the seed
scatter pooled over the procedure's repeated sets (:func:`studies.fidelity.pairs.fit_se`,
:func:`studies.fidelity.pairs.pooled_relative_sd`: the end-to-end sets and the members' own seeds), lifts it to
the measurement's scale by the experiment's constant correction factor (the grain size and stiffness, the part
of f the 3 mm runs do not contain), and judges it with :func:`bayescal.diagnostics.chain.chain_check`. Writes
``chain.json`` and ``chain.md`` into ``--out``; exit status 1 when the verdict is NOT consistent.

Conditional on the size and stiffness factor (its mean cancels in the lift; its own check is the direct 1 mm
run, ``direct_1mm``), and on the paper's procedure at 3 mm being the fine model the ratio was trained on.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dem import atomic
from studies.fidelity import study
from studies.fidelity.pairs import PAIRS_FINE_MODEL, end_to_end_groups, fit_se, pooled_relative_sd, seed_groups
from studies.fidelity.records import done_runs

CHAIN_SERIES = "chain_validation"
CHAIN_POINTS = "chain_members"
CHAIN_SEEDS = [1]  # one seed a member: its scatter is the procedure's pooled one (module doc)
BLOCK_START = "# ---- whole-chain validation: written by `python -m studies.fidelity chain-series`, do not edit ----"
BLOCK_END = "# ---- end of the whole-chain validation ----"
DENSITY = "particles.density_kg_m3"
MODEL_KEYS = ("set", "diameters_m", "scale_count", "checkpoint_every_s", "overrides")  # what makes the fine model


def _toml(value) -> str:
    """A TOML value of the types the block holds (bool, int, float, str, list, inline table)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{ " + ", ".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in value.items()) + " }"


def _posterior(path: str):
    """The posterior bundle, a one-line SystemExit when it cannot be read."""
    from bayescal.errors import BayescalError
    from bayescal.inference.netcdf import load_posterior

    try:
        return load_posterior(path)
    except (BayescalError, OSError, ValueError) as e:
        raise SystemExit(f"studies.fidelity: --posterior {path}: {e}") from None


def lift_factors(experiment, theta) -> np.ndarray:
    """The constant part of f (grain size x stiffness) at each row of theta: what lifts a 3 mm run to the
    measurement's scale. The experiment's ``factor``, or its ``[correction.factor_by]`` at each member."""
    from bayescal.emulator.correction import correction_for

    corr = correction_for(experiment)
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    if hasattr(corr, "constant_at"):
        return corr.constant_at(theta)[0]
    return np.full(theta.shape[0], float(experiment.correction.factor))


def _lift_text(lift: np.ndarray) -> str:
    return f"{lift[0]:g}" if np.all(lift == lift[0]) else "by member (" + ", ".join(f"{v:.4g}" for v in lift) + ")"


def member_rows(experiment, members: list[dict]) -> list[list[float]]:
    """The members' parameters in the experiment's order, rounded as a point set rounds them
    (:func:`studies.fidelity.study.point_set`): the values the runs get and the predictions are made at."""
    return [[round(m["params"][n], study.POINT_DECIMALS) for n in experiment.names] for m in members]


def block_text(doc: dict, experiment, members: list[dict], predictions: list[dict]) -> str:
    """The study.toml block of the members' point set and series (module doc)."""
    fields = [p.dem_field for p in experiment.parameters]
    box = {f: [float(lo), float(hi)] for f, lo, hi in zip(fields, experiment.lows, experiment.highs)}
    from bayescal.diagnostics.chain import PAIR_DISTANCE_MIN

    fine = doc["series"][PAIRS_FINE_MODEL]
    lift = lift_factors(experiment, member_rows(experiment, members))
    lines = [BLOCK_START,
             f"# {len(members)} posterior members along {members[0]['along']} (quantiles "
             + ", ".join(f"{m['quantile']:.2f}" for m in members) + "), each the draw of the 95 % region nearest",
             f"# the quantile and none within {PAIR_DISTANCE_MIN:g} of a pair point (unit box of the ratio's "
             "parameters); the chain's prediction f mu at the", f"# measurement's scale, and over the constant "
             f"factor {_lift_text(lift)} what the 3 mm run should give:"]
    for k, (m, p) in enumerate(zip(members, predictions)):
        rej = m["rejected"]
        lines.append(f"#   p{k:02d}: f mu = {p['predicted_kg_s']:.4f} +- {p['predicted_sd_kg_s']:.4f} kg/s (run "
                     f"~{p['predicted_kg_s'] / lift[k]:.4f}), nearest pair {m['nearest_pair']} at "
                     f"{m['distance_to_pair']:.2f}"
                     + (f"; {rej['n']} nearer draw(s) rejected, within the distance of {', '.join(rej['pairs'])}"
                        if rej["n"] else ""))
    lines += [f"[point_sets.{CHAIN_POINTS}]", "n = 0", "seed = 0", f"box = {_toml(box)}",
              f"extra = {_toml(member_rows(experiment, members))}", "",
              f"[series.{CHAIN_SERIES}]", "priority = 9",
              "description = " + _toml("whole-chain validation: the paper's emptying of 1.7 kg at 3 mm at posterior "
                                       f"members that are no pair point (the model of {PAIRS_FINE_MODEL})"),
              f'points = "{CHAIN_POINTS}"', f"seeds = {_toml(CHAIN_SEEDS)}"]
    lines += [f"{key} = {_toml(fine[key])}" for key in MODEL_KEYS if key in fine]
    lines += ["# the paper's 1.7 kg at every member's density: the count of the pairs' bed (at their density) x "
              "that density / the member's", f"hold_mass_density_kg_m3 = {_toml(_pairs_density(doc))}"]
    return "\n".join(lines + [BLOCK_END]) + "\n"


def _pairs_density(doc: dict) -> float:
    """The density PAIRS_FINE_MODEL's runs have (its set's; its overrides' where they give one)."""
    spec = doc["series"][PAIRS_FINE_MODEL]
    return float(spec.get("overrides", {}).get(DENSITY, doc["sets"][spec["set"]][DENSITY]))


def _replace_block(text: str, block: str) -> str:
    """study.toml's text with the generated block replaced (or appended when it has none)."""
    if BLOCK_START in text:
        head, rest = text.split(BLOCK_START, 1)
        if BLOCK_END not in rest:
            raise SystemExit(f"study.toml: the whole-chain block has no end marker {BLOCK_END!r}; remove the block")
        return head + block + rest.split(BLOCK_END, 1)[1].lstrip("\n")
    return text.rstrip("\n") + "\n\n" + block


def cmd_chain_series(doc: dict, runs: list, args) -> int:
    from bayescal.diagnostics.chain import chain_check, check_member_request, pick_chain_members
    from bayescal.diagnostics.validate import posterior_model
    from bayescal.errors import BayescalError

    if PAIRS_FINE_MODEL not in doc["series"]:
        raise SystemExit(f"studies.fidelity chain-series: study.toml has no series {PAIRS_FINE_MODEL} to copy the "
                         "model of")
    bundle = _posterior(args.posterior)
    exp = bundle.experiment
    try:
        check_member_request(exp, args.k, args.along)
        members = pick_chain_members(bundle, args.k, args.along)
    except BayescalError as e:
        raise SystemExit(f"studies.fidelity chain-series: {e}") from None
    theta = np.array(member_rows(exp, members))
    pred = chain_check(posterior_model(bundle), theta, [math.nan] * len(members), [math.nan] * len(members),
                       [f"p{k:02d}" for k in range(len(members))])["rows"]
    text = study.STUDY.read_text()
    new = _replace_block(text, block_text(doc, exp, members, pred))
    started = [r.name for r in runs if r.series == CHAIN_SERIES
               and (r.folder.exists() or r.folder.with_name(r.folder.name + ".partial").exists())]
    if new != text and started:
        raise SystemExit(f"studies.fidelity chain-series: run {started[0]} of {CHAIN_SERIES} exists with the points "
                         f"study.toml holds now; these members differ (another posterior or --k / --along), so they "
                         f"would not match it: keep them, or move the series' runs away first")
    atomic.write_text(study.STUDY, new)
    _, now = study.load_study(study.STUDY)  # the block loads, and its runs are those printed
    print(f"{study.STUDY}: [series.{CHAIN_SERIES}] over [point_sets.{CHAIN_POINTS}]"
          + ("" if new != text else " (unchanged)") + "; start its runs with `python -m studies.fidelity run "
          f"--series {CHAIN_SERIES}` (not started here)")
    for m, p, r in zip(members, pred, [r for r in now if r.series == CHAIN_SERIES]):
        rej = m["rejected"]
        print(f"  {r.name}: " + ", ".join(f"{n} {v:g}" for n, v in zip(exp.names, theta[int(r.point[1:])]))
              + f" ({m['along']} quantile {m['quantile']:.2f}): predicted {p['predicted_kg_s']:.4f} +- "
              f"{p['predicted_sd_kg_s']:.4f} kg/s; nearest pair {m['nearest_pair']} at {m['distance_to_pair']:.2f}"
              + (f"; rejected {rej['n']} nearer draw(s) within the distance of {', '.join(rej['pairs'])}" if rej["n"]
                 else ""))
    return 0


def member_rates(doc: dict, runs: list, experiment) -> tuple[np.ndarray, list[str], list[list[str]], dict]:
    """Per point of the chain series: its parameters (n, d) in the experiment's order, label, done runs, and
    (columns ``rate_kg_s`` / ``stderr_kg_s``, nan where none is done) its mean rate and standard error at the
    runs' own scale, with the pooled seed scatter used."""
    points: dict[str, list] = {}
    for r in runs:
        if r.series == CHAIN_SERIES:
            points.setdefault(r.point, []).append(r)
    done = {r.name: (r, s) for r, s in done_runs(runs, CHAIN_SERIES)}
    groups, training = end_to_end_groups(doc, runs)
    own = [[done[r.name][1]["rate_kg_s"] for r in items if r.name in done] for items in points.values()]
    rel_sd, dof = pooled_relative_sd(seed_groups(groups, training) + [g for g in own if len(g) > 1])
    theta, labels, names, rate, se = [], [], [], [], []
    for point, items in points.items():
        theta.append([float(items[0].overrides[p.dem_field]) for p in experiment.parameters])
        labels.append(point)
        ok = [done[r.name] for r in items if r.name in done]
        names.append([r.name for r, _ in ok])
        m, s, _ = fit_se(ok, rel_sd if dof else None) if ok else (math.nan, math.nan, 0)
        rate.append(m)
        se.append(s)
    return np.array(theta), labels, names, {"rate_kg_s": np.array(rate), "stderr_kg_s": np.array(se),
                                            "seed_relative_sd": rel_sd if dof else None, "seed_dof": dof}


def cmd_chain_check(doc: dict, runs: list, args) -> int:
    from bayescal.diagnostics.chain import chain_check, chain_text
    from bayescal.diagnostics.validate import posterior_model

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise SystemExit(f"studies.fidelity chain-check: --out {out}: not a folder")
    spec = doc["series"].get(CHAIN_SERIES)
    if spec is None:
        raise SystemExit(f"studies.fidelity chain-check: study.toml has no series {CHAIN_SERIES}; write it first with "
                         "`python -m studies.fidelity chain-series --posterior P`")
    fine = doc["series"][PAIRS_FINE_MODEL]
    differ = [k for k in MODEL_KEYS if spec.get(k) != fine.get(k)]
    if differ:
        raise SystemExit(f"studies.fidelity chain-check: series {CHAIN_SERIES} is not {PAIRS_FINE_MODEL}'s model "
                         f"({differ[0]} differs): its runs are not what the ratio model was trained on; rewrite it "
                         "with chain-series (its runs must then be redone)")
    bundle = _posterior(args.posterior)
    exp = bundle.experiment
    theta, labels, names, rates = member_rates(doc, runs, exp)
    lift = lift_factors(exp, theta)  # the constant part of f: grain size x stiffness (module doc)
    result = chain_check(posterior_model(bundle), theta, lift * rates["rate_kg_s"], lift * rates["stderr_kg_s"], labels)
    for row, n in zip(result["rows"], names):
        row["runs"] = n
    result.update(series=CHAIN_SERIES, fine_model=PAIRS_FINE_MODEL, posterior=str(args.posterior),
                  lift_factor=[float(v) for v in lift], seed_relative_sd=rates["seed_relative_sd"], seed_dof=rates["seed_dof"],
                  note=("runs of the paper's procedure at 3 mm, their rates and seed scatter times the experiment's "
                        f"constant correction factor {_lift_text(lift)} (grain size x stiffness; its mean cancels, so this check "
                        "is conditional on it, its sd stays in the variance); f and s_f at each member as in the "
                        "likelihood; emulator-only check: `bayescal validate`"))
    text = chain_text(result, exp.names) + (f"\n\nRuns of {CHAIN_SERIES} (the model of {PAIRS_FINE_MODEL}) times "
                                            f"{_lift_text(lift)}; seed scatter pooled: relative sd "
                                            + ("-" if rates["seed_relative_sd"] is None else
                                               f"{rates['seed_relative_sd']:.4f} on {rates['seed_dof']} dof") + ".")
    out.mkdir(parents=True, exist_ok=True)
    atomic.write_files({out / "chain.json": json.dumps(result, indent=2) + "\n", out / "chain.md": text + "\n"})
    print(text)
    return 1 if result["verdict"]["consistent"] is False else 0
