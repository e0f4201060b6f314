"""The ratio model's held-out check refits without the held-out pair (issue 27 item 1).

A leave-one-out at the hyperparameters fitted on all pairs is not held out: the amplitude and length scales
were chosen with the outlying pair in the data, so its band is already wide there. Synthetic pairs shaped like
the shipped ones (one low-friction corner 11 % above three pairs near 1.0, 1 % run errors) must pass that
leave-one-out and fail the refit; a smooth ratio the other pairs do predict must pass both.
"""

from __future__ import annotations

import numpy as np
import pytest

from bayescal.emulator.correction import HELD_OUT_Z_MAX, RatioCorrection, held_out_holds
from bayescal.errors import SurrogateError
from bayescal.experiment.paired_runs import min_pairs, min_refit_pairs

LOW, HIGH = [0.05, 0.0], [0.8, 0.1]
NAMES = ["mu0", "mur"]
X = np.array([[0.05, 0.05], [0.44, 0.058], [0.63, 0.011], [0.8, 0.05], [0.28, 0.086], [0.2, 0.02]])
SE = 0.01 / np.sqrt(2)  # each run's relative error: the ratio's is 1 %, as in the shipped pairs


def _fit(ratio: np.ndarray, n: int) -> RatioCorrection:
    design = np.full(n, 0.3)
    return RatioCorrection(LOW, HIGH, NAMES, n_restarts_optimizer=4, random_state=0).fit(
        X[:n], design, design * ratio[:n], design_stderr_kg_s=SE * design, fine_stderr_kg_s=SE * design * ratio[:n])


def test_refit_misses_the_corner_pair_the_all_pairs_leave_one_out_covers():
    rc = _fit(np.array([1.107, 1.017, 1.005, 1.001]), 4)
    loo = rc.gp.cross_validate()  # at the hyperparameters fitted on all four
    assert abs(loo.std_residuals[0]) <= HELD_OUT_Z_MAX  # the fixed-hyperparameter check says "inside"
    cv = rc.cross_validate()
    assert cv.method == "held-out refit" and cv.n == 4
    # refitted on the three pairs near 1.0, the corner is predicted near 1.0 with a ~1 % band: z far beyond
    # 2.5 (the shipped p08: +9.8), while the three others stay inside
    assert cv.std_residuals[0] > 5.0, cv.std_residuals
    assert np.all(np.abs(cv.std_residuals[1:]) <= HELD_OUT_Z_MAX), cv.std_residuals
    assert not held_out_holds(cv.std_residuals)


def test_refit_holds_where_the_other_pairs_predict_the_ratio():
    # a ratio linear in mu0 (1.08 -> 1.0 over the box): the other five pairs carry the trend to each one
    ratio = 1.08 - 0.08 * (X[:, 0] - 0.05) / 0.75
    cv = _fit(ratio, 6).cross_validate()
    assert cv.n == 6 and held_out_holds(cv.std_residuals), cv.std_residuals


def test_refit_is_allowed_one_pair_below_the_model_minimum_and_no_further():
    assert min_refit_pairs(2) == 3 == min_pairs(2) - 1
    ratio = np.array([1.107, 1.017, 1.005, 1.001])
    design = np.full(3, 0.3)
    with pytest.raises(SurrogateError, match="needs at least 4"):  # the likelihood's model: 4 pairs or more
        RatioCorrection(LOW, HIGH, NAMES).fit(X[:3], design, design * ratio[:3])
    RatioCorrection(LOW, HIGH, NAMES).fit(X[:3], design, design * ratio[:3], min_pairs=min_refit_pairs(2))
