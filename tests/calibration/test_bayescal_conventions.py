"""Contact conventions travel with the numbers (issue 29 item 6): a campaign records the conventions its
simulator computes, the posterior carries them, and export-sets writes them beside the sets and warns in one
line when the code a DEM file is for computes its contacts otherwise; one line of the experiment calibrates
in LIGGGHTS' conventions."""

from __future__ import annotations

import json

import pytest

from bayescal_helpers import experiment_text

from bayescal.campaign import conventions as cc
from bayescal.cli import main

LIGGGHTS_LINE = '[dem.overrides]\ncontact = { rolling_model = "cdt_liggghts", tangential_cap = "spring" }\n'
FIT = ["--walkers", "16", "--max-steps", "500", "--block-steps", "500"]


def _ridge(params, seed, threads=1):
    from bayescal.testing import beverloo_ridge

    return beverloo_ridge(params, seed)


def ridge_dem_defaults(params, seed, threads=1):
    """The cheap analytic ridge, declaring the built-in DEM's default conventions (as DemSimulator does)."""
    return _ridge(params, seed, threads)


def ridge_liggghts(params, seed, threads=1):
    """The same, declaring LIGGGHTS 3.8's conventions."""
    return _ridge(params, seed, threads)


ridge_dem_defaults.contact_conventions = cc.dem_conventions({})
ridge_liggghts.contact_conventions = cc.dem_conventions({"contact": cc.LIGGGHTS_CONTACT})


def test_the_defaults_against_liggghts_and_edem():
    assert cc.dem_conventions({}) == {"code": "bayescal built-in DEM", "model": "hertz_mindlin", "rolling_model": "cdt",
                                      "tangential_cap": "total", "wall_stiffness": "sphere_radius",
                                      "shear_geometry": "projected", "damping_velocity": "half_step"}
    assert [k for k, _, _ in cc.differences(cc.dem_conventions({}), cc.LIGGGHTS_38)] == ["rolling_model",
                                                                                         "tangential_cap"]
    assert cc.differences(cc.dem_conventions({}), cc.EDEM) == []
    assert cc.mismatch_warning("edem_materials.csv", cc.dem_conventions({}), cc.EDEM) is None
    line = cc.mismatch_warning("liggghts.in", cc.dem_conventions({}), cc.LIGGGHTS_38)
    assert line.startswith("warning: liggghts.in is for LIGGGHTS 3.8") and "\n" not in line
    assert "1.8 %" in line and "+0.2 %" in line and 'rolling_model = "cdt_liggghts"' in line


def test_one_line_calibrates_in_liggghts_conventions(write_experiment):
    """`[dem.overrides] contact = {...}` (docs/export-sets.md): the built-in DEM then computes LIGGGHTS' forms,
    the model passes the DEM's own checks at every corner, and the conventions say so."""
    from bayescal.campaign.runner import DemSimulator
    from bayescal.experiment.config import load_experiment

    exp = load_experiment(write_experiment(extra=LIGGGHTS_LINE))
    sim = DemSimulator(exp)
    sim.check()
    conv = cc.simulator_conventions(sim, exp)
    assert conv["rolling_model"] == "cdt_liggghts" and conv["tangential_cap"] == "spring"
    assert cc.differences(conv, cc.LIGGGHTS_38) == []
    assert [k for k, _, _ in cc.differences(conv, cc.EDEM)] == ["rolling_model", "tangential_cap"]
    default = load_experiment(write_experiment("default.toml"))
    assert cc.simulator_conventions(DemSimulator(default), default)["rolling_model"] == "cdt"
    assert exp.config_hash() != default.config_hash()  # another model: another campaign


@pytest.mark.parametrize("simulator, warned, quiet", [("ridge_dem_defaults", "liggghts.in", "edem_materials.csv"),
                                                      ("ridge_liggghts", "edem_materials.csv", "liggghts.in")])
def test_recorded_carried_and_warned(tmp_path, write_experiment, capsys, simulator, warned, quiet):
    from bayescal.campaign.store import CampaignStore

    cfg = write_experiment(n=10)
    sim = ["--simulator", f"test_bayescal_conventions:{simulator}", "--workers", "1"]
    assert main(["-q", "design", str(cfg), "--no-progress", *sim]) == 0
    declared = globals()[simulator].contact_conventions
    with CampaignStore.open(tmp_path / "toy_campaign.sqlite") as store:
        assert json.loads(store.meta()["contact_conventions"]) == declared
        assert store.conventions() == declared
    post = tmp_path / "posterior.nc"
    assert main(["-q", "fit", str(cfg), "--out", str(post), *FIT]) in (0, 1)
    from bayescal.inference.netcdf import read_idata

    assert json.loads(read_idata(post).posterior.attrs["contact_conventions"]) == declared
    capsys.readouterr()
    out = tmp_path / "sets"
    assert main(["export-sets", str(post), "--out", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    warnings = [e for e in err if e.startswith("warning:") and "contact laws" in e]
    assert len(warnings) == 1 and warnings[0].startswith(f"warning: {warned} is for"), err
    assert not any(quiet in w for w in warnings)
    doc = json.loads((out / "sets.json").read_text())["contact_conventions"]
    assert doc["calibrated"] == declared
    assert doc["targets"]["liggghts.in"]["rolling_model"] == "cdt_liggghts"
    assert bool(doc["targets"][warned]["differs"]) and doc["targets"][quiet]["differs"] == []
    head = (out / "liggghts.in").read_text().split("# ---- set")[0]
    assert "Contact conventions of the calibration: " in head
    assert ("DIFFERENT (rolling_model, tangential_cap)" in head) == (warned == "liggghts.in")


def test_a_simulator_that_says_nothing_is_unknown_not_guessed(tmp_path, write_experiment, capsys):
    """A function plug-in without contact_conventions: nothing recorded, export-sets says it cannot compare."""
    from bayescal.campaign.store import CampaignStore

    cfg = write_experiment(n=10)
    sim = ["--simulator", "bayescal.testing:beverloo_ridge", "--workers", "1"]
    assert main(["-q", "design", str(cfg), "--no-progress", *sim]) == 0
    with CampaignStore.open(tmp_path / "toy_campaign.sqlite") as store:
        assert "contact_conventions" not in store.meta() and store.conventions() is None
    post = tmp_path / "posterior.nc"
    assert main(["-q", "fit", str(cfg), "--out", str(post), *FIT]) in (0, 1)
    capsys.readouterr()
    assert main(["export-sets", str(post), "--out", str(tmp_path / "sets")]) == 0
    err = capsys.readouterr().err
    assert "records no contact conventions" in err and "warning: liggghts.in" not in err
    doc = json.loads((tmp_path / "sets" / "sets.json").read_text())["contact_conventions"]
    assert doc["calibrated"] is None


def test_stores_and_posteriors_from_before_the_record(tmp_path):
    """Written before conventions were recorded: the built-in DEM's are those of the stored DEM model, the
    LIGGGHTS preset's LIGGGHTS 3.8's, anything else unknown."""

    class Exp:
        dem_model = {"contact": {"tangential_cap": "spring"}}

    assert cc.conventions_for("dem", Exp())["tangential_cap"] == "spring"
    assert cc.conventions_for("dem", Exp())["rolling_model"] == "cdt"
    assert cc.conventions_for("liggghts", Exp()) == cc.LIGGGHTS_38
    assert cc.conventions_for("command", Exp()) is None
    assert cc.from_record(None) is None and cc.from_record("not json") is None
