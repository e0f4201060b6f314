"""Every output command on a joint posterior describes every experiment (issue 30 item 1): the two-outlet
silo stand-ins of bayescal.testing (35 mm and 20 mm, 16 runs each) with a shared 5 % correction, fitted
through `bayescal fit JOINT.toml`, then analyse, plot, export-sets, validate and report on it."""

from __future__ import annotations

import csv
import json

import pytest

from bayescal.cli import main
from bayescal.testing import two_outlet_rate

KEYS = ("outlet_35mm", "outlet_20mm")
FIT = "\n[fit]\nwalkers = 12\nblock_steps = 200\nmax_steps = 400\nautocorr_multiple = 10\ngp_restarts = 1\n" \
      "prior_draws = 400\nensembles = 2\n"


def standin(name: str, outlet_m: float) -> str:
    rate = float(two_outlet_rate(0.4, 3000.0, outlet_m))
    return (f'[experiment]\nname = "{name}"\n[simulator]\nname = "bayescal.testing:{name}"\n'
            f'[parameters.mu0]\nlow = 0.05\nhigh = 0.8\n[parameters.rho]\nlow = 1500.0\nhigh = 5500.0\nunit = "kg/m³"\n'
            f'[measurement]\nrate_kg_s = {rate}\nsigma_kg_s = {0.01 * rate}\n[correction]\nfactor = 1.0\nsigma = 0.0\n'
            f'[design]\nn = 16\nreplicates = 1\nseed = 3\nstore = "{name}.sqlite"\n' + FIT)


@pytest.fixture(scope="module")
def joint(tmp_path_factory):
    """(folder, joint file, joint posterior) of the two-outlet stand-ins with a shared correction."""
    d = tmp_path_factory.mktemp("joint_outputs")
    for k, o in zip(KEYS, (0.035, 0.020)):
        (d / f"{k}.toml").write_text(standin(k, o))
        assert main(["design", str(d / f"{k}.toml"), "--workers", "1", "-q"]) == 0
    (d / "joint.toml").write_text('[joint]\nname = "two_outlets"\nexperiments = ["outlet_35mm.toml", '
                                  '"outlet_20mm.toml"]\n\n[[shared]]\nname = "common"\nkind = "correction"\n'
                                  'sigma = 0.05\n')
    post = d / "post" / "posterior.nc"
    assert main(["fit", str(d / "joint.toml"), "--out", str(post), "-q"]) in (0, 1)
    return d, d / "joint.toml", post


def test_each_experiment_has_its_own_posterior_file(joint):
    """Beside the joint posterior, each experiment's own file in the single layout, its stored experiment the
    marginal one (the shared 5 % folded into its correction, as its attributes say)."""
    from bayescal.inference.netcdf import load_posterior

    _, _, post = joint
    for k in KEYS:
        b = load_posterior(post.with_suffix(f".joint.{k}.nc"))
        assert b.experiment.name == k and b.experiment.correction.sigma == pytest.approx(0.05)
        assert float(b.idata.posterior.attrs["correction_sigma"]) == pytest.approx(0.05)
        assert b.idata.posterior.attrs["joint_member"] == k


def test_analyse_describes_every_experiment(joint, capsys):
    d, _, post = joint
    out = d / "analysis"
    capsys.readouterr()
    assert main(["analyse", str(post), "--out", str(out), "--n-base", "64", "-q"]) == 0
    text = capsys.readouterr().out
    doc = json.loads((out / "joint_analysis.json").read_text())
    assert list(doc["experiments"]) == list(KEYS)
    for k in KEYS:
        assert json.loads((out / k / "analysis.json").read_text())["experiment"] == k
        assert f"{k}: measured " in text and any(ln.startswith(f"{k}: ") and "determined" in ln for ln in text.splitlines())
    assert "joint check: the best joint parameter set" in text and "cross check:" in text


def test_plot_draws_every_experiment(joint):
    d, _, post = joint
    assert main(["plot", str(post), "--out", str(d / "plots"), "--only", "predictive"]) == 0
    assert all((d / "plots" / k / "predictive.png").is_file() for k in KEYS)


