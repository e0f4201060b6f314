"""`bayescal report`, `bayescal plot`, `bayescal validate` and `bayescal export-sets` of an experiment that
measures something other than the discharge rate: the heap stand-in of bayescal.testing (angle of repose, deg;
rho enters as rho^0). Their texts and figure labels name the heap angle in deg, never a rate in kg/s (the silo's
wording is checked unchanged by the existing tests of each command). Seconds: 16 stand-in runs, a short fit, two
validation points of the stand-in, no DEM; the figures are drawn but not saved (their labels are read)."""

from __future__ import annotations

import json
import re

import pytest

from bayescal.testing import heap_angle_of
from bayescal_helpers import heap_standin_text

RATE_WORDS = re.compile(r"\brates?\b|kg/s")

HEAP_TOML = heap_standin_text("""
[design]
n = 16
replicates = 2
replicated_points = 2
seed = 3
store = "heap.sqlite"

[fit]
walkers = 12
block_steps = 200
max_steps = 400
autocorr_multiple = 10
gp_restarts = 1
prior_draws = 400
""")


def _offending(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if RATE_WORDS.search(ln)]


@pytest.fixture(scope="module")
def heap(tmp_path_factory):
    """The heap stand-in's campaign (16 points, two of them replicated), its posterior and a validation of two
    posterior members and one outside point, all through the stand-in."""
    from bayescal.campaign.runner import run_campaign
    from bayescal.campaign.store import CampaignStore
    from bayescal.diagnostics.validate import run_validation
    from bayescal.experiment.config import load_experiment
    from bayescal.inference.posterior import fit_campaign
    from bayescal.testing import heap_standin

    d = tmp_path_factory.mktemp("report_heap")
    cfg = d / "heap.toml"
    cfg.write_text(HEAP_TOML)
    exp = load_experiment(cfg)
    store = CampaignStore.create(exp.store_path(), exp, simulator="bayescal.testing:heap_standin")
    store.ensure_design(exp, exp.design.n, exp.design.replicates, exp.design.replicated_points)
    run_campaign(store, heap_standin, workers=1, progress=False, log=lambda s: None)
    post = d / "fit" / "posterior.nc"
    post.parent.mkdir()
    fit_campaign(store, exp, post, log=lambda s: None, settings=exp.fit)
    store.close()
    vdir = d / "validation"
    res = run_validation(post, 2, vdir, k_outside=1, references=False, workers=1, progress=False, log=lambda s: None)
    return {"cfg": cfg, "exp": exp, "posterior": post, "validation": vdir, "result": res, "dir": d}


@pytest.fixture
def drawn(monkeypatch):
    """Every figure bayescal.reporting draws, as the texts on it (axis labels, titles, legend entries,
    colour-bar labels), instead of a file."""
    import matplotlib.pyplot as plt

    import bayescal.reporting.plots as plots
    import bayescal.reporting.report.figures as figures

    texts: dict[str, list[str]] = {}

    def read(fig, name):
        got = [fig._suptitle.get_text()] if fig._suptitle is not None else []
        for ax in fig.axes:
            got += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()]
            leg = ax.get_legend()
            got += [t.get_text() for t in leg.get_texts()] if leg is not None else []
        got += [t.get_text() for leg in fig.legends for t in leg.get_texts()]
        texts[name] = [t for t in got if t]
        plt.close(fig)

    monkeypatch.setattr(plots, "_save", lambda fig, out_dir, stem: read(fig, stem) or [])
    monkeypatch.setattr(figures, "_save_png", lambda fig, path: read(fig, path.stem))
    return texts


