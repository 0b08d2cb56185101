"""benchmarks.restart_study: both arms on one dev suite, and the summary's bookkeeping by hand."""

from __future__ import annotations

import pytest

from benchmarks import restart_study


def test_without_split_merge_switches_the_restart_off_and_back_on() -> None:
    from core.segmentation import alignment

    original = alignment.split_merge_fit
    with restart_study.without_split_merge():
        assert alignment.split_merge_fit is not original
        assert alignment.split_merge_fit(None, None, 4, {}) is None
    assert alignment.split_merge_fit is original


def test_summary_by_hand() -> None:
    rows = [dict(with_settled=1.0, without_settled=0.8, with_onset=0.9, without_onset=0.7,
                 with_seconds=2.0, without_seconds=1.5),
            dict(with_settled=0.85, without_settled=0.95, with_onset=0.85, without_onset=0.9,
                 with_seconds=1.0, without_seconds=1.0),
            dict(with_settled=0.92, without_settled=0.92, with_onset=0.75, without_onset=0.75,
                 with_seconds=1.0, without_seconds=0.5)]
    s = restart_study.summarise(rows)
    assert s["n_suites"] == 3 and s["better"] == 1 and s["worse"] == 1
    assert s["with_at_least_0.90"] == 2 and s["without_at_least_0.90"] == 2
    assert s["with_onsets_at_least_0.80"] == 2 and s["without_onsets_at_least_0.80"] == 1
    assert s["mean_difference"] == pytest.approx((0.2 - 0.1 + 0.0) / 3)
    assert s["seconds"] == {"with": 4.0, "without": 3.0}


def test_a_dev_suite_the_restart_fixes() -> None:
    """A dev suite of the fold the restart was measured on (orientation-twist 21: 0.80 without, 1.00 with)."""
    row = restart_study.suite_row("orientation-twist", 21)
    assert row["with_log_likelihood"] > row["without_log_likelihood"]
    assert row["without_settled"] < 0.9 <= row["with_settled"]


def test_rejects_test_seeds() -> None:
    with pytest.raises(SystemExit):
        restart_study.main(["--seeds", "10000-10001"])


def test_parse_seeds_by_hand() -> None:
    from benchmarks.evaluation import parse_seeds

    assert parse_seeds("70-83") == list(range(70, 84))
    assert parse_seeds("0-2,5") == [0, 1, 2, 5]
    assert parse_seeds("7") == [7]
