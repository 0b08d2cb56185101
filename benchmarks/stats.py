"""Statistical inference of Sec 3.3: test selection, Holm–Bonferroni, Cohen's d, BCa bootstrap CIs, LOSO splits.

Protocol (as the paper states it).  For a paired comparison of two methods on the same units (demonstrations,
folds): check normality of the paired differences with Shapiro–Wilk and equality of variances with Levene; when
both hold (p > α) use the paired t-test, otherwise Wilcoxon's signed-rank test.  Control the family-wise error of
several comparisons with Holm–Bonferroni.  Report Cohen's d and BCa 95 % bootstrap confidence intervals with 1000
resamples (``scipy.stats.bootstrap(method="BCa")``).

Choices (not fixed by the paper):

- Cohen's d is the classic pooled-standard-deviation effect size d = (x̄_a − x̄_b) / s_p,
  s_p² = ((n_a − 1) s_a² + (n_b − 1) s_b²) / (n_a + n_b − 2); :func:`cohens_d` with ``paired=True`` gives d_z =
  mean(diff) / sd(diff) instead.
- Shapiro–Wilk needs n ≥ 3; with fewer pairs, or when all differences are equal (Shapiro undefined, Wilcoxon
  degenerate), the test falls back as documented in :func:`paired_test`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from core.errors import ConfigurationError

__all__ = [
    "PairedTest",
    "paired_test",
    "holm",
    "cohens_d",
    "bca_ci",
    "Summary",
    "summarise",
    "leave_one_subject_out",
]


@dataclass(frozen=True)
class PairedTest:
    """Result of :func:`paired_test`.

    Attributes
    ----------
    test : str                 ``"paired-t"``, ``"wilcoxon"`` or ``"none"`` (identical samples)
    statistic : float
    p_value : float            two-sided, unadjusted
    shapiro_p : float          Shapiro–Wilk p of the differences (nan when n < 3 or constant)
    levene_p : float           Levene p of the two samples (nan when undefined)
    cohen_d : float            pooled-SD effect size of a − b
    mean_difference : float    mean(a − b)
    n : int
    """

    test: str
    statistic: float
    p_value: float
    shapiro_p: float
    levene_p: float
    cohen_d: float
    mean_difference: float
    n: int


def _pair(a: Sequence[float], b: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(a, dtype=float).reshape(-1)
    y = np.asarray(b, dtype=float).reshape(-1)
    if x.shape != y.shape:
        raise ConfigurationError(f"paired samples need equal lengths, got {x.size} and {y.size}")
    if x.size < 2:
        raise ConfigurationError("a paired comparison needs at least 2 pairs")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ConfigurationError("paired samples must be finite")
    return x, y


def cohens_d(a: Sequence[float], b: Sequence[float], *, paired: bool = False) -> float:
    """Cohen's d of a − b: pooled-SD (default) or d_z = mean(a − b) / sd(a − b) (``paired=True``).

    Returns 0 when both the numerator and the denominator vanish, ±inf when only the denominator does.
    """
    x = np.asarray(a, dtype=float).reshape(-1)
    y = np.asarray(b, dtype=float).reshape(-1)
    if paired:
        x, y = _pair(x, y)
        diff = x - y
        num, den = float(diff.mean()), float(diff.std(ddof=1))
    else:
        if x.size < 2 or y.size < 2:
            raise ConfigurationError("Cohen's d needs at least 2 values per group")
        num = float(x.mean() - y.mean())
        pooled = ((x.size - 1) * x.var(ddof=1) + (y.size - 1) * y.var(ddof=1)) / (x.size + y.size - 2)
        den = math.sqrt(pooled)
    if den == 0:
        return 0.0 if num == 0 else math.copysign(math.inf, num)
    return num / den


def paired_test(a: Sequence[float], b: Sequence[float], *, alpha: float = 0.05) -> PairedTest:
    """Paired t-test or Wilcoxon signed-rank test of a vs b, chosen by Shapiro–Wilk and Levene (Sec 3.3).

    The paired t-test is used when the differences pass Shapiro–Wilk (p > ``alpha``) and the samples pass
    Levene (p > ``alpha``); otherwise Wilcoxon (``zero_method="wilcox"``, exact or normal approximation as scipy
    chooses).  With fewer than 3 pairs Shapiro–Wilk is undefined and Wilcoxon is used.  When every difference is
    zero there is nothing to test: ``test="none"``, p = 1.
    """
    x, y = _pair(a, b)
    diff = x - y
    d = cohens_d(x, y)
    if np.all(diff == 0):
        return PairedTest("none", 0.0, 1.0, math.nan, math.nan, 0.0, 0.0, x.size)
    shapiro_p = math.nan
    if x.size >= 3 and np.ptp(diff) > 0:
        shapiro_p = float(stats.shapiro(diff).pvalue)
    levene_p = math.nan
    if np.ptp(np.concatenate([x, y])) > 0:
        with np.errstate(invalid="ignore", divide="ignore"):
            levene_p = float(stats.levene(x, y).pvalue)
    normal = shapiro_p > alpha and (math.isnan(levene_p) or levene_p > alpha)
    if normal:
        res = stats.ttest_rel(x, y)
        return PairedTest(
            "paired-t",
            float(res.statistic),
            float(res.pvalue),
            shapiro_p,
            levene_p,
            d,
            float(diff.mean()),
            x.size,
        )
    res = stats.wilcoxon(x, y, zero_method="wilcox")
    return PairedTest(
        "wilcoxon",
        float(res.statistic),
        float(res.pvalue),
        shapiro_p,
        levene_p,
        d,
        float(diff.mean()),
        x.size,
    )


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm–Bonferroni adjusted p-values (step-down, monotone, capped at 1), in the input order.

    For sorted p_(1) ≤ … ≤ p_(m): p̃_(i) = max_{j ≤ i} min(1, (m − j + 1) p_(j)).  Reject H_(i) at level α iff
    p̃_(i) ≤ α.  NaN p-values are passed through as NaN and do not count towards m.
    """
    p = np.asarray(p_values, dtype=float).reshape(-1)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(~np.isnan(p))
    if ok.size == 0:
        return out
    if np.any((p[ok] < 0) | (p[ok] > 1)):
        raise ConfigurationError("p-values must lie in [0, 1]")
    m = ok.size
    order = ok[np.argsort(p[ok], kind="stable")]
    adjusted = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(adjusted)
    return out


