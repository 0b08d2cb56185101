"""The cadence command line: learn → generate → risk → simulate, --json output and exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.cli import EXIT_BAD_INPUT, EXIT_INFEASIBLE, EXIT_OK, _obstacle, _via, main
from tools.demo_client import uav_demonstrations
from tools.loadtest import synthetic_skill_body


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    demos2d = tmp / "reach.json"
    demos2d.write_text(json.dumps(synthetic_skill_body("cli")))
    uav = tmp / "uav.json"
    uav.write_text(json.dumps({"dt": 0.05, "demonstrations": uav_demonstrations(4)}))
    return tmp, demos2d, uav


@pytest.fixture(scope="module")
def skill_file(files):
    tmp, demos2d, _ = files
    out = tmp / "reach.skill.json"
    code = main(
        ["learn", str(demos2d), "--out", str(out), "--n-phases", "2", "--fixed-weights", "--executor", "serial", "-q"]
    )
    assert code == EXIT_OK and out.is_file()
    return out


@pytest.fixture(scope="module")
def uav_skill_file(files):
    tmp, _, uav = files
    out = tmp / "uav.skill.json"
    assert (
        main(["learn", str(uav), "--out", str(out), "--n-phases", "3", "--fixed-weights", "--executor", "serial", "-q"])
        == EXIT_OK
    )
    return out


def test_specs_parse():
    assert _obstacle("sphere:1,2,3,0.5") == {"type": "sphere", "center": [1.0, 2.0, 3.0], "radius": 0.5}
    assert _obstacle("box:0,0,1,2") == {"type": "box", "center": [0.0, 0.0], "half_extents": [1.0, 2.0]}
    assert _via("phase:1:0.5:1,2") == {"phase": 1, "fraction": 0.5, "position": [1.0, 2.0]}
    assert _via("t:1.5:1,2") == {"t": 1.5, "position": [1.0, 2.0]}


@pytest.mark.parametrize(
    "argv",
    [
        ["learn", "/nonexistent/demos.json", "--out", "/tmp/x.json"],
        ["generate", "/nonexistent/skill.json", "--goal", "1", "2"],
        ["frobnicate"],
        ["generate"],
    ],
)
def test_bad_input_exits_2(argv, capsys):
    assert main(argv) == EXIT_BAD_INPUT
    assert capsys.readouterr().err


def test_help_exits_0(capsys):
    assert main(["--help"]) == EXIT_OK
    assert "learn" in capsys.readouterr().out


def test_learn_json_summary(files, capsys):
    tmp, demos2d, _ = files
    out = tmp / "again.skill.json"
    code = main(
        [
            "learn",
            str(demos2d),
            "--out",
            str(out),
            "--n-phases",
            "2",
            "--fixed-weights",
            "--executor",
            "serial",
            "-q",
            "--json",
        ]
    )
    assert code == EXIT_OK
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_phases"] == 2 and len(summary["boundaries"]) == 4 and summary["skill"] == str(out)


def test_learn_rejects_bad_demonstrations(files, capsys):
    tmp, _, _ = files
    bad = tmp / "bad.json"
    bad.write_text('{"dt": 0.1, "demonstrations": [{"positions": [[0, 0], [1, 1]]}, {"positions": [[0], [1]]}]}')
    assert main(["learn", str(bad), "--out", str(tmp / "never.json"), "--executor", "serial", "-q"]) == EXIT_BAD_INPUT
    assert "dimension" in capsys.readouterr().err
    assert not (tmp / "never.json").exists()


def test_segment_json(files, capsys):
    _, demos2d, _ = files
    assert main(["segment", str(demos2d), "--n-phases", "2", "--json", "--executor", "serial", "-q"]) == EXIT_OK
    out = json.loads(capsys.readouterr().out)
    assert out["n_phases"] == 2 and all(len(b["samples"]) == 1 for b in out["boundaries"])


def test_generate_risk_and_exit_codes(skill_file, files, capsys):
    tmp, _, _ = files
    traj = tmp / "traj.json"
    code = main(
        [
            "generate",
            str(skill_file),
            "--goal",
            "1.05",
            "0.02",
            "--obstacle",
            "sphere:0.4,0.5,0.05",
            "--out",
            str(traj),
            "--json",
        ]
    )
    assert code == EXIT_OK, capsys.readouterr().err
    data = json.loads(capsys.readouterr().out)
    assert data["feasible"] and np.allclose(data["position"][-1], [1.05, 0.02], atol=0.05)
    assert json.loads(traj.read_text())["t"] == data["t"]
    # wrong dimension of the goal: bad input
    assert main(["generate", str(skill_file), "--goal", "1", "2", "3"]) == EXIT_BAD_INPUT
    # the goal inside an obstacle: infeasible
    code = main(["generate", str(skill_file), "--goal", "1", "0", "--obstacle", "sphere:1,0,0.3"])
    assert code == EXIT_INFEASIBLE
    capsys.readouterr()
    assert main(["risk", str(skill_file), "--json"]) == EXIT_OK
    env = json.loads(capsys.readouterr().out)
    assert len(env["t"]) == len(env["mean"]) and env["phases"]
    assert main(["risk", str(skill_file), "--trajectory", str(traj), "--json"]) == EXIT_OK
    scored = json.loads(capsys.readouterr().out)
    assert scored["max_mahalanobis"] >= 0 and len(scored["mahalanobis"]) == len(data["t"])


def test_simulate_a_skill_on_the_uav(uav_skill_file, capsys):
    code = main(["simulate", str(uav_skill_file), "--robot", "uav", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == (EXIT_OK if report["success"] else EXIT_INFEASIBLE)
    assert report["collisions"] == 0 and report["tracking_rmse"] is not None


def test_segment_refine_onsets_flag_gives_the_refined_boundaries(tmp_path, capsys):
    from benchmarks.domains import manip
    from core.demos import load_demonstrations
    from core.segmentation import segment

    data = manip(n_subjects=2, demos_per_subject=2, rate=50, seed=2)  # moves with pauses: the refinement acts
    path = tmp_path / "manip.json"
    rows = [[[v if np.isfinite(v) else None for v in r] for r in d.positions.tolist()] for d in data.demos]
    body = {"dt": data.dt, "demonstrations": [{"positions": r} for r in rows]}  # dropped samples as null
    path.write_text(json.dumps(body))
    n = str(data.n_phases)
    argv = ["segment", str(path), "--n-phases", n, "--json", "--executor", "serial", "-q"]
    assert main(argv) == EXIT_OK
    plain = [b["samples"] for b in json.loads(capsys.readouterr().out)["boundaries"]]
    assert main([*argv, "--refine-onsets"]) == EXIT_OK
    refined = [b["samples"] for b in json.loads(capsys.readouterr().out)["boundaries"]]
    expected = segment(load_demonstrations(str(path)), n_phases=data.n_phases, refine_onsets=True)
    assert refined == [[int(x) for x in b] for b in expected.boundaries]
    assert refined != plain


def test_segment_recurrent_json_and_bad_combination(tmp_path, capsys):
    from benchmarks.domains.recurrent import recurrent_suite
    from core.segmentation import segment_recurrent

    suite = recurrent_suite("back-forth", 1)
    demo = suite.demos[0]
    path = tmp_path / "wipe.json"
    rows = [[v if np.isfinite(v) else None for v in r] for r in demo.positions.tolist()]
    body = {"demonstrations": [{"positions": rows, "timestamps": demo.timestamps.tolist()}]}
    path.write_text(json.dumps(body))
    argv = ["segment", str(path), "--recurrent", str(suite.n_kinds), "--json", "-q"]
    assert main(argv) == EXIT_OK
    out = json.loads(capsys.readouterr().out)
    from core.demos import load_demonstrations

    expected = segment_recurrent(load_demonstrations(str(path)), suite.n_kinds)
    assert out["n_kinds"] == suite.n_kinds
    assert out["boundaries"][0]["samples"] == [int(x) for x in expected.boundaries[0]]
    assert out["boundaries"][0]["kinds"] == [int(k) for k in expected.segment_labels[0]]
    assert len(out["boundaries"][0]["kinds"]) == len(out["boundaries"][0]["samples"]) + 1
    assert main([*argv, "--n-phases", "3"]) == EXIT_BAD_INPUT
    assert "--recurrent" in capsys.readouterr().err
