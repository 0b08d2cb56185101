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
