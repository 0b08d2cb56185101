"""A real uvicorn server on loopback: end to end over HTTP, a short load run, and schemathesis fuzzing.

Fuzzing covers every endpoint; no input may produce a 5xx.  Bounded: a few generated examples per operation,
schema-conforming ("positive") and schema-violating ("negative").
Half of the cases that name a skill are pointed at a trained skill, so bodies reach the planner, risk and
simulation code rather than stopping at a 404.  (Schemathesis' own pytest plugin does not run on pytest 9, so the
operations' Hypothesis strategies are driven directly.)
"""

from __future__ import annotations

import httpx
import pytest

schemathesis = pytest.importorskip("schemathesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402

from service.app import create_app  # noqa: E402
from service.server import ServerProcess  # noqa: E402
from tools.loadtest import run_load, synthetic_skill_body, train_skill  # noqa: E402

MAX_EXAMPLES = 6


def _cases() -> list:
    """(operation, mode) pairs; negative cases only for operations that take some input."""
    spec = create_app().openapi()  # no lifespan: building the schema is cheap and touches nothing
    out = []
    for path, item in spec["paths"].items():
        for method, op in item.items():
            label = f"{method.upper()} {path}"
            out.append(pytest.param(label, GenerationMode.POSITIVE, id=f"{label}-positive"))
            if op.get("parameters") or op.get("requestBody"):
                out.append(pytest.param(label, GenerationMode.NEGATIVE, id=f"{label}-negative"))
    return out


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    with ServerProcess(
        f"sqlite:///{tmp / 'fuzz.sqlite'}",
        env={"CADENCE_EXECUTOR": "serial", "CADENCE_COMPUTE_WORKERS": "1", "CADENCE_COMPUTE_TIMEOUT_S": "60"},
        log_path=tmp / "server.log",
    ) as srv:
        with httpx.Client(base_url=srv.url, timeout=120) as client:
            srv.skill_id = train_skill(client, synthetic_skill_body("fuzz"))["skill_id"]
        yield srv


def test_end_to_end_over_http_and_a_short_load_run(server):
    sid = server.skill_id
    with httpx.Client(base_url=server.url, timeout=120) as client:
        assert client.get("/readyz").json()["status"] == "ready"
        skill = client.get(f"/v1/skills/{sid}").json()
        assert skill["status"] == "ready" and skill["n_phases"] == 2
        r = client.post(f"/v1/skills/{sid}/trajectories", json={"goal": [1.0, 0.05]})
        assert r.status_code == 201, r.text
        assert r.json()["feasible"] and client.get(f"/v1/skills/{sid}/trajectories/{r.json()['id']}").status_code == 200
        bad = client.post(
            f"/v1/skills/{sid}/trajectories", content=b"[1, 2", headers={"content-type": "application/json"}
        )
        assert bad.status_code == 422
    result = run_load(server.url, sid, clients=4, duration=3.0, goal=[1.0, 0.0], server_pid=server.proc.pid)
    assert result.n_errors == 0, result.errors
    summary = result.summary()
    assert summary["ok"] == len(result.latencies_ms) > 0 and summary["p95_ms"] >= summary["p50_ms"]
    assert set(summary["load_average"]) == {"start_1min", "end_1min"}
    cpu = summary["cpu"]  # the server and its workers did the planning; this process only sent requests
    assert cpu is not None and cpu["server_s"] > 0 and cpu["client_s"] > 0 and cpu["other_s"] >= 0
    assert cpu["api_process_s"] > 0 and cpu["workers_s"] > 0  # both the API and its compute workers worked
    assert abs(cpu["api_process_s"] + cpu["workers_s"] - cpu["server_s"]) < 0.02
    with pytest.raises(ValueError, match="loopback"):
        run_load("http://10.1.2.3:80", sid, clients=1, duration=0.1)


@pytest.fixture(scope="module")
def api_schema(server):
    return schemathesis.openapi.from_url(server.url + "/openapi.json")


@pytest.mark.parametrize(("label", "mode"), _cases())
def test_no_input_gives_a_server_error(api_schema, server, label, mode):
    operation = next(r.ok() for r in api_schema.get_all_operations() if r.ok().label == label)

    @given(case=operation.as_strategy(generation_mode=mode), use_trained=st.booleans())
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    def run(case, use_trained):
        params = case.path_parameters or {}
        if "skill_id" in params and use_trained and operation.method.upper() != "DELETE":
            params["skill_id"] = server.skill_id
        response = case.call(base_url=server.url, timeout=120)
        assert response.status_code < 500, (
            f"{case.method} {case.formatted_path} body={str(case.body)[:300]!r}: "
            f"{response.status_code} {response.text[:300]}"
        )

    run()
    with httpx.Client(base_url=server.url, timeout=30) as client:  # the trained skill survived the fuzzing
        assert client.get(f"/v1/skills/{server.skill_id}").json()["status"] == "ready"
