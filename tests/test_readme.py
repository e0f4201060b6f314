"""The README's quick start, run as a new user would (in this already installed environment).

Every command of the "Set up on a fresh machine" block runs, except the ones that make the environment
(`python3 -m venv`, activation, `pip install`) and `pytest` itself, then the block of "Your own measurements,
simulator and DEM parameters" (which uses the quick start's posterior); outputs go to a temporary folder
instead of `runs/`. A README whose quick start breaks fails here.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SETUP_ONLY = ("python3 -m venv", ". ", "pip install", "pytest")


SECTIONS = ("## Set up on a fresh machine", "## Your own measurements, simulator and DEM parameters")


def quickstart_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    commands = []
    for heading in SECTIONS:
        block = re.search(r"```\n(.*?)```", text.split(heading, 1)[1], re.S).group(1)
        commands += [c.strip() for line in block.splitlines() for c in line.split("&&") if c.strip()]
    return [c for c in commands if not c.startswith(SETUP_ONLY)]


def test_quickstart_block_has_the_two_commands():
    text = (REPO / "README.md").read_text().split("## Set up on a fresh machine", 1)[1]
    block = re.search(r"```\n(.*?)```", text, re.S).group(1).strip().splitlines()
    assert block[-1].strip() == "pytest"  # the test command .ci/run calls
    assert any(line.startswith("pip install -c requirements.lock") for line in block)


def test_quickstart_runs(tmp_path):
    commands = quickstart_commands()
    assert commands and commands[0].startswith("bayescal fit")
    bindir = Path(sys.executable).parent
    for command in commands:
        argv = shlex.split(command.replace("runs/", f"{tmp_path}/runs/"))
        argv[0] = str(bindir / argv[0])  # the entry points of this environment
        proc = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, f"{command}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    assert (tmp_path / "runs" / "posterior.nc").is_file()
    assert any((tmp_path / "runs" / "figures").glob("*.png"))
    assert {"sets.csv", "liggghts.in"} <= {f.name for f in (tmp_path / "runs" / "sets").iterdir()}


def test_result_paragraph_is_the_generated_one():
    """The README's result block is what `python -m bayescal.reporting.summary README.md` writes from the
    committed analysis.json, validation.json and measured-density fit.json: a number there cannot drift from
    its file."""
    from bayescal.reporting import summary

    text = (REPO / "README.md").read_text()
    block = text.split(summary.START, 1)[1].split(summary.END, 1)[0].strip()
    assert block == summary.committed_paragraph(REPO)


def test_result_lines_say_what_the_files_say_either_way():
    # the end-to-end and proppant-steel lines carry the verdicts of studies/fidelity/results.json as they are:
    # none checked yet, consistent or not, matters or not
    from bayescal.reporting import summary

    group = {"checked": True, "fields": {"particle_particle.static_friction": 0.3,
                                         "particle_particle.rolling_friction": 0.01},
             "particle_wall_friction": 0.25, "n_seeds": 2, "rate_kg_s": 0.35, "rate_se_kg_s": 0.002,
             "predicted_kg_s": 0.36, "predicted_se_kg_s": 0.004, "n_training_pairs": 4, "z": -2.2,
             "consistent": False, "ratio_held_out": False}
    wall = {"fields": group["fields"], "low_friction": 0.25, "high_friction": 0.3, "relative_change": 0.03,
            "relative_change_se": 0.01, "matters": True}
    none = summary._end_to_end_lines({"z_threshold": 2.0, "groups": [{"checked": False}]}, summary.FIDELITY)
    assert len(none) == 1 and "no finished runs yet" in none[0]
    miss, matters = summary._end_to_end_lines({"z_threshold": 2.0, "groups": [group], "wall_friction_design": [wall]},
                                              summary.FIDELITY)
    assert "**not consistent** (z -2.20" in miss and "μ0 0.3, μr 0.01" in miss
    assert "**matters**" in matters and "+3.0 ± 1.0 %" in matters
    hit, = summary._end_to_end_lines({"z_threshold": 2.0, "groups": [{**group, "z": 0.5, "consistent": True}]},
                                     summary.FIDELITY)
    assert "**consistent** (z +0.50" in hit and "held out" not in hit
    ridge, = summary._end_to_end_lines({"z_threshold": 2.0, "groups": [{**group, "n_training_pairs": 3,
                                                                        "ratio_held_out": True}]}, summary.FIDELITY)
    assert "the other 3 pairs (a pair point: its own pair held out, leave-one-out)" in ridge


@pytest.mark.parametrize("verdict", [True, False])
def test_constant_factor_line_says_either_way(verdict):
    from bayescal.reporting import summary

    c = {"points": ["p08", "p09"], "spread": 0.106, "chi2": 57.1, "dof": 1, "p_value": 4e-14 if not verdict else 0.4,
         "p_threshold": 0.05, "verdict": verdict}
    line = summary._constant_factor_line(c, summary.FIDELITY)
    assert f"**{'would' if verdict else 'would not'} do**" in line and "2 pairs" in line


def _current_correction_settings() -> dict:
    """An SBC study's correction settings equal to what experiments/proppant_column.toml holds now."""
    from bayescal.experiment.config import load_experiment
    from bayescal.reporting import summary

    c = load_experiment(REPO / summary.EXPERIMENT).correction
    by = c.factor_by
    return {"factor": c.factor, "factor_sigma": c.sigma, "ratio_over": list(c.over),
            "ratio_length_scale_min": c.ratio_length_scale_min,
            "factor_by": None if by is None else [by.parameter, list(by.at), list(by.factor), list(by.sigma)]}


