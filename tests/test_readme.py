"""The README's tour is code a user will paste: run it as written."""

from __future__ import annotations

import re
from pathlib import Path


def test_readme_tour_runs() -> None:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no python tour"
    namespace: dict[str, object] = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102 - our own documentation
    report = namespace["report"]
    executable = namespace["executable"]
    assert executable.feasible, executable.reasons
    assert report.success, report.reasons
    assert report.collisions == 0
    # the sphere a third of the way along once made the arm's joint 2 brake between knots at 1.15x its
    # acceleration limit in MuJoCo while the plan said feasible: the executed joints keep every limit
    assert report.limit_violations == {"velocity": 0, "acceleration": 0, "torque": 0}
    assert executable.diagnostics["arm_joint_limit_use"] <= 0.85 + 1e-9


def test_readme_segmentation_figures_come_from_the_report_json() -> None:
    """The README's segmentation results are generated (``python -m benchmarks.segmentation_report --readme``)
    from docs/segmentation_report.json; this fails when either is edited without the other."""
    import json

    from benchmarks.segmentation_report import BEGIN, END, readme_block

    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text()
    block = text[text.index(BEGIN) : text.index(END) + len(END)]
    report = json.loads((root / "docs" / "segmentation_report.json").read_text())
    assert block == readme_block(report)


def test_readme_recurrent_figures_come_from_the_report_json() -> None:
    """The README's recurrent-phase results are generated (``python -m benchmarks.recurrent_report --readme``)
    from docs/recurrent_report.json, which holds dev, test and real rows."""
    import json

    from benchmarks.recurrent_report import BEGIN, END, readme_block

    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text()
    block = text[text.index(BEGIN) : text.index(END) + len(END)]
    report = json.loads((root / "docs" / "recurrent_report.json").read_text())
    assert {r["split"] for r in report["rows"]} == {"dev", "test", "real"}
    assert not set(report["test_seeds"]) & set(report["dev_seeds"])
    assert block == readme_block(report)


def test_readme_performance_figures_come_from_the_profile_json() -> None:
    """The README's performance block is generated (``cadence bench profile --readme README.md``) from
    docs/performance.json (``cadence bench profile --out docs/performance.json``); this fails when either is edited
    without the other.  No timing is asserted: only that the text and the measurement agree."""
    import json

    from benchmarks.profile import PARTS
    from benchmarks.profile_readme import BEGIN, END, readme_block

    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text()
    section = text[text.index("## Performance") :]
    section = section[: section.index("\n## ", 1)]
    assert text.count(BEGIN) == 1 and BEGIN in section and END in section, "the block belongs to ## Performance"
    block = section[section.index(BEGIN) : section.index(END) + len(END)]
    report = json.loads((root / "docs" / "performance.json").read_text())
    assert not report["quick"], "the committed figures come from a full run, not --quick"
    assert set(report["parts"]) == set(PARTS), "the committed run covers every part"
    for entry in report["parts"].values():  # the load around each part is recorded (the machine is shared)
        assert len(entry["load_average_before"]) == 3 and len(entry["load_average_after"]) == 3
    assert block == readme_block(report)


def test_performance_block_marks_missed_goals_and_formats_figures() -> None:
    """Hand-made report: a goal missed is marked missed, one met is bold, figures keep their significant digits."""
    import copy
    import json

    from benchmarks.profile_readme import readme_block, sig

    assert (sig(0.1149), sig(223.4), sig(-3.0), sig(0.00075), sig(1814.2, 3)) == ("0.11", "223", "−3.0", "0.00075",
                                                                                  "1814")
    root = Path(__file__).resolve().parents[1]
    report = json.loads((root / "docs" / "performance.json").read_text())
    fast, slow = copy.deepcopy(report), copy.deepcopy(report)
    fast["parts"]["frontend"]["figures"]["median_ms"] = 1.26
    slow["parts"]["frontend"]["figures"]["median_ms"] = 5.04
    assert "| ≤ 3.4 ms | **1.3 ms** |" in readme_block(fast)
    assert "| ≤ 3.4 ms | 5.0 ms — **missed** |" in readme_block(slow)
    slow["parts"]["calibration"]["figures"]["per_call_s"]["median"] = 0.115
    prose = " ".join(readme_block(slow).split())  # the sentences are wrapped
    assert "0.12 s — **missed**" in prose and "The calibration call misses its goal" in prose
    slow["parts"]["service"]["figures"]["median"]["p95_ms"] = 436.0
    fast["parts"]["service"]["figures"]["median"]["p95_ms"] = 181.0
    assert "p95 436 ms — **missed**" in readme_block(slow) and "**p95 181 ms** (median of" in readme_block(fast)


def test_profile_out_records_figures_machine_and_load(tmp_path: Path, capsys: object) -> None:
    """``cadence bench profile --only frontend --out F`` writes the part's figures (the dict its table prints), the
    CPU model, the Python version, the dates and the load average before and after the part."""
    import json
    import platform

    from benchmarks.evaluation import cpu_model
    from benchmarks.profile import main

    out = tmp_path / "performance.json"
    assert main(["--only", "frontend", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert (report["cpu"], report["python"], report["quick"]) == (cpu_model(), platform.python_version(), False)
    assert report["started"] <= report["finished"] and list(report["parts"]) == ["frontend"]
    entry = report["parts"]["frontend"]
    assert len(entry["load_average_before"]) == len(entry["load_average_after"]) == 3
    fig = entry["figures"]
    assert fig["n_samples"] == 2900 and fig["repeats"] == 50 and fig["n_keyframes"] >= 1
    assert fig["p25_ms"] <= fig["median_ms"] <= fig["p75_ms"]
    assert f"median {fig['median_ms']:.3f} ms" in capsys.readouterr().out  # type: ignore[attr-defined]


def test_rewrite_block_replaces_between_the_markers_and_refuses_a_file_without_them(tmp_path: Path) -> None:
    import pytest

    from benchmarks.evaluation import rewrite_block

    path = tmp_path / "R.md"
    path.write_text("head\n<!-- a -->\nold\n<!-- b -->\ntail\n")
    rewrite_block(path, "<!-- a -->", "<!-- b -->", "<!-- a -->\nnew\n<!-- b -->")
    assert path.read_text() == "head\n<!-- a -->\nnew\n<!-- b -->\ntail\n"
    path.write_text("no markers\n")
    with pytest.raises(ValueError, match="no <!-- a -->"):
        rewrite_block(path, "<!-- a -->", "<!-- b -->", "x")