def test_the_report_of_a_heap_angle_experiment_names_deg_not_kg_s(heap, drawn):
    """The markdown report (every section: experiment, design, surrogate checks, posterior, conflict check,
    validation, statement) and the report's own figures."""
    from bayescal.reporting.report import build_report, given

    res = build_report(heap["cfg"], heap["dir"] / "report" / "report.html", posterior=heap["posterior"],
                       validation_dir=heap["validation"], analyse=False)
    md = res["markdown"].read_text()
    assert not _offending(md), _offending(md)
    angle = given(float(heap_angle_of(0.4)))
    assert f"**Measurement.** Heap angle {angle} ± 0.5 deg over" in md
    assert "against the measured heap angle." in md
    assert f"Measured heap angle {angle} ± 0.5 deg;" in md
    assert "| surrogate (deg) | simulator (deg) |" in md and "mean heap angle (deg)" in md
    assert "The design runs reach corrected heap angle values of" in md
    assert "In short: the measured heap angle determines" in md
    assert "(corrected heap angle values; σ_tot: σ_meas = 0.5 deg" in md
    assert "simulated heap angle (deg)" in drawn["design_runs"]
    assert "heap angle − point mean (deg)" in drawn["replicates"]
    assert "design run heap angle (deg)" in drawn["residuals"]
    for name in ("design_runs", "replicates", "residuals"):
        assert not [t for t in drawn[name] if RATE_WORDS.search(t)], (name, drawn[name])


def test_the_posterior_figures_of_a_heap_angle_experiment_are_in_deg(heap, drawn):
    """bayescal plot: corner, predictive, parity and solution bands name the heap angle and deg."""
    from bayescal.reporting.plots import plot_all

    plot_all(heap["posterior"], heap["dir"] / "plots")
    assert set(drawn) >= {"corner", "marginals", "predictive", "parity", "trace", "solution_bands"}
    for name, texts in drawn.items():
        assert not [t for t in texts if RATE_WORDS.search(t)], (name, texts)
    assert "heap angle (deg)" in drawn["predictive"] and "probability density (1/deg)" in drawn["predictive"]
    assert "prior model heap angle" in drawn["predictive"]
    assert {"design run heap angle, simulated (deg)", "surrogate held-out prediction (deg)"} <= set(drawn["parity"])
    assert "corrected surrogate heap angle (deg)" in drawn["solution_bands"]
    assert drawn["corner"][0].startswith("Posterior given the measured heap angle ") and \
        drawn["corner"][0].endswith(" ± 0.5 deg")


def test_validate_of_a_heap_angle_experiment_writes_deg(heap, drawn):
    """validation.md / validation.json's texts and the validation figure."""
    from bayescal.diagnostics.validate import markdown_table
    from bayescal.reporting.plots import validation_plot

    res, exp = heap["result"], heap["exp"]
    md = (heap["validation"] / "validation.md").read_text()
    assert md == markdown_table(res, exp) + "\n"
    assert not _offending(md), _offending(md)
    assert "| surrogate (deg) | DEM (deg) |" in md and "Measurement " in md and " ± 0.5 deg; band" in md
    assert "(corrected heap angle values; σ_tot: σ_meas = 0.5 deg" in md
    assert re.search(r"Mean DEM − surrogate [+-]\d\.\d{4}( ± \d\.\d{4})? deg \(corrected\)\.", md), md
    doc = json.loads((heap["validation"] / "validation.json").read_text())
    m = doc["measurement"]
    assert (m["quantity"], m["label"], m["unit"]) == ("heap_angle", "heap angle", "deg")
    assert "rate_kg_s" in m and "dem_rate_kg_s" in doc["rows"][0]  # the keys keep their names
    assert not RATE_WORDS.search(doc["note"]), doc["note"]
    validation_plot(res, exp, heap["dir"] / "vplot")
    assert "corrected heap angle (deg)" in drawn["validation"]
    assert not [t for t in drawn["validation"] if RATE_WORDS.search(t)], drawn["validation"]


def test_export_sets_of_a_heap_angle_experiment_says_deg(heap):
    from bayescal.reporting.export_sets import export_sets

    res = export_sets(heap["posterior"], heap["dir"] / "sets", n_members=2,
                      validation=heap["validation"] / "validation.json")
    head = res["table"].splitlines()[0]
    assert "heap angle (deg)" in head and "DEM (deg)" in head and not RATE_WORDS.search(head), head
    doc = json.loads((heap["dir"] / "sets" / "sets.json").read_text())
    assert (doc["measurement"]["quantity"], doc["measurement"]["unit"]) == ("heap_angle", "deg")
    note = doc["note"].replace("rate_kg_s", "").replace("rate_sd_kg_s", "")
    assert not RATE_WORDS.search(note) and "the measured mean heap angle about it" in doc["note"], doc["note"]
    assert "rate_kg_s" in doc["sets"][0]  # the keys keep their names