@pytest.mark.parametrize("moved", [None, "constant factor", "ratio_over", "no ratio_over", "no floor"])
def test_an_sbc_run_with_an_earlier_correction_is_said_to_be_due_for_a_rerun(moved):
    # a study records the correction it ran with: a constant factor where the file now has one by mu0, a ratio
    # model over other parameters, or (recorded before ratio_over was a setting) over the two frictions
    from bayescal.reporting import summary

    settings = _current_correction_settings()
    assert settings["factor_by"] is not None  # the shipped file's factor is by mu0 (2026-12-25)
    if moved == "constant factor":
        settings.update(factor=1.242, factor_sigma=0.01, factor_by=None)
    elif moved == "ratio_over":
        settings["ratio_over"] = ["mu0"]
    elif moved == "no ratio_over":
        del settings["ratio_over"]
    elif moved == "no floor":
        settings["ratio_length_scale_min"] = None
    clause = summary._moved_clause(settings, REPO)
    assert (clause == "") == (moved is None)
    assert ("run with the constant factor 1.242 ± 1.0 %; the experiment file now holds the factor by μ0 (1.205, "
            "1.242, 1.236 at 0.05, 0.3, 0.6): a rerun is due" in clause) == (moved == "constant factor")
    if moved == "ratio_over":
        assert "the ratio model over μ0;" in clause and "now holds the ratio model over μ0, μr, ρ: a rerun is due" in clause
    if moved == "no ratio_over":
        assert "the ratio model over μ0, μr;" in clause
    if moved == "no floor":
        assert "run with no length-scale floor; the experiment file now holds the ratio's length-scale floor 0.2" in clause


@pytest.mark.parametrize("ok", [True, False])
def test_sbc_line_says_either_way(ok):
    from bayescal.reporting import summary

    cov = {"0.9": {"covered": 181 if ok else 150, "accept": [168, 190], "ok": ok}}
    row = {"coverage": cov, "rank_ok": True, "rank_chi2_p": 0.5}
    rate = {"coverage": {"0.9": {"covered": 181, "accept": [168, 190], "ok": True}}, "rank_ok": ok,
            "rank_chi2_p": 0.4 if ok else 1e-4}
    table = {"n_replications": 200, "ok": ok, "rank_p_min": 0.002, "n_checks": 16, "family_alpha": 0.05,
             "parameters": {"mu0": row, "rho": row}, "quantities": {"rate_at_truth": rate},
             "settings": _current_correction_settings()}
    line = summary._sbc_line(table, summary.SBC, REPO)
    assert f"**{'calibrated' if ok else 'not calibrated'}**" in line
    assert f"μ0 {cov['0.9']['covered']}, ρ {cov['0.9']['covered']} of 200 (accepted 168–190" in line
    # the failing checks are named, the data-informed quantity's among them
    assert ("every check passing" in line) == ok
    assert ("the rank histogram of rate at truth (χ² p 0.0001 < 0.002)" in line) == (not ok)
    assert ("the 90 % coverage of μ0 (150 of 200" in line) == (not ok)


