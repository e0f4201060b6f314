"""The joint calibration file's checks (bayescal.joint.config) and a joint posterior's rebuilt model
(bayescal.joint.posterior.joint_model) on the two-outlet stand-ins of bayescal.testing.

Every bad input of a joint file is one line naming the file and the field, raised when the file is read,
before any surrogate is fitted; its [fit] by the same schema and rules as an experiment file's [fit]."""

from __future__ import annotations

import json

import pytest
from test_bayescal_joint_outputs import KEYS, standin

from bayescal.cli import main
from bayescal.errors import ExperimentConfigError
from bayescal.joint.config import load_joint

JOINT = '[joint]\nname = "two_outlets"\nexperiments = ["outlet_35mm.toml", "outlet_20mm.toml"]\n'


@pytest.fixture
def folder(tmp_path):
    """The two stand-ins' experiment files (no campaigns: nothing here may need one)."""
    for k, o in zip(KEYS, (0.035, 0.020)):
        (tmp_path / f"{k}.toml").write_text(standin(k, o))
    return tmp_path


def refusal(folder, body: str) -> str:
    """The one-line error of the joint file ``body`` + JOINT (the body first, so that a top-level key stays
    top-level), starting with the file."""
    path = folder / "joint.toml"
    path.write_text(body + JOINT)
    with pytest.raises(ExperimentConfigError) as e:
        load_joint(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    return msg


@pytest.mark.parametrize("body, needles", [
    ('[fit]\nwalkers = "x"\n', ("fit.walkers", "integer")),
    ("[fit]\nwalkers = 7\n", ("fit.walkers = 7", "even")),
    ("[fit]\nwalkers = 4\n", ("fit.walkers = 4", ">= 6 (2 x 2 parameters + 2)")),
    ("[fit]\nensembles = 0\n", ("fit.ensembles = 0", ">= 1")),
    ("[fit]\nmax_steps = 100\n", ("fit.max_steps = 100", "fit.block_steps = 200")),  # block_steps from the primary
    ("[fit]\nblock_steps = 1000\n", ("fit.max_steps = 400", "fit.block_steps = 1000")),
    ("[fit]\nwalker = 12\n", ("fit.walker", "did you mean fit.walkers")),
    ("fit = 3\n", ("fit:", "[fit] table")),
])
def test_joint_fit_settings_are_checked_as_an_experiment_files(folder, body, needles):
    """The primary's [fit] with the joint file's keys replacing its own is checked as one [fit] table would
    be (types, ranges, unknown keys; walkers even and >= 2 x parameters + 2; max_steps >= block_steps, also
    when only one of them comes from the joint file)."""
    msg = refusal(folder, body)
    for needle in needles:
        assert needle in msg, msg


def test_a_bad_joint_fit_is_refused_before_any_campaign_is_opened(folder, capsys):
    """`bayescal fit JOINT.toml` refuses walkers = 7 in one line (exit 2) from the file alone: the campaigns do
    not exist here, and the error names the field, not them."""
    (folder / "joint.toml").write_text(JOINT + "[fit]\nwalkers = 7\n")
    assert main(["fit", str(folder / "joint.toml"), "--out", str(folder / "post.nc"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "fit.walkers = 7" in err and "campaign" not in err, err


@pytest.mark.parametrize("table, needles", [
    ("experiments = 3", ("shared[0].experiments", "list of [experiment] names", "got 3")),
    ('experiments = "outlet_35mm"', ("shared[0].experiments", "list of [experiment] names")),
    ("experiments = [1, 2]", ("shared[0].experiments", "list of [experiment] names")),
    ("sigma = inf", ("shared[0].sigma", "finite number > 0")),
    ("sigma = nan", ("shared[0].sigma", "finite number > 0")),
    ("sigma = 0.05\nfactor = inf", ("shared[0].factor", "finite number > 0")),
    ("name = 3", ("shared[0].name", "string")),
])
def test_bad_shared_tables_are_refused_in_one_line(folder, table, needles):
    """A [[shared]] table's experiments must be a list of [experiment] names (a string is not split into
    letters, a number is not a TypeError), its sigma and factor finite and > 0, its name a string."""
    body = '[[shared]]\nkind = "correction"\n' + ("" if "sigma" in table else "sigma = 0.05\n") + table + "\n"
    msg = refusal(folder, body)
    for needle in needles:
        assert needle in msg, msg


def test_plan_on_a_joint_posterior_with_a_shared_discrepancy(folder, capsys):
    """A joint posterior fitted with a shared *discrepancy* (no factor: the table refuses one) is rebuilt with
    the user's [[shared]] table exactly (bayescal.joint.posterior.joint_model), so `bayescal plan` on it runs
    and conditions a candidate under that discrepancy on the measured values that share it."""
    from bayescal.joint.posterior import joint_model, joint_posterior

    for k in KEYS:
        assert main(["design", str(folder / f"{k}.toml"), "--workers", "1", "-q"]) == 0
    (folder / "joint.toml").write_text(JOINT + '\n[[shared]]\nname = "common"\nkind = "discrepancy"\nsigma = 0.05\n'
                                               'note = "a model error both outlets share"\n')
    post = folder / "post" / "posterior.nc"
    assert main(["fit", str(folder / "joint.toml"), "--out", str(post), "-q"]) in (0, 1)
    assert joint_model(joint_posterior(post)).config.shared == load_joint(folder / "joint.toml").shared
    (folder / "cands.toml").write_text('[candidates.again]\nexperiment = "outlet_20mm.toml"\nsigma_rel = 0.01\n')
    capsys.readouterr()
    assert main(["plan", str(post), str(folder / "cands.toml"), "--draws", "50", "--inner", "200", "--json",
                 str(folder / "plan.json")]) == 0
    assert "under the shared error 'common'" in capsys.readouterr().out
    row = json.loads((folder / "plan.json").read_text())["ranking"][0]
    assert row["status"] == "ready" and row["shared_errors"] == ["common"] and row["eig_nats"] > 0