def test_export_sets_gives_every_experiments_prediction(joint):
    """One row per set with each experiment's predicted value, sd and z; the marginal sd includes the shared
    5 % (so z stays O(1) across the posterior, where each experiment's own 1 % alone would give |z| ~ 10)."""
    d, _, post = joint
    out = d / "sets"
    assert main(["export-sets", str(post), "--out", str(out), "--n-members", "3", "-q"]) == 0
    rows = list(csv.DictReader((out / "sets.csv").open()))
    assert [r["set"] for r in rows] == ["median", "member 1", "member 2", "member 3"]
    for k in KEYS:
        assert all(abs(float(r[f"{k}_z"])) < 4 for r in rows), rows
        assert all(float(r[f"{k}_predictive_sd"]) > 0.04 * float(r[f"{k}_value"]) for r in rows)
        assert (out / k / "sets.json").is_file()
    doc = json.loads((out / "sets.json").read_text())
    assert set(doc["experiments"]) == set(KEYS) and all("contact_conventions" in v for v in doc["experiments"].values())


def test_validate_reruns_every_experiment(joint, capsys):
    d, _, post = joint
    out = d / "post" / "validation"
    capsys.readouterr()
    assert main(["validate", str(post), "--k", "2", "--k-outside", "0", "--no-references", "--out", str(out),
                 "--workers", "1", "-q"]) == 0
    text = capsys.readouterr().out
    doc = json.loads((out / "joint_validation.json").read_text())
    assert set(doc["experiments"]) == set(KEYS) and not doc["not_run"] and len(doc["members"]) == 2
    assert all(set(m["inside_band"]) == set(KEYS) for m in doc["members"])
    assert "one parameter set reproducing every experiment: " in text
    capsys.readouterr()
    assert main(["validate", str(post), "--k", "2", "--out", str(d / "v2"), "--simulator",
                 "bayescal.testing:outlet_35mm"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--simulator" in err and "joint posterior" in err


def test_report_of_the_joint_file(joint):
    """`bayescal report JOINT.toml`: the joint section (measurements, predictions, the cross-experiment checks,
    the joint validation), then each experiment's own sections."""
    d, path, post = joint
    html = d / "report" / "report.html"
    assert main(["report", str(path), "--posterior", str(post), "--out", str(html), "--no-analysis", "-q"]) == 0
    page = html.read_text()
    assert "Joint calibration: two_outlets" in page and "Does one parameter set reproduce every experiment?" in page
    for k in KEYS:
        assert f'id="{k}"' in page and f'id="{k}-design"' in page and f'id="{k}-conflict"' in page
    if (d / "post" / "validation" / "joint_validation.json").is_file():
        assert "Joint validation" in page


def test_plan_conditions_a_candidate_under_a_shared_error(joint, capsys):
    """A candidate experiment under the posterior's [[shared]] error is planned with its predictive conditioned
    on the measured values that share it (bayescal.planning.plan): it runs and reports so, the same against
    an experiment's own file of the joint posterior (the same draws and seed: the same EIG); such a file
    without its joint posterior beside it is refused in one line, before any surrogate is fitted."""
    import shutil

    d, _, post = joint
    (d / "cands.toml").write_text('[candidates.again]\nexperiment = "outlet_20mm.toml"\nsigma_rel = 0.01\n')
    args = ["--draws", "50", "--inner", "200"]
    capsys.readouterr()
    assert main(["plan", str(post), str(d / "cands.toml"), *args, "--json", str(d / "plan.json")]) == 0
    text = capsys.readouterr().out
    assert "under the shared error 'common'" in text and "outlet_35mm, outlet_20mm" in text
    row = json.loads((d / "plan.json").read_text())["ranking"][0]
    assert row["status"] == "ready" and row["shared_errors"] == ["common"] and row["eig_nats"] > 0
    member = post.with_suffix(".joint.outlet_20mm.nc")
    assert main(["plan", str(member), str(d / "cands.toml"), *args, "--json", str(d / "plan_member.json")]) == 0
    assert json.loads((d / "plan_member.json").read_text())["ranking"][0]["eig_nats"] == pytest.approx(
        row["eig_nats"], rel=1e-9)
    alone = d / "alone"
    alone.mkdir(exist_ok=True)
    for f in (member, member.with_suffix(".surrogate.json")):
        shutil.copy(f, alone / f.name)
    capsys.readouterr()
    assert main(["plan", str(alone / member.name), str(d / "cands.toml"), *args]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "not beside it" in err and "plan against the joint posterior" in err
    assert "GP on" not in captured.out + captured.err
