"""`bayescal plan`: rank candidate experiments by the information each is expected to give about today's
posterior (:mod:`bayescal.planning.eig`), from a posterior file and a candidates file
(:mod:`bayescal.planning.candidates`).

Everything that can be refused (the files, every candidate's experiment and campaign, the derived quantity,
the number of draws) is checked before a surrogate is fitted or an EIG computed. The table: per candidate
its EIG about the parameters (nats, +- its Monte Carlo standard error), the expected posterior sd of every
parameter after it (beside today's), optionally the EIG about a derived quantity, and the DEM runs its
surrogate rests on; candidates that cannot be computed yet say what they need.

A candidate that shares an error with the posterior's experiments. In a joint posterior a ``[[shared]]`` error
(:mod:`bayescal.joint.config`: a common factor F (1 + epsilon), epsilon ~ N(0, s^2), over the experiments it
names) was learnt from their measurements D too, so for a candidate under it epsilon is not new noise: its
predictive given theta is the Gaussian conditional of the joint model y ~ N(m', C) (:mod:`bayescal.joint.model`)
given the earlier values, mean m'_c + C_co C_oo^-1 (y_o - m'_o), variance C_cc - C_co C_oo^-1 C_oc (e.g.
Rasmussen & Williams 2006, Gaussian Processes for Machine Learning, eq. A.6), where taking it as independent
(variance C_cc) overstates the candidate's noise and understates its EIG. That conditional is not built here
yet, so such a candidate (its experiment named by a ``[[shared]]`` error of the posterior's joint file) is
refused in one line before any compute (:func:`refuse_shared`), rather than given a wrong EIG.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bayescal.errors import BayescalError
from bayescal.planning.candidates import Prepared, build_model, load_candidates, prepare
from bayescal.planning.eig import EIGResult, nested_mc_eig

DEFAULT_OUTER = 1000  # outer draws (simulated measurements) per candidate
DEFAULT_INNER = 4000  # inner draws (the evidence and the re-weighted posterior)
_FUNCS = {"log": np.log, "exp": np.exp, "sqrt": np.sqrt, "abs": np.abs}
_BINOPS = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide, ast.Pow: np.power}


def derived_quantity(expr: str, names: list[str]) -> Callable[[np.ndarray], np.ndarray]:
    """A derived quantity of the parameters from an arithmetic expression of their names (+ - * / **,
    log, exp, sqrt, abs, numbers), e.g. ``"rho"`` or ``"rho * (1 - mu0)"``; BayescalError naming what is
    wrong. Parsed with :mod:`ast`, never evaluated as Python."""
    try:
        tree = ast.parse(expr, mode="eval").body
    except SyntaxError:
        raise BayescalError(f"--quantity {expr!r}: not an arithmetic expression of {', '.join(names)}") from None

    def check(node: ast.AST) -> None:
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            check(node.left), check(node.right)
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            check(node.operand)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS \
                and len(node.args) == 1 and not node.keywords:
            check(node.args[0])
        elif isinstance(node, ast.Name):
            if node.id not in names:
                raise BayescalError(f"--quantity {expr!r}: {node.id!r} is not a parameter ({', '.join(names)})")
        elif not (isinstance(node, ast.Constant) and isinstance(node.value, (int, float))):
            raise BayescalError(f"--quantity {expr!r}: only + - * / **, {', '.join(_FUNCS)}, numbers and the "
                                f"parameter names are allowed")

    check(tree)

    def value(node: ast.AST, theta: np.ndarray) -> np.ndarray:
        if isinstance(node, ast.BinOp):
            return _BINOPS[type(node.op)](value(node.left, theta), value(node.right, theta))
        if isinstance(node, ast.UnaryOp):
            v = value(node.operand, theta)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.Call):
            return _FUNCS[node.func.id](value(node.args[0], theta))
        if isinstance(node, ast.Name):
            return theta[:, names.index(node.id)]
        return np.full(theta.shape[0], float(node.value))

    return lambda theta: value(tree, np.atleast_2d(theta))


def _progress_bar(total: int, enabled: bool):
    import sys

    from tqdm import tqdm

    return tqdm(total=total, unit="sample", desc="plan (outer samples)", file=sys.stderr, disable=not enabled,
                leave=False)


def refuse_shared(prepared: list[Prepared], bundle: Any, source: str) -> None:
    """A one-line BayescalError for a ready candidate whose experiment a ``[[shared]]`` error of the
    posterior's joint file names (the module doc: its EIG would need that error's conditional)."""
    import json

    shared = json.loads(bundle.idata.posterior.attrs.get("joint", "{}")).get("shared", [])
    for p in prepared:
        if p.status != "ready":
            continue
        for s in shared:
            if p.experiment.name in s["members"]:
                raise BayescalError(
                    f"{source}: candidates.{p.spec.name}.experiment: experiment {p.experiment.name!r} is under the "
                    f"shared error {s['name']!r} ([[shared]] of the posterior's joint file), which its measurements "
                    f"have informed; its EIG would need that error conditioned on them and is not computed: give a "
                    f"candidate experiment outside [[shared]] {s['name']!r}, or plan against a posterior fitted "
                    f"without it")


def plan_experiments(posterior: str | Path, candidates: str | Path, *, n_outer: int = DEFAULT_OUTER,
                     n_inner: int = DEFAULT_INNER, seed: int = 0, quantity: str | None = None,
                     progress: bool = False, log: Callable[[str], None] | None = None) -> dict:
    """Rank the candidates of ``candidates`` against the posterior file ``posterior``: the JSON-able document
    of the module doc, its rows best first (ready candidates by EIG, then the ones that need runs), with
    ``table`` the text `bayescal plan` prints."""
    from bayescal.inference.netcdf import load_posterior

    log = log or (lambda s: None)
    bundle = load_posterior(posterior)
    exp = bundle.experiment
    names = exp.names
    plan = load_candidates(candidates)
    q = derived_quantity(quantity, names) if quantity else None
    if n_outer + n_inner > bundle.draws.shape[0]:
        raise BayescalError(f"{posterior} has {bundle.draws.shape[0]} draws, fewer than --draws {n_outer} + "
                            f"{n_inner} inner draws; ask for fewer")
    prepared = [prepare(c, exp, plan.min_pilot_runs) for c in plan.candidates]  # every check before compute
    refuse_shared(prepared, bundle, plan.source)
    ready = [p for p in prepared if p.status == "ready"]
    rows = []
    with _progress_bar(n_outer * len(ready), progress) as bar:
        for k, p in enumerate(ready):
            model = build_model(p, names, bundle.draws, log=log)
            log(f"{p.spec.name}: {p.n_runs} runs of {p.campaign}; measurement sd {model.sigma:.4g} {p.spec.unit} "
                f"({p.spec.sigma_source})")
            res = nested_mc_eig(bundle.draws, model.predictive, n_outer=n_outer, n_inner=n_inner, seed=seed + k,
                                names=names, quantity=q, quantity_name=quantity, progress=bar.update)
            rows.append(_ready_row(p, model, res))
    rows.sort(key=lambda r: -r["eig_nats"])
    rows += [{"name": p.spec.name, "label": p.spec.label, "status": "needs", "needs": p.message,
              "experiment": str(p.spec.experiment_file), "n_runs": p.n_runs} for p in prepared if p.status != "ready"]
    doc = {"posterior": str(posterior), "candidates_file": str(candidates), "description": plan.description,
           "parameters": names, "units": {pp.name: pp.unit for pp in exp.parameters},
           "sd_now": {n: float(v) for n, v in zip(names, bundle.draws.std(axis=0, ddof=1))},
           "n_outer": n_outer, "n_inner": n_inner, "seed": seed, "quantity": quantity,
           "estimator": "nested Monte Carlo over posterior draws, disjoint outer/inner sets, inner set reused and "
                        "jackknife bias-corrected (bayescal.planning.eig)", "ranking": rows}
    doc["table"] = plan_table(doc)
    return doc


def _ready_row(p: Prepared, model: Any, res: EIGResult) -> dict:
    prov = model.provenance
    return {"name": p.spec.name, "label": p.spec.label, "status": "ready", "quantity": p.spec.quantity,
            "unit": p.spec.unit, "sigma": model.sigma, "sigma_source": p.spec.sigma_source, "note": p.spec.note,
            "experiment": str(p.spec.experiment_file), "campaign": p.campaign, "n_runs": p.n_runs,
            "dem_versions": prov.get("dem_versions"), "surrogate": prov.get("surrogate"),
            "notes": model.notes + res.notes, **res.as_dict()}


def _sd(v: float) -> str:
    return f"{v:.3g}"


def plan_table(doc: dict) -> str:
    """The ranking as text: one line per candidate, then the notes and the candidates that need runs."""
    names = doc["parameters"]
    q = doc.get("quantity")
    head = ["rank", "candidate", "EIG (nats)"] + [f"sd {n} ({doc['units'].get(n) or '-'})" for n in names]
    if q:
        head.append(f"EIG about {q}")
    head.append("DEM runs")
    lines, notes = [], []
    ready = [r for r in doc["ranking"] if r["status"] == "ready"]
    lines.append(["", "today", ""] + [_sd(doc["sd_now"][n]) for n in names] + ([""] if q else []) + [""])
    for i, r in enumerate(ready, 1):
        row = [str(i), r["label"], f"{r['eig_nats']:.3f} ± {r['mc_se_nats']:.3f}"]
        row += [_sd(r["sd_after"][n]) for n in names]
        if q:
            row.append(f"{r['eig_quantity_nats']:.3f}")
        row.append(str(r["n_runs"]))
        lines.append(row)
        notes.append(f"{r['label']}: {r['quantity']} ± {r['sigma']:.4g} {r['unit']} ({r['sigma_source']}); its "
                     f"surrogate rests on {r['n_runs']} DEM runs of {r['campaign']} (DEM "
                     f"{', '.join(r.get('dem_versions') or ['?'])}); EIG bias-corrected by {r['bias_nats']:+.3f}, "
                     f"re-weighted draws' median ESS {r['ess_median']:.0f}")
        notes += [f"  note: {n}" for n in r["notes"]]
    width = [max(len(str(x[j])) for x in [head] + lines) for j in range(len(head))]
    fmt = lambda row: "  ".join(str(v).ljust(w) for v, w in zip(row, width)).rstrip()  # noqa: E731
    out = [fmt(head)] + [fmt(r) for r in lines]
    out.append(f"(expected posterior sd after each candidate, E_y[sd(theta | data, y)]; nested Monte Carlo "
               f"over {doc['n_outer']} outer x {doc['n_inner']} inner posterior draws, ± its Monte Carlo "
               f"standard error)")
    out += notes
    for r in doc["ranking"]:
        if r["status"] != "ready":
            out.append(f"{r['label']}: {r['needs']}")
    return "\n".join(out)
