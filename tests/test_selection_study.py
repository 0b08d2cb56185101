"""The model-order study: its choice rule by hand; the pipeline's constants are the best cell of its committed grid."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from benchmarks.selection_study import choose, grid
from core.segmentation.pipeline import (
    SELECTION_COLLAPSE_FACTOR,
    SELECTION_CORRELATION_S,
    SELECTION_MAX_COLLAPSED,
    SELECTION_MIN_SEPARATION,
    SELECTION_TRANSITION_RATIO,
)

STUDY = Path(__file__).resolve().parents[1] / "docs" / "selection_study.json"


def _row() -> dict:
    # dt = 0.1 s, decimation 1: c = 1 s is 10 model steps.  BIC_eff = −2 ll / 10 + κ log(n / 10).
    # Two demonstrations of 500 samples, D_min = 5: N = 4's third state lasts 5 samples in one of the two.
    cands = [
        dict(n=2, log_likelihood=-1000.0, n_parameters=4, n_obs=1000, decimation=1, separations=[],
             min_duration=5, durations=[[250, 250], [240, 260]]),
        dict(n=3, log_likelihood=-700.0, n_parameters=6, n_obs=1000, decimation=1, separations=[0.4],
             min_duration=5, durations=[[200, 100, 200], [190, 110, 200]]),
        dict(n=4, log_likelihood=-690.0, n_parameters=20, n_obs=1000, decimation=1, separations=[2.0, 3.0],
             min_duration=5, durations=[[200, 100, 5, 195], [190, 110, 50, 150]]),
    ]
    return dict(family="hand", seed=0, n_true=2, dt=0.1, candidates=cands)


def test_choose_by_hand() -> None:
    row = _row()
    bic = [200.0 + 4 * math.log(100), 140.0 + 6 * math.log(100), 138.0 + 20 * math.log(100)]
    assert min(range(3), key=bic.__getitem__) == 1  # BIC_eff alone prefers N = 3
    assert choose(row, 1.0, None) == 3
    assert choose(row, 1.0, 0.5) == 2  # N = 3 has a transitional state; N = 4 is admitted but worse than N = 2
    assert choose(row, 1.0, 5.0) == 2  # nothing but N = 2 (separation inf) is admitted
    # c = 0.05 s is below one step, so c = 1: Eq (20) itself (2027.6, 1441.4, 1518.2); with N = 3 refused the
    # likelihood makes N = 4 better than N = 2
    assert choose(row, 0.05, None) == 3
    assert choose(row, 0.05, 0.5) == 4
    # N = 4's third state is squeezed to D_min in 1 of 2 demonstrations (fraction 0.5): refused above 0.5 only
    assert choose(row, 0.05, 0.5, 0.4, 1.0) == 2
    assert choose(row, 0.05, 0.5, 0.5, 1.0) == 4
    # with the factor 20 (100 samples) the second state of N = 3 and N = 4 counts as squeezed too (in 1 of 2)
    assert choose(row, 0.05, None, 0.4, 20.0) == 2
    # the brevity ratio: N = 3's middle state (medians 105 against 195 and 200) is not brief at ρ = 0.5, so the
    # separation rule does not examine it and N = 3 is admitted again; at ρ = 0.6 it is (105 < 117)
    assert choose(row, 1.0, 0.5, transition_ratio=0.5) == 3
    assert choose(row, 1.0, 0.5, transition_ratio=0.6) == 2
    cells = grid([row], correlation_times=(1.0,), separations=(None, 0.5), max_collapsed=(None, 0.4),
                 collapse_factors=(1.0,), transition_ratios=(None, 0.5))
    def cell(s, rho, theta, right, over):
        return dict(correlation_time=1.0, min_separation=s, transition_ratio=rho, max_collapsed=theta,
                    collapse_factor=1.0, right=right, under=0, over=over)

    assert cells == [  # s = None is listed once (at ρ = None): without the rule ρ changes nothing
        cell(None, None, None, 0, 1), cell(None, None, 0.4, 0, 1),
        cell(0.5, None, None, 1, 0), cell(0.5, None, 0.4, 1, 0),
        cell(0.5, 0.5, None, 0, 1), cell(0.5, 0.5, 0.4, 0, 1),
    ]


def test_pipeline_constants_are_the_best_cell_of_the_committed_study() -> None:
    report = json.loads(STUDY.read_text())
    assert report["n_suites"] == len(report["rows"]) > 0
    assert all(r["seed"] < 10_000 for r in report["rows"])  # dev seeds only (test seeds are drawn from 10 000 up)
    recomputed = grid(report["rows"], sorted({c["correlation_time"] for c in report["grid"]}),
                      list(dict.fromkeys(c["min_separation"] for c in report["grid"])),
                      list(dict.fromkeys(c["max_collapsed"] for c in report["grid"])),
                      sorted({c["collapse_factor"] for c in report["grid"]}),
                      list(dict.fromkeys(c["transition_ratio"] for c in report["grid"])))
    assert sorted(recomputed, key=str) == sorted(report["grid"], key=str)  # the grid comes from its rows
    ours = [c for c in report["grid"] if c["correlation_time"] == pytest.approx(SELECTION_CORRELATION_S)
            and c["min_separation"] == SELECTION_MIN_SEPARATION and c["transition_ratio"] == SELECTION_TRANSITION_RATIO
            and c["max_collapsed"] == SELECTION_MAX_COLLAPSED
            and c["collapse_factor"] == pytest.approx(SELECTION_COLLAPSE_FACTOR)]
    assert len(ours) == 1
    assert ours[0]["right"] == max(c["right"] for c in report["grid"])


def test_readme_quotes_the_study() -> None:
    report = json.loads(STUDY.read_text())
    readme = (STUDY.parents[1] / "README.md").read_text()
    best = max(c["right"] for c in report["grid"])
    without = max(c["right"] for c in report["grid"] if c["min_separation"] is None and c["max_collapsed"] is None)
    text = " ".join(readme.split())
    assert f"{best} of {report['n_suites']} dev suites right, against {without} for the best correlation time" in text
    cell = max(report["grid"], key=lambda c: c["right"])
    args = (cell["correlation_time"], cell["min_separation"], cell["max_collapsed"], cell["collapse_factor"])
    right = {True: 0, False: 0}
    total = {True: 0, False: 0}
    for row in report["rows"]:
        paper = row["family"].endswith("-sim")
        total[paper] += 1
        right[paper] += choose(row, *args, transition_ratio=cell["transition_ratio"]) == row["n_true"]
    assert (f"{right[False]} of the {total[False]} phased suites, {right[True]} of the {total[True]} "
            "paper-simulator ones") in text
    # the prose that states the pipeline's constants states these constants
    assert f"counts correlated samples once per {SELECTION_CORRELATION_S:g} s" in text
    assert f"under {SELECTION_TRANSITION_RATIO:g} × the shorter of its neighbours'" in text
    assert f"within {SELECTION_MIN_SEPARATION:g} pooled standard deviations" in text
    assert f"at most {SELECTION_COLLAPSE_FACTOR:g} × the shortest allowed duration" in text
    assert f"in more than {SELECTION_MAX_COLLAPSED:.0%}".replace("%", " %") + " of the demonstrations" in text


def test_the_held_out_dev_fold_comes_from_its_rows_and_the_readme_quotes_it() -> None:
    report = json.loads(STUDY.read_text())
    held = report["check"]
    assert not set(held["seeds"]) & set(report["seeds"])  # seeds no choice was made on
    assert {r["seed"] for r in held["rows"]} & set(report["seeds"]) == set()
    assert all(r["seed"] < 10_000 for r in held["rows"]) and held["n_suites"] == len(held["rows"])
    cell = report["best"]
    right = sum(choose(r, cell["correlation_time"], cell["min_separation"], cell["max_collapsed"],
                       cell["collapse_factor"], cell["transition_ratio"]) == r["n_true"] for r in held["rows"])
    assert held["right"] == right
    assert held["best_any_cell"] == max(c["right"] for c in grid(held["rows"]))
    text = " ".join((STUDY.parents[1] / "README.md").read_text().split())
    lo, hi = min(held["seeds"]), max(held["seeds"])
    assert (f"on the held-out dev seeds {lo}–{hi}, which no choice was made on, the same cell is right on "
            f"{held['right']} of {held['n_suites']} (the best cell there: {held['best_any_cell']};") in text
