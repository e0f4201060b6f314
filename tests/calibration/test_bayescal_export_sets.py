"""`bayescal export-sets` on the shipped posterior: the median and spread members as sets.csv / sets.json, a
LIGGGHTS snippet and an EDEM-style material table."""

from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from bayescal_helpers import REPO

from bayescal.cli import main

SHIPPED = REPO / "results" / "proppant_silo" / "validation"
POSTERIOR = SHIPPED / "posterior.nc"

pytestmark = pytest.mark.skipif(not (POSTERIOR.exists() and POSTERIOR.with_suffix(".surrogate.json").exists()),
                                reason="the shipped posterior results/proppant_silo/validation/posterior.nc is absent")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("sets")
    assert main(["-q", "export-sets", str(POSTERIOR), "--out", str(out), "--validation",
                 str(SHIPPED / "validation.json")]) == 0
    return out


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_median_inside_the_box_and_members_distinct(exported):
    from bayescal.inference.netcdf import load_posterior

    exp = load_posterior(POSTERIOR).experiment
    rows = _rows(exported / "sets.csv")
    assert [r["kind"] for r in rows] == ["median"] + ["member"] * 6  # K = the validation's --k 6
    theta = np.array([[float(r[n]) for n in exp.names] for r in rows])
    assert np.all(theta >= exp.lows) and np.all(theta <= exp.highs)
    unit = exp.to_unit(theta)
    gaps = [np.linalg.norm(unit[i] - unit[j]) for i in range(len(unit)) for j in range(i)]
    assert min(gaps) > 0.1  # spread over the posterior, not piled at the mode


def test_members_are_the_validated_points(exported):
    rows = _rows(exported / "sets.csv")
    val = json.loads((SHIPPED / "validation.json").read_text())
    dem = {r["label"]: r["dem_rate_kg_s"] for r in val["rows"] if r["kind"] == "posterior"}
    assert rows[0]["validated"] == "False" and rows[0]["dem_rate_kg_s"] == ""
    for r in rows[1:]:
        assert r["validated"] == "True"
        assert float(r["dem_rate_kg_s"]) == pytest.approx(dem[r["validation_point"]], rel=1e-12)


def test_predicted_rates_are_the_corrected_surrogate(exported):
    from bayescal.inference.likelihood import corrected_rate, total_variance
    from bayescal.inference.netcdf import load_posterior

    b = load_posterior(POSTERIOR)
    exp = b.experiment
    doc = json.loads((exported / "sets.json").read_text())
    theta = np.array([[s[n] for n in exp.names] for s in doc["sets"]])
    mu, sd = b.surrogate.predict(theta, return_std=True)
    rate, rate_sd = corrected_rate(mu, sd, exp.correction.factor, exp.correction.sigma)
    total = np.sqrt(total_variance(exp.measurement, exp.discrepancy, rate, rate_sd))
    got = np.array([[s["rate_kg_s"], s["rate_sd_kg_s"], s["predictive_sd_kg_s"], s["z_measurement"]]
                    for s in doc["sets"]])
    np.testing.assert_allclose(got, np.column_stack([rate, rate_sd, total, (rate - 0.47) / total]), rtol=1e-10)
    assert doc["correction"]["factor"] == pytest.approx(1.365)
    assert [p["dem_field"] for p in doc["parameters"]] == [p.dem_field for p in exp.parameters]


def _liggghts_blocks(text):
    """{set label: {property: [numbers]}} from the fix property/global and set lines."""
    blocks, cur = {}, None
    for line in text.splitlines():
        m = re.match(r"# ---- set (.+?): ", line)
        if m:
            cur = blocks.setdefault(m.group(1), {})
            continue
        m = re.match(r"fix m\d all property/global (\w+) (peratomtype|peratomtypepair 2) (.+)$", line)
        if m:
            cur[m.group(1)] = [float(v) for v in m.group(3).split()]
        m = re.match(r"set type 1 density (\S+)$", line)
        if m:
            cur["density"] = [float(m.group(1))]
    return blocks


def test_liggghts_snippet_parses_into_the_sets(exported):
    sets = {s["set"]: s for s in json.loads((exported / "sets.json").read_text())["sets"]}
    blocks = _liggghts_blocks((exported / "liggghts.in").read_text())
    assert list(blocks) == list(sets)
    for label, b in blocks.items():
        s = sets[label]
        approx = lambda v: pytest.approx(v, rel=1e-5)  # noqa: E731 - six significant digits in the deck
        # particle-particle from the set, particle-wall from the experiment's wall_value (tie_wall false)
        assert b["coefficientFriction"] == approx([s["mu0"], 0.25, 0.25, 0.25])
        assert b["coefficientRollingFriction"] == approx([s["mur"], 0.01, 0.01, 0.01])
        assert b["coefficientRestitution"] == approx([s["cr"], 0.6, 0.6, 0.6])
        assert b["youngsModulus"] == approx([8.95e7, 2.08e9]) and b["poissonsRatio"] == approx([0.25, 0.3])
        assert b["density"] == approx([s["rho"]])


