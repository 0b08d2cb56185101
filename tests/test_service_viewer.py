"""The skill viewer: its data (thinning, semantic time, duration pmfs) and the page in a real headless Chromium.

The browser part needs Debian's ``chromium`` (``.ci/run`` installs it) and the ``playwright`` package (dev extra);
it drives ``/usr/bin/chromium`` itself (no browser download).  A UAV-Sim-sized skill (24 flights × ~3000 samples,
3-D) is trained by a real server, planned around an obstacle and simulated in MuJoCo; its page must load with no
console error, draw every plot (DOM and a screenshot whose pixels are not blank) and be drawn within 2 s.
"""

from __future__ import annotations

import io
import os
import shutil
import time

import httpx
import numpy as np
import pytest
from _waiting import wait_trained

from service.server import ServerProcess
from service.viewer.data import thin, view_data
from tools.demo_client import uav_demonstrations
from tools.loadtest import synthetic_skill_body

# .ci/run installs Debian's chromium and names it here; then a missing browser or playwright is an error, not a skip
REQUIRED = os.environ.get("CADENCE_TEST_CHROMIUM")
CHROMIUM = REQUIRED or shutil.which("chromium") or "/usr/bin/chromium"
# the flags that work on this kind of machine (no sandbox as root, no background connections to a closed network)
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


# ------------------------------------------------------------------------------------------------ data


