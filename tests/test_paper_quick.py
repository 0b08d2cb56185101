"""Smoke test of the report: ``benchmarks.paper.main(["--smoke", ...])`` runs the real pipeline end to end on tiny
suites and must write every table, the figures and machine-readable results."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from benchmarks import paper

TABLES = [
    "## Table 2",
    "## Table 3",
    "## Table 4",
    "## Table 5",
    "## Table 6",
    "## Table 7",
    "## Table A1",
    "## Table A2",
    "## Real data",
    "## Verdict on the targets",
    "## Conventions",
]
FIGURES = [
    "fig2_keyframes.png",
    "fig10_overlay_features.png",
    "fig11_semantic_time.png",
    "fig12_persistence.png",
    "fig13_selection.png",
    "fig14_generation.png",
]


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench-report")
    assert paper.main(["--smoke", "--out", str(out), "--seed", "0"]) == 0
    return out


def test_report_has_every_table_and_figure(report: Path) -> None:
    text = (report / "REPORT.md").read_text()
    for heading in TABLES:
        assert heading in text, heading
    for fig in FIGURES:
        assert (report / fig).stat().st_size > 1000, fig
        assert f"]({fig})" in text
    for method in (*paper.BASELINES, paper.OURS):
        assert f"| {method} |" in text, method
    assert "typed in from the paper" in text  # the paper's numbers are labelled as such
    assert re.search(r"wall time [0-9.]+ min", text)


def test_results_are_computed_per_demonstration(report: Path) -> None:
    res = json.loads((report / "results.json").read_text())
    assert res["profile"] == "smoke"
    for suite in ("UAV-Sim", "AV-Sim", "Manip-Sim"):
        m = res[suite]["metrics"]
        n = len(res[suite]["lengths"])
        ours = m[paper.OURS]
        for key in ("AE", "SOD", "GRE", "F1", "AAR", "TCR", "CR"):
            vals = np.asarray(ours[key], dtype=float)
            assert vals.shape == (n,), (suite, key)
        assert np.all((np.asarray(ours["F1"]) >= 0) & (np.asarray(ours["F1"]) <= 1))
        cr = np.asarray(ours["CR"], dtype=float)
        assert np.all(cr[np.isfinite(cr)] <= 100)
        assert {r["metric"] for r in res[suite]["tests"]} == {"AE", "SOD", "F1", "F1 (N−1)"}
        assert {r["baseline"] for r in res[suite]["tests"]} == set(paper.BASELINES)
        for peer in paper.PEERS:  # every peer scored on its raw detections and at exactly N − 1, per demonstration
            for key in ("F1", "F1 (N−1)"):
                vals = np.asarray(m[peer][key], dtype=float)
                assert vals.shape == (n,) and np.all((vals >= 0) & (vals <= 1)), (suite, peer, key)
        for peer in ("KernelCPD (rbf)", "Dynp (l2)"):  # n_bkps = N − 1: raw detections are the N − 1 boundaries
            assert m[peer]["F1"] == m[peer]["F1 (N−1)"]
        holm = [r["p_holm"] for r in res[suite]["tests"]]
        raw = [r["p"] for r in res[suite]["tests"]]
        assert all(h >= p - 1e-12 for h, p in zip(holm, raw))
    assert set(res["Table 7"]) == {"–", "t ↦ t^0.8", "t ↦ t^1.2", "noise σ = 0.05 m", "20% random drop"}
    assert set(res["Table A1"]) == {"UAV-Sim", "AV-Sim", "Manip-Sim"}
    assert set(res["Table A2"]) == {"2seg", "3seg"}
    assert set(res["real data"]) == {"wiping_fender", "grating_robotframe", "peeling"}
    for scores in res["real data"].values():
        for method in (*paper.BASELINES, paper.OURS):
            assert len(scores[method]["F1"]) == len(scores[method]["F1 (N−1)"]) > 0, method


def test_our_numbers_are_not_the_papers(report: Path) -> None:
    text = (report / "REPORT.md").read_text()
    ours_rows = [line for line in text.splitlines() if line.startswith(f"| {paper.OURS} | ")]
    paper_row = " | ".join(paper.PAPER_TABLES["UAV-Sim"][paper.OURS])
    assert ours_rows and all(paper_row not in line for line in ours_rows[:1])


def test_report_tables_are_the_json_figures(report: Path) -> None:
    """Every F1 cell of Tables 3–5 is the mean of the per-demonstration values written to results.json."""
    res = json.loads((report / "results.json").read_text())
    text = (report / "REPORT.md").read_text()
    assert res["cpu"] and res["wall_s"] > 0 and res["verdicts"]
    for suite in ("UAV-Sim", "AV-Sim", "Manip-Sim"):
        assert res["Table 2"][suite]["M"] == len(res[suite]["lengths"])
        assert res["Table 2"][suite]["t_viterbi_ms"] and res["Table 2"][suite]["end_to_end_s"] > 0
        section = text.split(f"— {suite} (")[1].split("BCa 95 %")[0]
        for method in (*paper.BASELINES, paper.OURS):
            row = next(line for line in section.splitlines() if line.startswith(f"| {method} |"))
            cells = [c.strip() for c in row.strip("|").split("|")]
            m = res[suite]["metrics"][method]
            assert cells[8].split(" ± ")[0] == f"{np.mean(m['F1']):.3f}", (suite, method)
            assert cells[9].split(" ± ")[0] == f"{np.mean(m['F1 (N−1)']):.3f}", (suite, method)
    assert res["Table 2"]["peak_rss_mb"] > 0


def test_the_committed_paper_report_shows_the_selections_of_its_json() -> None:
    """docs/paper/REPORT.md and results.json come from one run of ``python -m benchmarks.paper``: the N chosen per
    held-out demonstration in Table A1 must be the same in both (an edit of one alone fails here)."""
    import json
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "docs" / "paper"
    results = json.loads((root / "results.json").read_text())["Table A1"]
    text = (root / "REPORT.md").read_text()
    section = text[text.index("## Table A1") : text.index("## Table A2")]
    for suite, table in results.items():
        block = section[section.index(f"### {suite} ") :]
        for label in ("AE-only", "BIC-only", "Joint", "BIC_eff"):
            row = re.search(rf"^\| {re.escape(label)} \| ([0-9, ]+) \|", block, flags=re.M)
            assert row is not None, (suite, label)
            assert [int(n) for n in row.group(1).split(",")] == table[label]["N"], (suite, label)
    # the README's one-line summary of Table A1 is this JSON's
    def span(label: str) -> str:
        ns = [n for table in results.values() for n in table[label]["N"]]
        return f"{min(ns)}–{max(ns)}" if min(ns) != max(ns) else str(min(ns))

    readme = " ".join((root.parents[1] / "README.md").read_text().split())
    summary = f"J(N) picks {span('Joint')}, BIC_eff {span('BIC_eff')} and Eq (20) alone {span('BIC-only')}"
    assert summary in readme, summary
    parts = [f"{sum(n == 6 for n in table['BIC_eff']['N'])} of {len(table['BIC_eff']['N'])} {suite} folds"
             for suite, table in results.items()]
    sentence = "BIC_eff: the true 6 on " + ", ".join(parts[:-1]) + " and " + parts[-1]
    assert sentence in readme, sentence
