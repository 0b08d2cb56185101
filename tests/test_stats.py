"""benchmarks.stats: Holm against a hand-worked example, Cohen's d closed form, test selection, BCa, LOSO."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from benchmarks.stats import bca_ci, cohens_d, holm, leave_one_subject_out, paired_test, summarise
from core.errors import ConfigurationError


def test_holm_hand_worked() -> None:
    # p = (0.01, 0.04, 0.03, 0.005), m = 4; sorted 0.005, 0.01, 0.03, 0.04
    # raw multipliers: 4·0.005 = 0.02, 3·0.01 = 0.03, 2·0.03 = 0.06, 1·0.04 = 0.04 → running max 0.02, 0.03, 0.06, 0.06
    adj = holm([0.01, 0.04, 0.03, 0.005])
    np.testing.assert_allclose(adj, [0.03, 0.06, 0.06, 0.02])


def test_holm_caps_at_one_and_skips_nan() -> None:
    adj = holm([0.6, np.nan, 0.5])
    assert math.isnan(adj[1])
    np.testing.assert_allclose(adj[[0, 2]], [1.0, 1.0])  # 2·0.5 = 1.0, max(1.0, 0.6) = 1.0


def test_holm_is_never_below_raw_and_bonferroni_bounds_it() -> None:
    rng = np.random.default_rng(4)
    p = rng.random(12) ** 3
    adj = holm(p)
    assert np.all(adj >= p - 1e-15)
    assert np.all(adj <= np.minimum(1.0, p.size * p) + 1e-15)


def test_cohens_d_closed_form() -> None:
    a = np.array([2.0, 4.0, 6.0])  # mean 4, var 4
    b = np.array([1.0, 2.0, 3.0])  # mean 2, var 1
    # pooled var = (2·4 + 2·1) / 4 = 2.5
    assert cohens_d(a, b) == pytest.approx(2.0 / math.sqrt(2.5))
    # d_z: diff = (1, 2, 3), mean 2, sd 1
    assert cohens_d(a, b, paired=True) == pytest.approx(2.0)
    assert cohens_d([1.0, 1.0], [1.0, 1.0]) == 0.0


def test_paired_test_picks_t_for_normal_and_wilcoxon_for_skewed() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(0.0, 1.0, 40)
    b = a + rng.normal(0.3, 0.2, 40)
    res = paired_test(a, b)
    assert res.test == "paired-t"
    assert res.p_value == pytest.approx(sps.ttest_rel(a, b).pvalue)
    skew = a + rng.exponential(1.0, 40) ** 3  # heavy-tailed differences fail Shapiro–Wilk
    res2 = paired_test(a, skew)
    assert res2.shapiro_p < 0.05
    assert res2.test == "wilcoxon"
    assert res2.p_value == pytest.approx(sps.wilcoxon(a, skew).pvalue)


def test_paired_test_identical_samples() -> None:
    res = paired_test([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert res.test == "none" and res.p_value == 1.0


def test_paired_test_rejects_unequal_lengths() -> None:
    with pytest.raises(ConfigurationError):
        paired_test([1.0, 2.0], [1.0, 2.0, 3.0])


def test_bca_ci_covers_mean_and_matches_scipy() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(5.0, 2.0, 60)
    lo, hi = bca_ci(x, seed=3)
    assert lo < x.mean() < hi
    ref = sps.bootstrap((x,), np.mean, n_resamples=1000, method="BCa", random_state=np.random.default_rng(3))
    assert lo == pytest.approx(ref.confidence_interval.low)
    assert hi == pytest.approx(ref.confidence_interval.high)
    # width close to the normal-theory interval 2·1.96·s/√n
    assert hi - lo == pytest.approx(2 * 1.96 * x.std(ddof=1) / math.sqrt(x.size), rel=0.25)


def test_bca_ci_degenerate() -> None:
    assert bca_ci([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert all(math.isnan(v) for v in bca_ci([1.0]))


def test_summarise_and_format() -> None:
    s = summarise([1.0, 2.0, 3.0, 4.0])
    assert s.mean == 2.5 and s.std == pytest.approx(np.std([1, 2, 3, 4], ddof=1)) and s.n == 4
    assert s.format(2, ci=False) == "2.50 ± 1.29"
    assert summarise([]).format() == "–"


def test_leave_one_subject_out() -> None:
    folds = leave_one_subject_out(["a", "b", "a", "c", "b"])
    assert [f[0] for f in folds] == ["a", "b", "c"]
    for _, train, test in folds:
        assert set(train).isdisjoint(test) and sorted(np.concatenate([train, test]).tolist()) == list(
            range(5)
        )
    np.testing.assert_array_equal(folds[0][2], [0, 2])
    with pytest.raises(ConfigurationError):
        leave_one_subject_out(["a", "a"])