def test_thin_keeps_ends_and_spreads_evenly():
    np.testing.assert_array_equal(thin(5, 10), [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(thin(11, 3), [0, 5, 10])
    np.testing.assert_array_equal(thin(10, 4), [0, 3, 6, 9])
    idx = thin(3001, 400)
    assert idx[0] == 0 and idx[-1] == 3000 and len(idx) == 400 and np.all(np.diff(idx) > 0)
    assert np.diff(idx).max() - np.diff(idx).min() <= 1
    assert len(thin(0, 10)) == 0
    with pytest.raises(ValueError):
        thin(10, 1)


@pytest.fixture(scope="module")
def small_skill():
    from core.demos import demonstrations_from_dict
    from core.skill import learn_skill

    demos = demonstrations_from_dict(synthetic_skill_body("view", n_demos=3, seed=4))
    return learn_skill(demos, n_phases=2, learn_weights=False, random_state=0), demos


def test_view_data_semantic_time_boundaries_and_duration_pmfs(small_skill):
    skill, demos = small_skill
    data = view_data(skill, demos, {"id": "s", "name": "view", "summary": {"primitive": "promp"}}, max_points=50)
    assert data["skill"]["n_phases"] == 2 and len(data["demos"]) == 3 and data["axes"] == ["x", "y"]
    for demo, raw, b in zip(data["demos"], demos, skill.boundaries):
        prepared = skill.prepare(raw)
        assert len(demo["t"]) == len(demo["semantic"]) == len(demo["position"]) == min(50, prepared.n_samples)
        semantic = np.asarray(demo["semantic"])
        assert semantic[0] == 0.0 and semantic[-1] == 2.0 and np.all(np.diff(semantic) > 0)
        # the semantic time of a boundary sample is exactly its phase index; its time is the boundary's
        np.testing.assert_allclose(demo["boundaries_s"], prepared.t[b] - prepared.t[0], atol=1e-4)
        t = np.asarray(demo["t"])
        for k, tb in enumerate(demo["boundaries_s"], start=1):
            before, after = semantic[t < tb - 1e-9], semantic[t >= tb - 1e-9]
            assert np.all(before < k) and np.all(after >= k)
    for d, fitted in zip(data["durations"], skill.durations):
        pmf, x = np.asarray(d["pmf"]), np.asarray(d["x_s"])
        assert abs(pmf.sum() - 1.0) < 1e-3  # the support kept holds all but a negligible mass
        assert abs((x * pmf).sum() / pmf.sum() - fitted.mean_s) < 0.02 * fitted.mean_s  # the pmf's mean is the fit's
    env = data["envelope"]
    assert len(env["t"]) <= 50 and np.all(np.asarray(env["lower"]) <= np.asarray(env["upper"]))
    assert data["trajectory"] is None and data["simulation"] is None


def test_view_data_of_a_trajectory_and_a_simulation(small_skill):
    skill, demos = small_skill
    t = np.linspace(0.0, 2.0, 1000)
    trajectory = {
        "id": "tr",
        "request": {"obstacles": [{"type": "sphere", "center": [0.5, 0.1], "radius": 0.05}], "goal": [1.0, 0.0]},
        "result": {"t": t.tolist(), "position": np.stack([t / 2, 0 * t], 1).tolist(), "feasible": True},
    }
    deviation = np.stack([0.03 * np.ones_like(t), 0.04 * np.ones_like(t)], 1)
    simulation = {
        "id": "si",
        "request": {},
        "result": {"robot": "uav", "success": True, "states": {"t": t.tolist(), "deviation": deviation.tolist()}},
    }
    data = view_data(skill, demos, {"id": "s", "name": "v", "summary": {}}, trajectory, simulation, max_points=100)
    assert len(data["trajectory"]["t"]) == 100 and data["trajectory"]["obstacles"][0]["radius"] == 0.05
    np.testing.assert_allclose(data["simulation"]["tracking_error"], 0.05)  # |(0.03, 0.04)|
    assert data["simulation"]["t"][0] == 0.0 and data["simulation"]["t"][-1] == 2.0


# ------------------------------------------------------------------------------------------------ browser


@pytest.fixture(scope="module")
def browser():
    if REQUIRED:
        from playwright import sync_api

        assert os.path.exists(CHROMIUM), f"CADENCE_TEST_CHROMIUM={CHROMIUM} does not exist"
    else:
        sync_api = pytest.importorskip("playwright.sync_api")
        if not os.path.exists(CHROMIUM):
            pytest.skip("Debian's chromium is not installed (.ci/run installs it)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer")
    env = {"CADENCE_EXECUTOR": "serial", "CADENCE_COMPUTE_WORKERS": "1", "CADENCE_MAX_BODY_BYTES": str(64 << 20)}
    with ServerProcess(f"sqlite:///{tmp / 'viewer.sqlite'}", env=env, log_path=tmp / "server.log") as server:
        with httpx.Client(base_url=server.url, timeout=120) as client:
            uav = {
                "name": "uav-sized",
                "dt": 0.01,
                "demonstrations": uav_demonstrations(24, dt=0.01, seed=1, time_scale=5.0),
                "config": {"n_phases": 3, "learn_weights": False, "robot": "uav"},
            }
            auto = synthetic_skill_body("auto-n", n_demos=3, seed=2)
            auto["config"]["n_phases"] = "auto"
            ids = [client.post("/v1/skills", json=body).json()["skill_id"] for body in (uav, auto)]
            skills = [_ready(client, sid) for sid in ids]
            uav_skill = skills[0]
            envelope = client.get(f"/v1/skills/{ids[0]}/risk").json()
            mean = np.asarray(envelope["mean"])
            goal = (mean[-1] + [0.3, -0.2, 0.0]).tolist()
            centre = mean[len(mean) // 2].tolist()
            planned = client.post(
                f"/v1/skills/{ids[0]}/trajectories",
                json={"goal": goal, "obstacles": [{"type": "sphere", "center": centre, "radius": 0.2}], "dt": 0.05},
            )
            assert planned.status_code == 201, planned.text
            simulated = client.post(
                f"/v1/skills/{ids[0]}/simulations", json={"trajectory_id": planned.json()["id"], "robot": "uav"}
            )
            assert simulated.status_code == 201, simulated.text
            server.skills = skills
            server.uav_samples = sum(len(d["positions"]) for d in uav["demonstrations"])
            assert uav_skill["view_url"].endswith(f"/v1/skills/{ids[0]}/view")
            yield server


def _ready(client, skill_id, timeout=240.0):
    skill = wait_trained(client, skill_id, timeout)
    assert skill["status"] == "ready", skill
    return skill


def _open(browser, url):
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    problems: list[str] = []
    page.on("console", lambda msg: problems.append(f"console {msg.type}: {msg.text}") if msg.type == "error" else None)
    page.on("pageerror", lambda exc: problems.append(f"page error: {exc}"))
    page.on("requestfailed", lambda req: problems.append(f"request failed: {req.url}"))
    started = time.perf_counter()
    response = page.goto(url, wait_until="load")
    page.wait_for_selector("body[data-rendered='true']", timeout=10_000)
    return page, response, time.perf_counter() - started, problems


def test_the_page_of_a_uav_sized_skill_draws_every_plot_fast(browser, served):
    from PIL import Image

    skill = served.skills[0]
    assert served.uav_samples > 24 * 2500
    cold = _open(browser, skill["view_url"])  # the first view of the skill in this server
    cold[0].close()
    page, response, seconds, problems = _open(browser, skill["view_url"])
    try:
        assert response.status == 200 and "default-src 'none'" in response.headers["content-security-policy"]
        assert problems == [] and cold[3] == []
        render_ms = float(page.get_attribute("body", "data-render-ms"))
        plots = page.locator("svg.plot")
        assert plots.count() == 2 + 1 + 1 + 3 + 1 + 1  # demos ×2, timeline, durations, envelope ×3, plan, simulation
        series = [int(plots.nth(i).get_attribute("data-series")) for i in range(plots.count())]
        assert series[0] == series[1] == 24 and series[3:] == [3, 3, 3, 3, 2, 1]  # pmfs, (mean, plan, band) ×3
        assert page.locator("#timeline rect.phase-bar").count() == 3
        assert page.locator("#demos-physical circle.marker").count() == 24 * 2  # two boundaries per flight
        assert page.locator("#trajectory .obstacle").count() == 1 and page.locator("#envelope path.band").count() == 3
        assert page.locator("#selection .empty").count() == 1  # N was fixed: no J(N) curve, and the page says so
        assert page.locator("#durations path.series").count() == 3
        assert page.locator("#simulation path.series").count() == 1
        assert "success" in page.text_content("#simulation-note") or "FAILURE" in page.text_content("#simulation-note")
        png = page.screenshot(full_page=True)
        if os.environ.get("CADENCE_VIEWER_SCREENSHOT"):  # to look at it
            with open(os.environ["CADENCE_VIEWER_SCREENSHOT"], "wb") as f:
                f.write(png)
        pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        not_white = (pixels < 240).any(axis=2).mean()
        colours = len(np.unique(pixels.reshape(-1, 3)[::7], axis=0))
        print(f"viewer: page {len(response.body()) / 1e6:.2f} MB, cold {cold[2]:.2f} s, warm {seconds:.2f} s "
              f"(drawing {render_ms:.0f} ms), "
              f"{len(png) / 1e3:.0f} kB screenshot, {not_white:.1%} non-white pixels, {colours} colours")
        assert not_white > 0.03 and colours > 20
        assert seconds <= 2.0, f"the page took {seconds:.2f} s"
    finally:
        page.close()


def test_the_page_draws_the_selection_curves_and_a_changed_axis(browser, served):
    page, response, _, problems = _open(browser, served.skills[1]["view_url"])
    try:
        assert response.status == 200 and problems == []
        assert page.locator("#selection path.series").count() == 3  # AE~, BIC~, J(N)
        assert page.locator("#selection circle.marker").count() == 1  # the chosen N
        before = page.locator("#demos-physical path.series").first.get_attribute("d")
        page.select_option("#axis", "1")
        after = page.locator("#demos-physical path.series").first.get_attribute("d")
        assert before != after
        assert page.locator("#trajectory .empty").count() == 1 and page.locator("#simulation .empty").count() == 1
    finally:
        page.close()
