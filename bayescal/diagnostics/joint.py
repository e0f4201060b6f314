"""``bayescal analyse`` and ``bayescal validate`` on a joint posterior: each experiment's own, then together.

A joint posterior (:mod:`bayescal.joint.posterior`) holds one posterior file per experiment, its marginal
model at the joint draws. :func:`analyse_joint` runs :func:`bayescal.diagnostics.analysis.analyse_posterior`
on each into ``OUT/KEY/`` (the effects and Sobol' indices of that experiment's own measured quantity in its
own sigma_meas; the posterior's shape is the joint posterior's) and writes ``OUT/joint_analysis.json`` with
every experiment's measurement, prediction at the posterior and conflict check and the fit's cross-experiment
checks. :func:`validate_joint` reruns each experiment's own simulator at the same posterior members
(:func:`bayescal.diagnostics.validate.run_validation` into ``OUT/KEY/``; members are the same draws, so they
are matched by their parameter values) and answers "does one parameter set reproduce every experiment?":
a member does when its simulator result is inside every experiment's band (each band the marginal one, the
shared errors folded in). An experiment whose simulator cannot be run is said in one line, with the reason,
and the others are still validated.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

from dem import atomic

from bayescal.errors import BayescalError
from bayescal.joint.posterior import JointPosterior, experiment_summary, summary_lines

MATCH_DIGITS = 9  # a member's parameter values, rounded so, identify it across the experiments' validations


def analyse_joint(jp: JointPosterior, out_dir: str | Path, log: Callable[[str], None] | None = None,
                  **kw: Any) -> dict:
    """Each experiment's analysis into ``out_dir/KEY`` and the joint document (module doc); ``kw`` go to
    :func:`bayescal.diagnostics.analysis.analyse_posterior`. Returns it with ``verdict.sentences`` (each
    experiment's, prefixed by its name, then the joint lines) and ``files``."""
    from bayescal.diagnostics.analysis import analyse_posterior

    log = log or (lambda s: None)
    out_dir = Path(out_dir)
    per, sentences, files = {}, [], []
    summary = experiment_summary(jp)
    for k in jp.keys:
        log(f"{k}: analysing its own posterior file {jp.members[k].name}")
        res = analyse_posterior(jp.members[k], jp.member_dir(out_dir, k), log=log, **kw)
        per[k] = {**summary[k], "analysis": str(jp.member_dir(out_dir, k) / "analysis.json"),
                  "verdicts": {n: v["reported_as"] for n, v in res["verdict"]["parameters"].items()}}
        sentences += [f"{k}: {s}" for s in res["verdict"]["sentences"]]
        files += res["files"]
    joint_lines = summary_lines(jp)
    doc = {"joint": jp.name, "posterior": str(jp.path), "experiments": per, "shared": jp.shared,
           "joint_checks": jp.checks, "verdict": {"sentences": sentences + joint_lines, "joint_lines": joint_lines}}
    path = out_dir / "joint_analysis.json"
    atomic.write_text(path, json.dumps(doc, indent=2, default=str) + "\n")
    doc["files"] = files + [str(path)]
    return doc


def _key(params: dict, names: list[str]) -> tuple:
    return tuple(round(float(params[n]), MATCH_DIGITS) for n in names)


def validate_joint(jp: JointPosterior, k: int, out_dir: str | Path, *, simulator: str | None = None,
                   experiment: str | Path | None = None, log: Callable[[str], None] | None = None,
                   **kw: Any) -> dict:
    """Each experiment's validation into ``out_dir/KEY`` and ``out_dir/joint_validation.json`` (module doc).
    ``experiment``: the joint file the posterior was fitted on (each experiment's simulator runs from it);
    ``kw`` go to :func:`bayescal.diagnostics.validate.run_validation`. Returns the joint document."""
    from bayescal.diagnostics.validate import run_validation

    log = log or (lambda s: None)
    if simulator is not None:
        raise BayescalError(f"--simulator: {jp.path} is a joint posterior of {', '.join(jp.keys)}, each run by its own "
                            f"experiment's simulator; drop --simulator (or validate one experiment's file, e.g. "
                            f"{jp.members[jp.keys[0]].name})")
    views = {}
    if experiment is not None:
        from bayescal.joint.config import is_joint_file, load_joint
        from bayescal.joint.model import member_experiment

        if not is_joint_file(experiment):
            raise BayescalError(f"--experiment {experiment}: {jp.path} is a joint posterior; give the joint file "
                                f"([joint] table) it was fitted on")
        cfg = load_joint(experiment)
        if cfg.keys != jp.keys:
            raise BayescalError(f"--experiment {experiment}: its experiments {cfg.keys} are not the posterior's "
                                f"{jp.keys}; give the joint file it was fitted on")
        views = {key: member_experiment(cfg, key) for key in jp.keys}
    out_dir = Path(out_dir)
    results, not_run = {}, {}
    for key in jp.keys:
        try:
            results[key] = run_validation(jp.members[key], k, jp.member_dir(out_dir, key), experiment=views.get(key),
                                          log=log, **kw)
        except BayescalError as e:
            not_run[key] = str(e)
            log(f"warning: validate: cannot rerun {key}'s simulator, its experiment is not validated: {e}")
    names = jp.names
    sets: dict[tuple, dict] = {}
    for key, res in results.items():
        for r in res["rows"]:
            if r["kind"] != "posterior":
                continue
            s = sets.setdefault(_key(r["params"], names), {"params": r["params"], "inside_band": {}})
            s["inside_band"][key] = r["inside_band"]
    rows = []
    for s in sets.values():
        ib = s["inside_band"]
        judged = len(ib) == len(jp.keys) and None not in ib.values()
        rows.append({**s, "reproduces_all": all(ib.values()) if judged else None})
    n_all = sum(r["reproduces_all"] is True for r in rows)
    lines = [f"{key}: {res['measurement_check']['verdict']} ({res['measurement_check']['n_inside']} of "
             f"{res['measurement_check']['n_points']} posterior members inside its band)" for key, res in results.items()]
    lines += [f"{key}: not validated: {why}" for key, why in not_run.items()]
    if not_run:
        lines.append(f"one parameter set reproducing every experiment: not judged ({', '.join(not_run)} not run)")
    else:
        lines.append(f"one parameter set reproducing every experiment: {n_all} of {len(rows)} posterior members are "
                     f"inside every experiment's band" + ("" if n_all else " (none: the experiments are not reproduced "
                                                                           "together by the simulators)"))
    doc = {"joint": jp.name, "posterior": str(jp.path), "experiments": {key: {"validation": str(
        jp.member_dir(out_dir, key) / "validation.json"), "measurement_check": res["measurement_check"],
        "surrogate_check": res["surrogate_check"]} for key, res in results.items()}, "not_run": not_run,
        "members": rows, "n_reproducing_all": n_all, "lines": lines}
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "joint_validation.json"
    atomic.write_text(path, json.dumps(doc, indent=2, default=str) + "\n")
    doc["files"] = [f for res in results.values() for f in res["files"]] + [str(path)]
    return doc
