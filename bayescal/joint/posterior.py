"""Reading a joint posterior back: which experiments it holds and each one's own posterior file.

A posterior file is joint when its attributes hold ``joint_experiments`` (:func:`bayescal.joint.fit.joint_inference_data`).
The commands that describe a posterior (analyse, plot, export-sets, validate, report) then run on every
experiment's own file, ``<stem>.joint.KEY.nc`` (:func:`bayescal.joint.fit.member_path`), and add what only the
joint fit has: its conflict checks (``joint_checks``) and its shared errors (``joint``). :func:`joint_model`
rebuilds the joint likelihood's model of the measured values from the file (what `bayescal plan` conditions a
candidate under a shared error on).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bayescal.errors import BayescalError
from bayescal.joint.fit import member_path


@dataclass(frozen=True)
class JointPosterior:
    """A joint posterior file: its path, name, experiments (primary first) with their own files, the joint
    checks and the resolved joint file (every experiment's document, the shared errors)."""

    path: Path
    name: str
    keys: list[str]
    names: list[str]  # the joint parameters, in the primary's order
    members: dict[str, Path]
    checks: dict
    config: dict

    @property
    def shared(self) -> list[dict]:
        return list(self.config.get("shared", []))

    def member_dir(self, out: str | Path, key: str) -> Path:
        """Where a command writes experiment ``key``'s outputs under its --out folder."""
        return Path(out) / key


def joint_posterior(path: str | Path) -> JointPosterior | None:
    """The joint posterior at ``path``, or None for a single experiment's (a one-line error when an
    experiment's own file is missing: a joint posterior written before they were)."""
    from bayescal.inference.netcdf import read_idata

    path = Path(path)
    a = read_idata(path).posterior.attrs
    if "joint_experiments" not in a:
        return None
    keys = list(json.loads(a["joint_experiments"]))
    members = {k: member_path(path, k) for k in keys}
    for k, p in members.items():
        if not p.is_file():
            raise BayescalError(f"{path}: joint posterior without experiment {k!r}'s own posterior file {p.name} (written "
                                f"by `bayescal fit JOINT.toml` since it describes every experiment); refit the joint file")
    cfg = json.loads(a.get("joint", "{}"))
    return JointPosterior(path=path, name=str(cfg.get("name") or path.stem), keys=keys,
                          names=list(json.loads(a["parameter_names"])), members=members,
                          checks=json.loads(a.get("joint_checks", "{}")), config=cfg)


def member_partners(attrs: Any) -> list[str] | None:
    """The other experiments of the joint posterior whose own file has these posterior attributes (it carries
    ``joint_member``, :func:`bayescal.joint.fit.member_inference_data`), or None for a single experiment's
    posterior. Read from the fit's provenance ``joint_campaigns`` (every experiment's campaign by key), which
    each member file holds, so that an analysis of the member names them without the joint file beside it."""
    key = attrs.get("joint_member")
    if key is None:
        return None
    return [k for k in json.loads(attrs.get("joint_campaigns", "{}")) if k != key]


def experiment_summary(jp: JointPosterior) -> dict[str, dict]:
    """Per experiment of a joint posterior: its measured value and sd (unit, quantity), its prediction at the
    joint posterior (median and central 90 % of ``rate_model__KEY``: the corrected model value with the shared
    factors), its standardized residual at the best joint parameter set and its prior-data check (both from
    the fit's ``joint_checks``, :mod:`bayescal.joint.checks`)."""
    import numpy as np

    from bayescal.inference.netcdf import read_idata

    idata = read_idata(jp.path)
    best = jp.checks.get("best_joint_set", {})
    out = {}
    for k in jp.keys:
        obs = idata.observed_data[f"rate__{k}"]
        pred = np.asarray(idata.posterior[f"rate_model__{k}"].values, dtype=float).ravel()
        q05, q50, q95 = (float(v) for v in np.quantile(pred, [0.05, 0.5, 0.95]))
        out[k] = {"quantity": str(obs.attrs.get("quantity", "rate")), "unit": str(obs.attrs.get("units", "")),
                  "measured": float(obs.values[0]), "sigma": float(obs.attrs.get("sigma_kg_s", float("nan"))),
                  "predicted_median": q50, "predicted_90": [q05, q95],
                  "z_at_best_joint_set": best.get("z", {}).get(k),
                  "prior_data_check": jp.checks.get("per_experiment", {}).get(k, {}),
                  "posterior_file": str(jp.members[k])}
    return out


def summary_lines(jp: JointPosterior) -> list[str]:
    """One line per experiment (measured, predicted, its checks) and the fit's joint check lines: what every
    command given a joint posterior says about the experiments together."""
    lines = []
    for k, s in experiment_summary(jp).items():
        c = s["prior_data_check"]
        z = s["z_at_best_joint_set"]
        lines.append(f"{k}: measured {s['measured']:.4g} ± {s['sigma']:.2g} {s['unit']}, predicted at the joint "
                     f"posterior {s['predicted_median']:.4g} (90 % {s['predicted_90'][0]:.4g} to "
                     f"{s['predicted_90'][1]:.4g})" + ("" if z is None else f", z {z:+.2f} at the best joint set")
                     + ("" if not c else f"; prior-data check p = {c.get('prior_predictive_tail_p', float('nan')):.3g}"
                        + (" (CONFLICT)" if c.get("conflict") else "")))
    return lines + list(jp.checks.get("lines", []))


def joint_model(jp: JointPosterior) -> Any:
    """The :class:`bayescal.joint.model.JointModel` of the measured values of a joint posterior: its stored joint
    file (every experiment's resolved document, the shared errors) and each experiment's surrogate (beside its
    own posterior file), as the fit built it: the stored shared errors are read back as the [[shared]] tables
    they came from (:func:`bayescal.joint.config.shared_table`), so they are the user's exactly. Only the
    measured values' predictions and covariance are meant to be used (the experiments' further observables are
    left out); one-line BayescalError when a file is missing."""
    from bayescal.experiment.config import experiment_from_dict
    from bayescal.inference.likelihood import PosteriorModel
    from bayescal.inference.netcdf import load_posterior
    from bayescal.joint.config import make_joint, shared_table
    from bayescal.joint.model import JointModel

    docs = jp.config.get("experiments", [])
    exps = [experiment_from_dict(d, base_dir=None, source=f"{jp.path} (stored experiment {k})")
            for k, d in zip(jp.keys, docs)]
    config = make_joint(exps, [shared_table(s) for s in jp.shared], name=jp.name, source=str(jp.path))
    members = {e.name: PosteriorModel(dataclasses.replace(e, observables=()),
                                      load_posterior(jp.members[e.name]).surrogate) for e in exps}
    return JointModel(config, members)
