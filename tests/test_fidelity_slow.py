"""Slow check of the fidelity study (issue 5): one committed point of studies/fidelity/ rerun now.

`python -m pytest -m slow tests/test_fidelity_slow.py` (about 6-8 minutes on one core).
"""

from __future__ import annotations

import numpy as np
import pytest

from dem.silo import run_silo

pytestmark = pytest.mark.slow

from studies.fidelity import study as fidelity_study


def test_design_size_point_reruns_within_the_committed_scatter():
    # The 3 mm point of the Beverloo series (the design model at the paper's EDEM modified set), rerun with
    # a seed none of the committed runs used. The rerun is another draw from the same distribution (the DEM
    # is chaotic and the code has changed at rounding level since), so it must lie within the committed
    # seeds' scatter: |W - mean| < 4 sd + 2 s.e. of the rerun (sd measured 0.0011 kg/s, 0.35 %).
    study = fidelity_study
    doc, runs = study.load_study()
    point = [r for r in runs if r.series == "scaling_edem_modified" and r.diameter_m == 0.003]
    committed = [study.read_summary(r) for r in point]
    rates = np.array([s["rate_kg_s"] for s in committed if s and s["status"] == "ok"])
    assert rates.size >= 3, "the committed study lacks the 3 mm runs"
    cfg = study.run_config(doc, point[0])
    result = run_silo(cfg, threads=1, seed=101)
    assert result.status == "ok", result.reason
    sd = rates.std(ddof=1)
    print(f"rerun {result.rate_kg_s:.4f} +- {result.rate_stderr_kg_s:.4f}; committed {rates.mean():.4f} sd {sd:.4f}")
    assert abs(result.rate_kg_s - rates.mean()) < 4 * sd + 2 * result.rate_stderr_kg_s


def test_head_study_point_reruns_within_the_committed_scatter():
    # Issue 10: one point of the head study, the high-friction set's 12000-grain column (bed top ~43 mm,
    # the shallowest inside that set's plateau), rerun with a seed none of its runs used. Its plateau runs
    # (12000, 25000 and 60000 grains, 2 seeds each: one distribution if the plateau holds) give the scatter;
    # the rerun must lie within 4 sd + 2 s.e. of their mean (mean 0.3070, sd 0.0030 kg/s, 1.0 %).
    study = fidelity_study
    doc, runs = study.load_study()
    plateau = [r for r in runs if r.series in ("head_high_friction_n12000", "head_high_friction_n25000",
                                               "head_high_friction_n60000")]
    rates = np.array([s["rate_kg_s"] for s in map(study.read_summary, plateau) if s and s["status"] == "ok"])
    assert rates.size >= 6, "the committed head study lacks the high-friction plateau runs"
    point = next(r for r in plateau if r.series == "head_high_friction_n12000")
    result = run_silo(study.run_config(doc, point), threads=1, seed=101)
    assert result.status == "ok", result.reason
    sd = rates.std(ddof=1)
    print(f"rerun {result.rate_kg_s:.4f} +- {result.rate_stderr_kg_s:.4f}; plateau {rates.mean():.4f} sd {sd:.4f}")
    assert abs(result.rate_kg_s - rates.mean()) < 4 * sd + 2 * result.rate_stderr_kg_s
