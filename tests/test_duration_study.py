"""The duration study's situations, scores and paired differences (benchmarks.duration_study)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks import duration_study as ds
from benchmarks.domains.phased import phased_suite
from core.demos import prepare

SEED = 3


def test_twin_holds_share_a_place_and_split_where_the_cue_starts() -> None:
    suite = ds.twin_hold_suite(SEED, cue=4.0, cv=0.08)
    assert suite.n_phases == 6 and suite.kinds == ("still", "move", "hold", "hold", "move", "still")
    for demo, b, o in zip(suite.demos, suite.boundaries, suite.onsets):
        assert b.shape == (5,) and np.all(np.diff(b) > 0)
        # the other instant: a move's onset (0 %) before its 2 % boundary, its arrival (100 %) after the 98 % one
        assert o[0] <= b[0] and o[1] >= b[1] and o[2] == b[2] and o[3] <= b[3] and o[4] >= b[4]
        p, f = demo.positions, demo.channels["force"][:, 2]
        h1, h2 = slice(o[1], b[2]), slice(b[2], o[3])  # arrival → switch → next onset
        assert np.linalg.norm(np.median(p[h1], axis=0) - np.median(p[h2], axis=0)) < 5e-3  # one place
        assert np.mean(f[h2]) - np.mean(f[h1]) == pytest.approx(4.0 * 0.3, abs=0.15)  # the cue, 4 σ here
    plain = ds.twin_hold_suite(SEED, cue=0.0, cv=0.08)
    assert all(abs(np.mean(d.channels["force"][b[1] : b[3], 2])) < 0.1 for d, b in zip(plain.demos, plain.boundaries))


def test_dwell_structure_follows_the_coefficient_of_variation() -> None:
    def hold_cv(cv: float) -> float:
        suite = ds.twin_hold_suite(SEED, cue=0.5, cv=cv)
        first_hold = np.array([b[2] - b[1] for b in suite.boundaries], dtype=float)
        return float(first_hold.std() / first_hold.mean())

    tight, loose = hold_cv(0.08), hold_cv(0.35)
    assert tight < 0.15 < loose


def _present(demo, dt: float) -> set[int]:  # type: ignore[no-untyped-def]
    """Grid indices k (t = k dt) at which a demonstration has a valid sample."""
    if demo.timestamps is None:
        return set(np.flatnonzero(~np.isnan(demo.positions[:, 0])).tolist())
    return set(np.round(np.asarray(demo.timestamps) / dt).astype(int).tolist())


def test_gaps_cover_a_boundary_and_keep_the_ground_truth() -> None:
    suite = phased_suite("minjerk-still", SEED)
    gapped, longest = ds.with_gap(suite, SEED)
    assert gapped.boundaries is suite.boundaries and gapped.n_phases == suite.n_phases
    for before, after, b in zip(suite.demos, gapped.demos, suite.boundaries):
        lost = np.array(sorted(_present(before, suite.dt) - _present(after, suite.dt)))
        span = lost.max() - lost.min() + 1
        assert 0.5 / suite.dt - 2 <= span <= 1.0 / suite.dt + 2  # one run of 0.5–1.0 s (±1 sample)
        assert not (set(range(lost.min(), lost.max() + 1)) & _present(after, suite.dt))  # nothing left inside
        assert np.any((b >= lost.min()) & (b <= lost.max()))  # it covers a boundary
    prepared = prepare(list(gapped.demos), max_gap=longest)  # the run is bridged, not an error
    assert len(prepared) == len(gapped.demos)


def test_pooled_f1_hand_worked() -> None:
    # demo 1: 2 of 2 found; demo 2: 1 of 2 found (one detection out of tolerance): tp 3, detections 4, refs 4
    det = [np.array([10, 50]), np.array([20, 90])]
    ref = [np.array([12, 49]), np.array([21, 60])]
    assert ds.pooled_f1(det, ref, 3) == pytest.approx(0.75)
    assert ds.pooled_f1([np.array([], dtype=int)], [np.array([], dtype=int)], 3) == 1.0


def test_paired_difference_and_its_interval() -> None:
    rng = np.random.default_rng(SEED)
    a = rng.uniform(0.5, 1.0, 12)
    rows = [{"hsmm_f1": x, "hmm_f1": x - 0.1 + 0.01 * rng.normal()} for x in a]
    p = ds._paired(rows, "f1")
    assert p["difference"] == pytest.approx(np.mean([r["hsmm_f1"] - r["hmm_f1"] for r in rows]))
    lo, hi = p["ci95"]
    assert lo < p["difference"] < hi and lo > 0.08 and hi < 0.12
    assert p["n_positive"] == 12 and p["n_negative"] == 0
    same = ds._paired([{"hsmm_f1": 0.9, "hmm_f1": 0.9}] * 5, "f1")
    assert same["difference"] == 0 and same["ci95"] == [0.0, 0.0]


def test_boundary_margins_respect_viterbi_optimality() -> None:
    from core import segment

    suite = ds.twin_hold_suite(5, cue=0.0, cv=0.08, replicate=1)  # margins of both signs on this one
    seg = segment(list(suite.demos[:6]), n_phases=suite.n_phases, duration="gamma")
    margin, gain, net = ds.boundary_margins(seg)
    assert margin.size == 6 * (suite.n_phases - 1)
    assert np.all(net <= 1e-9), net.max()
    assert np.all(net <= gain - margin + 1e-9)  # one move's gain − loss ≤ the best gain − the smallest loss
    assert np.any(margin < 0)  # the emissions alone would move some boundaries: the durations hold them


def test_score_suite_runs_every_arm_and_the_table_comes_from_the_report(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ds, "ARMS", {k: ds.ARMS[k] for k in ds.PAIR})  # the two arms of the paired difference
    full = ds.twin_hold_suite(SEED, cue=0.5, cv=0.08)
    small = dataclasses.replace(full, demos=full.demos[:4], boundaries=full.boundaries[:4], onsets=full.onsets[:4])
    row = ds.score_suite(small)
    for arm in ds.ARMS:
        assert 0.0 <= row[f"{arm}_f1"] <= 1.0 and 0.0 <= row[f"{arm}_f1_onset"] <= 1.0
        assert row[f"{arm}_be_s"] >= 0 and len(row[f"{arm}_duration_means_s"]) == small.n_phases
    assert 0.0 <= row["changed"] <= row["changed_any"] <= 1.0
    # the Viterbi path is optimal: no boundary move by δ gains more in duration log-probability than it loses in
    # emission log-likelihood (left-to-right transitions are 1)
    assert row["viterbi_improvable"] == 0.0 and np.isfinite(row["emission_margin_median"])
    row.update(scenario="twin-cue", split="test")
    summary = {"twin-cue": {"test": ds.summarise([row, dict(row)])}}
    summary["twin-cue"]["test"]["hmm-dmin1"] = summary["twin-cue"]["test"]["hmm"]
    report = {"cpu": "x", "test_seeds": [1], "test_entropy": 2, "dev_seeds": [0], "summary": summary}
    table = ds.markdown(report)
    assert f"| twin-cue | test | 2 | {row['hsmm_f1']:.3f} | {row['hmm_f1']:.3f} |" in table