@pytest.mark.parametrize("rejected", [16, 15])
def test_power_line_flags_a_defect_below_the_target_either_way(rejected):
    # 16 of 20 studies is the 80 % target met; 15 is below it
    from bayescal.reporting import summary

    def pipe(what, got, alone):
        return {"what": what, "data_informed": {"rejected": got}, "parameters_only": {"rejected": alone}}

    table = {"n_studies": 20, "reps_per_study": 100, "reject_target": 0.8, "family_alpha": 0.05,
             "pipelines": {"correct": pipe("the shipped pipeline", 1, 0), "ratio_too_smooth": pipe("too smooth", rejected, 2)},
             "settings": _current_correction_settings()}
    line = summary._power_line({"tables": {"8": table}}, summary.SBC_POWER, REPO)
    assert "With 8 pairs, rejected: the correct pipeline 1 of 20 (about 1 expected)" in line
    assert f"too smooth {rejected} of 20{', below the target' if rejected < 16 else ''} (parameters alone 2)" in line


@pytest.mark.parametrize("moved", [None, "constant", "over"])
def test_the_shipped_posterior_is_said_to_match_its_experiment_file_or_not(moved):
    # the analysis record's correction against experiments/proppant_column.toml as it stands: equal, or moved on
    # (one constant factor where the file has one by mu0; a ratio model over fewer parameters), naming only what moved
    from bayescal.experiment.config import load_experiment
    from bayescal.reporting import summary

    c = load_experiment(REPO / summary.EXPERIMENT).correction
    by = c.factor_by
    curve = {"parameter": by.parameter, "at": list(by.at), "factor": list(by.factor), "sigma": list(by.sigma)}
    rec = {"pairs_sha256": c.paired.sha256, "n_pairs": len(c.paired.theta),
           "over": ["mu0", "mur"] if moved == "over" else list(c.over), "length_scale_min": c.ratio_length_scale_min}
    rec.update({"factor": 1.242, "sigma": 0.018} if moved == "constant" else {"factor_by": curve})
    line = summary._experiment_now_line({"measurement": {"correction": rec}}, REPO)
    assert ("as it stands" in line) == (moved is None) and ("has moved on" in line) == (moved is not None)
    assert "paired runs" not in line or moved is None
    assert ("the factor by μ0 (1.205 ± 1.0 % at 0.05, 1.242 ± 1.0 % at 0.3, 1.236 ± 1.2 % at 0.6) (was constant "
            "factor 1.242 ± 1.8 %)" in line) == (moved == "constant")
    assert ("the ratio model over μ0, μr, ρ (was μ0, μr)" in line) == (moved == "over")


def test_the_readmes_sentence_after_the_results_is_what_the_verdicts_say():
    # "different friction values fit equally well ... the density is only known once friction is" is prose
    # outside the generated block: it must stay what the committed analysis says (mu0 traded off against rho
    # along a ridge, and most of rho's variance from where mu0 lies)
    from bayescal.diagnostics.verdict import MOSTLY_SHARE
    from bayescal.reporting import summary

    text = (REPO / "README.md").read_text().split(summary.END, 1)[1]
    analysis = json.loads((REPO / summary.ANALYSIS).read_text())
    mu0 = analysis["verdict"]["parameters"]["mu0"]
    fixed = analysis["at_fixed_partner"]["rho"]
    says = "different friction values fit the silo equally well" in text and "only\nknown once friction is" in text
    holds = (mu0["class"] == "confounded" and mu0["most_correlated_with"] == "rho"
             and fixed["given"] == "mu0" and fixed["share_of_variance_from_given"] >= MOSTLY_SHARE)
    assert says and holds


@pytest.mark.parametrize("only_given", ["mu0", None])
def test_the_density_line_says_determined_only_given_either_way(only_given):
    # issue 27 item 5: a parameter whose width is mostly another's prior box is reported as determined only
    # given it, with its sd there and where it lies at two values of the other; otherwise as its class, with
    # the width at fixed partner on a line of its own
    import copy

    from bayescal.reporting import summary

    analysis = copy.deepcopy(json.loads((REPO / summary.ANALYSIS).read_text()))
    validation = json.loads((REPO / summary.VALIDATION).read_text())
    rho = analysis["verdict"]["parameters"]["rho"]
    rho["only_given"] = only_given
    text = summary.paragraph(analysis, validation)
    line = next(s for s in text.splitlines() if s.startswith("- density ρ is"))
    at = rho["at_fixed_partner"]["at_given_values"]
    if only_given:
        assert line.startswith("- density ρ is **determined only given μ0**: at fixed μ0 its sd is ")
        assert all(f"at μ0 {a['given_value']:g}" in line for a in at) and "marginally 90 % interval" in line
        assert "- At fixed μ0" not in text
    else:
        assert line.startswith(f"- density ρ is **{rho['class']}**: 90 % interval") and "only given" not in text
        assert "- At fixed μ0, ρ's sd is" in text
