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
names) was learnt from their measured values y_D too, so for a candidate y_c under it (a new measurement of
what one of those experiments measures) epsilon is not new noise. Given theta, the joint model has (y_D, y_c)
jointly normal (:mod:`bayescal.joint.model`: means F m(theta), each value's own variance on the diagonal, the
rank-one term s^2 m' m'^T over the group; exactly normal given theta, y being linear in epsilon), so

    p(y_c | theta, y_D) = N(m'_c + C_cD C_DD^-1 (y_D - m'_D),  C_cc - C_cD C_DD^-1 C_Dc)

(Rasmussen & Williams 2006, Gaussian Processes for Machine Learning, eq. A.6;
:meth:`bayescal.joint.model.JointModel.conditional`), with epsilon integrated out. That is what the EIG
needs, exactly: the quantity wanted is the conditional mutual information I(theta; y_c | y_D) = E[log
p(y_c | theta, y_D) - log p(y_c | y_D)] over p(theta, y_c | y_D) (Cover & Thomas 2006, Elements of
Information Theory, 2nd ed., eq. 2.61), and by the chain rule p(theta, y_c | y_D) = p(theta | y_D) p(y_c |
theta, y_D) and p(y_c | y_D) = E_{theta ~ p(theta | y_D)} p(y_c | theta, y_D). The posterior draws are
p(theta | y_D) under that same joint model, so :func:`bayescal.planning.eig.nested_mc_eig` with p(y | theta)
:= p(y_c | theta, y_D) estimates I(theta; y_c | y_D) with no further approximation, and its re-weighted
draws are p(theta | y_D, y_c), since p(y_D, y_c | theta) = p(y_D | theta) p(y_c | theta, y_D). Taking
instead N(m'_c, C_cc), as if epsilon were drawn anew, is the EIG of another model, one in which the
candidate shares nothing with y_D: it discards what y_D told about epsilon (and the conditional mean's
dependence on theta through m'_D), and it is wrong in either direction: too low where y_D has pinned epsilon
and the candidate's sensitivity to theta differs from theirs (tests/calibration/test_bayescal_planning.py:
0.12 nats against the exact 1.23), too high for a candidate with their sensitivity, whose difference from
them is little more than noise. The EIG is about theta: epsilon is a
nuisance, integrated out, and what the candidate tells about it alone is not counted.

What this assumes, as the plan does for every candidate: the candidate's own errors (its measurement, its
surrogate's GP error, its own correction and discrepancy) are independent of the earlier values' given
theta. For a repeat of an experiment already in the posterior the GP error at theta and the own correction
are in fact common to both, which no candidate's EIG here models (typically overstating a repeat's EIG).
A candidate measuring a further observable of a shared experiment's campaign is independent given theta in
the joint model (shared errors act on the measured values only) and is computed as any other.

Given one experiment's own file of a joint posterior (``<stem>.joint.KEY.nc``: the same draws, its shared
errors folded in as if independent), the joint posterior beside it gives the conditioning. Refused, in one
line before any surrogate is fitted (:func:`shared_conditioning`), only such a file whose joint posterior is
not beside it: which errors its experiments share is then unknown.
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


def shared_conditioning(prepared: list[Prepared], bundle: Any) -> tuple[Any, dict[str, list[str]]]:
    """(the joint model of the measured values, {candidate: the shared errors it is under}) for the ready
    candidates whose experiment's measured value a ``[[shared]]`` error of the posterior names, read from the
    joint posterior (the posterior itself, or the one beside an experiment's own file of it); (None, {}) when
    there are none. Before any surrogate is fitted; the one refusal of the module doc in one line."""
    from bayescal.joint.posterior import joint_model, joint_posterior

    measured = [p for p in prepared if p.status == "ready" and p.spec.quantity == p.experiment.measurement.quantity]
    a = bundle.idata.posterior.attrs
    if not measured or not ("joint_member" in a or "joint_experiments" in a):
        return None, {}
    path = bundle.path
    if "joint_member" in a:
        path = bundle.path.parent / str(a.get("joint_posterior", ""))
        if not path.is_file():
            raise BayescalError(f"{bundle.path}: experiment {a['joint_member']!r}'s own file of the joint posterior "
                                f"{path.name}, which is not beside it, so the errors its experiments share are "
                                f"unknown; plan against the joint posterior (refit the joint file if it is gone)")
    jp = joint_posterior(path)
    under = {}
    for p in measured:
        errors = [s["name"] for s in jp.shared if p.experiment.name in s["members"]]
        if errors:
            under[p.spec.name] = errors
    return (joint_model(jp) if under else None), under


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
    joint, under = shared_conditioning(prepared, bundle)
    cols = [names.index(n) for n in joint.experiment.names] if joint is not None else None
    ready = [p for p in prepared if p.status == "ready"]
    rows = []
    with _progress_bar(n_outer * len(ready), progress) as bar:
        for k, p in enumerate(ready):
            shared, key = under.get(p.spec.name), p.experiment.name
            factor = float(joint.factor[joint.keys.index(key)]) if shared else 1.0
            model = build_model(p, names, bundle.draws, log=log, factor=factor)
            log(f"{p.spec.name}: {p.n_runs} runs of {p.campaign}; measurement sd {model.sigma:.4g} {p.spec.unit} "
                f"({p.spec.sigma_source})")
            predictive = model.predictive
            if shared:  # the module doc: conditioned on the measured values that share an error with it
                predictive = lambda th, key=key, mod=model.measured: joint.conditional(  # noqa: E731
                    np.atleast_2d(th)[:, cols], key, mod)
                groups = [s for s in joint.config.shared if s.name in shared]
                sharing = [e for e in joint.keys if any(e in s.members for s in groups)]
                model.notes.append(f"under the shared error {', '.join(map(repr, shared))} of the posterior: its "
                                   f"predictive given the parameters is conditioned on the measured values of "
                                   f"{', '.join(sharing)} (the joint model's Gaussian conditional)")
            res = nested_mc_eig(bundle.draws, predictive, n_outer=n_outer, n_inner=n_inner, seed=seed + k,
                                names=names, quantity=q, quantity_name=quantity, progress=bar.update)
            rows.append({**_ready_row(p, model, res), "shared_errors": shared or []})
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
            **res.as_dict(), "notes": model.notes + res.notes}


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
