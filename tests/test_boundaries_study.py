"""benchmarks.onset_study: its scoring on a hand-built cached suite, the earlier rule it keeps, dev seeds only."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.onset_study import build_cache, fit_rule, score, summarise, threshold_rule
from core.boundaries import transport_instants

SEED = 5


def _entry() -> dict:
    """One cached 'suite' of three demonstrations: rest, a smoothstep move of 60 samples, rest (noise 0.3 mm)."""
    rng = np.random.default_rng(SEED)
    positions, viterbi, onsets, settled = [], [], [], []
    for shift in (0, 7, 15):
        s = np.linspace(0.0, 1.0, 61)
        lam = np.concatenate([np.zeros(80 + shift), s**2 * (3 - 2 * s), np.ones(90)])
        pos = lam[:, None] * np.array([0.3, -0.2, 0.1]) + rng.normal(scale=3e-4, size=(lam.size, 3))
        v = np.array([80 + shift + 12, 80 + shift + 50])
        positions.append(pos)
        viterbi.append(v)
        onsets.append(np.array([80 + shift, 80 + shift + 60]))
        settled.append(transport_instants(pos, v)[0])
    return dict(
        family="hand",
        seed=0,
        split="dev",
        dt=0.01,
        n_phases=3,
        tolerance=5,
        positions=positions,
        viterbi=viterbi,
        boundaries=settled,
        onsets=[threshold_rule(p, v) for p, v in zip(positions, viterbi)],
        truth_onset=onsets,
        truth_settled=settled,
        kinds=["still", "move", "still"],
    )


def test_the_fit_finds_every_onset_the_cached_rule_reproduces_itself_and_the_boundary_is_unchanged() -> None:
    rows = score([_entry()], {"threshold": threshold_rule, "fit": fit_rule()})
    (row,) = rows
    assert row["fit_onset"] == 1.0
    assert row["threshold_onset"] == row["baseline_onset"]  # the cache holds the threshold rule's onsets
    assert row["settled_unchanged"] and row["current_settled"] == 1.0
    s = summarise(rows, ["fit_onset", "threshold_onset"])
    assert s["dev"]["fit_onset"] == {"mean": 1.0, "min": 1.0, "suites_ge_0.80": 1, "n_suites": 1}
    assert s["families"]["hand"]["threshold_onset"]["mean"] == row["threshold_onset"]


def test_the_study_refuses_test_seeds(tmp_path) -> None:
    with pytest.raises(ValueError, match="test seed"):
        build_cache([10_000], tmp_path, log=lambda _: None, real=False)


@pytest.mark.parametrize(
    "family, seed", [("work-minjerk", 0), ("work-mixed", 1), ("asymmetric-still", 0), ("minjerk-still", 0)]
)
def test_on_dev_suites_the_fit_finds_the_onsets_the_threshold_missed(family: str, seed: int) -> None:
    """Regression on dev seeds with the HSMM left out: the simulator's documented boundaries stand in for the
    Viterbi ones, so only core.boundaries is measured (F1@δ against the 0 % / 100 % instants)."""
    from benchmarks.domains.phased import phased_suite
    from benchmarks.evaluation import pooled_f1
    from core.demos import prepare
    from core.metrics import boundary_tolerance

    suite = phased_suite(family, seed)
    prepared = prepare(list(suite.demos))
    tol = boundary_tolerance(suite.dt)
    fit = [transport_instants(d.positions, b)[1] for d, b in zip(prepared, suite.boundaries)]
    old = [threshold_rule(d.positions, b) for d, b in zip(prepared, suite.boundaries)]
    f_fit, f_old = pooled_f1(fit, suite.onsets, tol), pooled_f1(old, suite.onsets, tol)
    assert f_fit >= 0.85 and f_fit >= f_old + 0.15, (suite.name, f_fit, f_old)
    settled = [transport_instants(d.positions, b)[0] for d, b in zip(prepared, suite.boundaries)]
    assert pooled_f1(settled, suite.boundaries, tol) == 1.0  # the documented instant is where the truth puts it