def test_edem_table(exported):
    rows = _rows(exported / "edem_materials.csv")
    med = {(r["material"], r["interaction_with"], r["property"]): float(r["value"]) for r in rows
           if r["set"] == "median"}
    sets = json.loads((exported / "sets.json").read_text())["sets"]
    assert med[("particle", "", "Density")] == pytest.approx(sets[0]["rho"])
    assert med[("particle", "particle", "Coefficient of static friction")] == pytest.approx(sets[0]["mu0"])
    assert med[("particle", "wall", "Coefficient of static friction")] == pytest.approx(0.25)
    assert med[("particle", "", "Shear modulus")] == pytest.approx(8.95e7 / 2.5)  # E / (2 (1 + 0.25))
    assert {r["unit"] for r in rows} == {"Pa", "-", "kg/m3"}


def test_fewer_members_are_a_prefix_and_errors_are_one_line(tmp_path, exported, capsys):
    assert main(["-q", "export-sets", str(POSTERIOR), "--out", str(tmp_path / "two"), "--n-members", "2"]) == 0
    capsys.readouterr()
    two = _rows(tmp_path / "two" / "sets.csv")
    six = _rows(exported / "sets.csv")
    assert [r["mu0"] for r in two] == [r["mu0"] for r in six[:3]]  # greedy picks: K = 2 is the start of K = 6
    assert all(r["validated"] == "False" for r in two)  # no --validation given
    other = tmp_path / "validation.json"
    other.write_text(json.dumps({"request": {"surrogate_training_hash": "0123", "k": 2}, "rows": []}))
    out = tmp_path / "never"
    assert main(["export-sets", str(POSTERIOR), "--out", str(out), "--validation", str(other)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bayescal: error: --validation") and "another posterior" in err[0]
    assert not out.exists()  # refused before anything was written
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SystemExit):
        main(["export-sets", str(POSTERIOR), "--out", str(blocker)])
    assert "is a file, not a folder" in capsys.readouterr().err


PLUGIN_PARAMS = '''
[parameters.mu0]
low = 0.05
high = 0.8

[parameters.rho]
low = 1500.0
high = 5500.0
unit = "kg/m³"
'''


def test_a_campaign_of_another_simulator_exports_its_sets_only(tmp_path, capsys):
    # a plug-in simulator's parameters have no dem_field and there is no DEM model: export-sets writes the
    # sets under the simulator's own names and says why the LIGGGHTS / EDEM files are not written
    from bayescal_helpers import experiment_text

    text = experiment_text(params=PLUGIN_PARAMS, n=10).replace(
        '[dem.overrides.discharge]\nmode = "recirculating"\n', '[simulator]\nname = "bayescal.testing:beverloo_ridge"\n')
    exp = tmp_path / "plugin.toml"
    exp.write_text(text)
    assert main(["-q", "design", str(exp), "--no-progress", "--workers", "1"]) == 0
    post = tmp_path / "fit" / "posterior.nc"
    assert main(["-q", "fit", str(exp), "--out", str(post)]) == 0
    out = tmp_path / "sets"
    capsys.readouterr()
    assert main(["export-sets", str(post), "--out", str(out), "--n-members", "2"]) == 0
    err = capsys.readouterr().err
    assert "not the built-in DEM: writing sets.csv and sets.json only" in err
    assert sorted(f.name for f in out.iterdir()) == ["sets.csv", "sets.json"]
    rows = _rows(out / "sets.csv")
    assert [r["set"] for r in rows] == ["median", "member 1", "member 2"]
    doc = json.loads((out / "sets.json").read_text())
    assert doc["simulator"] == "bayescal.testing:beverloo_ridge" and "dem_values" not in doc["sets"][0]
    assert all(1500.0 <= float(r["rho"]) <= 5500.0 for r in rows)


def test_the_docs_quote_what_export_sets_writes_for_the_shipped_calibration(tmp_path):
    # docs/export-sets.md shows the median's LIGGGHTS block of the shipped calibration; it must be what the
    # command writes today, not a copy that drifts when the posterior is recomputed
    column = REPO / "results" / "proppant_column" / "validation"
    out = tmp_path / "sets"
    assert main(["-q", "export-sets", str(column / "posterior.nc"), "--out", str(out), "--validation",
                 str(column / "validation.json")]) == 0
    median = (out / "liggghts.in").read_text().split("\n\n")[1].strip("\n")
    assert median.startswith("# ---- set median:")
    docs = (REPO / "docs" / "export-sets.md").read_text()
    assert f"```\n{median}\n```" in docs