def bca_ci(
    values: Sequence[float],
    *,
    statistic: Callable[[np.ndarray], float] = np.mean,
    confidence: float = 0.95,
    n_resamples: int = 1000,
    seed: int = 0,
) -> tuple[float, float]:
    """BCa bootstrap confidence interval of ``statistic`` (``scipy.stats.bootstrap(method="BCa")``).

    A constant sample has a degenerate bootstrap distribution; its interval is the point (value, value).  With
    one value the interval is (nan, nan).
    """
    x = np.asarray(values, dtype=float).reshape(-1)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return (math.nan, math.nan)
    if np.ptp(x) == 0:
        v = float(statistic(x))
        return (v, v)
    vectorised = statistic is np.mean
    fn = (lambda s, axis=-1: np.mean(s, axis=axis)) if vectorised else statistic
    res = stats.bootstrap(
        (x,),
        fn,
        confidence_level=confidence,
        n_resamples=int(n_resamples),
        method="BCa",
        random_state=np.random.default_rng(seed),
        vectorized=vectorised,
    )
    lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(lo) and math.isfinite(hi)):  # BCa can fail on tiny or heavily tied samples
        res = stats.bootstrap(
            (x,),
            fn,
            confidence_level=confidence,
            n_resamples=int(n_resamples),
            method="percentile",
            random_state=np.random.default_rng(seed),
            vectorized=vectorised,
        )
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
    return (lo, hi)


@dataclass(frozen=True)
class Summary:
    """mean ± std (ddof = 1) with a BCa CI of the mean."""

    mean: float
    std: float
    ci_low: float
    ci_high: float
    n: int

    def format(self, digits: int = 3, scale: float = 1.0, ci: bool = True) -> str:
        """``"m ± s [lo, hi]"`` with ``digits`` decimals, values multiplied by ``scale``."""
        if self.n == 0 or not math.isfinite(self.mean):
            return "–"
        f = f"{{:.{digits}f}}"
        text = f"{f.format(self.mean * scale)} ± {f.format(self.std * scale)}"
        if ci and math.isfinite(self.ci_low):
            text += f" [{f.format(self.ci_low * scale)}, {f.format(self.ci_high * scale)}]"
        return text


def summarise(values: Sequence[float], *, n_resamples: int = 1000, seed: int = 0) -> Summary:
    """Mean, sample standard deviation and BCa 95 % CI of the mean of the finite ``values``."""
    x = np.asarray(values, dtype=float).reshape(-1)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Summary(math.nan, math.nan, math.nan, math.nan, 0)
    std = float(x.std(ddof=1)) if x.size > 1 else 0.0
    lo, hi = bca_ci(x, n_resamples=n_resamples, seed=seed)
    return Summary(float(x.mean()), std, lo, hi, int(x.size))


def leave_one_subject_out(subjects: Sequence[str]) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """LOSO folds: for every distinct subject (in order of first appearance), (subject, train idx, test idx)."""
    subj = list(subjects)
    if len(set(subj)) < 2:
        raise ConfigurationError("leave-one-subject-out needs at least two subjects")
    seen: list[str] = []
    for s in subj:
        if s not in seen:
            seen.append(s)
    arr = np.array(subj, dtype=object)
    return [(s, np.flatnonzero(arr != s), np.flatnonzero(arr == s)) for s in seen]
