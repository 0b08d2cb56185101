"""Polling helpers shared by the service tests: wait for a condition, or for a skill's training to end."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def wait_until(predicate: Callable[[], Any], timeout: float, what: str, poll: float = 0.02) -> Any:
    """The first truthy value of ``predicate()`` within ``timeout`` seconds; AssertionError naming ``what`` else."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def wait_trained(client: Any, skill_id: str, timeout: float = 240.0) -> dict:
    """The skill's JSON once its status is "ready" or "failed" (polled every 0.2 s through ``client``)."""

    def finished() -> dict | None:
        body = client.get(f"/v1/skills/{skill_id}").json()
        return body if body["status"] in ("ready", "failed") else None

    return wait_until(finished, timeout, f"skill {skill_id} to finish training", poll=0.2)
