"""The whole-chain validation's study commands (studies/fidelity/chain.py) on the shipped posterior, with made-up
run summaries in a copy of the study: no DEM run. chain-series writes the members as a point-set series of the
paper's procedure; chain-check passes runs that scatter as the chain says and fails runs 5 % off it (a
correction 5 % too high)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
POSTERIOR = REPO / "results/proppant_column/validation/posterior.nc"


@pytest.fixture
def chain_study(tmp_path, monkeypatch):
    from studies.fidelity import study

    toml = tmp_path / "study.toml"
    shutil.copy(study.STUDY, toml)
    monkeypatch.setattr(study, "STUDY", toml)
    monkeypatch.setattr(study, "HERE", tmp_path)  # the runs' folders: tmp_path/runs, none done
    return toml


def _series(k=3, along="mu0"):
    from studies.fidelity import chain, study

    doc, runs = study.load_study(study.STUDY)
    return chain.cmd_chain_series(doc, runs, SimpleNamespace(posterior=str(POSTERIOR), k=k, along=along))


def _check(out):
    from studies.fidelity import chain, study

    doc, runs = study.load_study(study.STUDY)
    rc = chain.cmd_chain_check(doc, runs, SimpleNamespace(posterior=str(POSTERIOR), out=str(out)))
    return rc, json.loads((out / "chain.json").read_text())


def test_chain_series_writes_members_off_the_pairs_and_chain_check_judges_them_either_way(chain_study, tmp_path,
                                                                                          capsys):
    from bayescal.diagnostics.chain import PAIR_DISTANCE_MIN, distance_to_pairs
    from bayescal.inference.netcdf import load_posterior
    from studies.fidelity import chain, study

    assert _series() == 0
    doc, runs = study.load_study(chain_study)
    members = [r for r in runs if r.series == chain.CHAIN_SERIES]
    fine = [r for r in runs if r.series == "pairs_fine_emptying"][0]
    exp = load_posterior(POSTERIOR).experiment
    assert [r.name for r in members] == [f"chain_validation-p{k:02d}-d3-s1" for k in range(3)]
    theta = np.array([[r.overrides[p.dem_field] for p in exp.parameters] for r in members])
    # every calibrated field per point, the rest the paper's procedure exactly as its pairs ran it, the bed
    # holding their mass (60000 grains at 2000 kg/m3, 1.7 kg) at each member's density
    own = {p.dem_field for p in exp.parameters} | {"run.seed", "particles.count"}
    assert all({k: v for k, v in r.overrides.items() if k not in own}
               == {k: v for k, v in fine.overrides.items() if k not in own} for r in members)
    assert [r.overrides["particles.count"] for r in members] == [round(60000 * 2000.0 / rho) for rho in
                                                                 (r.overrides["particles.density_kg_m3"]
                                                                  for r in members)]
    assert np.all(distance_to_pairs(exp, theta)[0] >= PAIR_DISTANCE_MIN)
    assert theta[0, 0] < theta[1, 0] < theta[2, 0]  # spread along mu0
    assert _series() == 0 and "(unchanged)" in capsys.readouterr().out

    out = tmp_path / "chain"
    rc, pending = _check(out)
    assert rc == 0 and pending["verdict"]["consistent"] is None and pending["verdict"]["n_pending"] == 3
    lift = pending["lift_factor"]  # the constant part of f at each member
    assert len(lift) == 3

    def write_runs(z, scale=1.0):
        for r, row, zi, li in zip(members, pending["rows"], z, lift):
            rate = scale * (row["predicted_kg_s"] + zi * row["predicted_sd_kg_s"]) / li
            r.folder.mkdir(parents=True, exist_ok=True)
            (r.folder / "summary.json").write_text(json.dumps({"status": "ok", "rate_kg_s": rate,
                                                               "rate_stderr_kg_s": 0.0005}))

    write_runs([0.9, -0.6, 1.1])  # scattering as the chain says
    rc, right = _check(out)
    assert rc == 0 and right["verdict"]["consistent"] is True, right["verdict"]
    assert [round(r["z"], 1) for r in right["rows"]] == [0.9, -0.6, 1.1]
    assert "Whole-chain check: **consistent**" in (out / "chain.md").read_text()
    write_runs([0.9, -0.6, 1.1], scale=1 / 1.05)  # the chain's correction 5 % too high
    rc, wrong = _check(out)
    assert rc == 1 and wrong["verdict"]["consistent"] is False and max(abs(r["z"]) for r in wrong["rows"]) > 2.5
    # with its runs there, other members are refused rather than orphaning them
    with pytest.raises(SystemExit, match="exists with the points"):
        _series(k=4)


def test_chain_series_refuses_a_bad_request_in_one_line(chain_study):
    before = chain_study.read_text()
    for kw, needle in (({"k": 2}, "--k must be >= 3"), ({"along": "mu"}, "--along 'mu' is not a parameter")):
        with pytest.raises(SystemExit) as e:
            _series(**kw)
        assert needle in str(e.value) and "\n" not in str(e.value)
    assert chain_study.read_text() == before


def test_the_chain_lifts_each_member_by_the_factor_at_its_friction(tmp_path):
    # with [correction.factor_by] (the shipped column's) the constant part of f depends on mu0: a 3 mm run is
    # lifted to the measurement's scale by the factor at its own member (a knot, a midpoint, beyond the end);
    # with one constant factor, by that number
    import tomllib

    from bayescal.experiment.config import load_experiment
    from studies.fidelity.chain import lift_factors

    column = REPO / "experiments" / "proppant_column.toml"
    by = tomllib.loads(column.read_text())["correction"]["factor_by"]
    exp = load_experiment(column, resolve_dem=False)
    theta = [[by["at"][0], 0.01, 2000.0, 0.5], [(by["at"][0] + by["at"][1]) / 2, 0.01, 2000.0, 0.5],
             [0.8, 0.05, 2500.0, 0.5]]
    np.testing.assert_allclose(lift_factors(exp, theta), [by["factor"][0], (by["factor"][0] + by["factor"][1]) / 2,
                                                          by["factor"][-1]], rtol=1e-12)
    text = column.read_text()
    start, end = text.index("\n[correction.factor_by]\n"), text.index("\n# ---- design ----")
    text = text[:start] + text[end:]
    text = text.replace('paired_runs = "proppant_column_pairs.csv"',
                        f'factor = 1.242\nsigma = 0.018\npaired_runs = "{REPO / "experiments" / "proppant_column_pairs.csv"}"')
    (tmp_path / "constant.toml").write_text(text)
    np.testing.assert_allclose(lift_factors(load_experiment(tmp_path / "constant.toml", resolve_dem=False), theta),
                               1.242, rtol=1e-12)
