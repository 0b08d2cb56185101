"""Run the service as real subprocesses on loopback (for the demo client, the load test and tests).

:class:`ServerProcess` starts ``python -m uvicorn service.app:create_app --factory`` in its own process group with
the ``CADENCE_*`` variables it is given, waits until ``/readyz`` answers 200, and stops it with SIGTERM (graceful)
or :meth:`ServerProcess.kill` (SIGKILL to the whole group: the server and its worker processes, as a crash would).
Only ever binds to a loopback address.  :class:`WorkerProcess` does the same for ``cadence worker`` (ready when it
prints its ``ready`` line).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import httpx

__all__ = ["ServerProcess", "WorkerProcess", "free_port"]

_LOOPBACK = ("127.0.0.1", "localhost", "::1")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class ServerProcess:
    """A Cadence server in a subprocess.

    Parameters
    ----------
    database_url : str
        ``CADENCE_DATABASE_URL`` for the server.
    env : dict, optional
        More ``CADENCE_*`` variables (e.g. ``{"CADENCE_EXECUTOR": "serial"}``).
    host, port : loopback host and port (a free port by default).
    log_path : path, optional
        File for the server's stdout and stderr (default: discarded).
    """

    def __init__(
        self,
        database_url: str,
        *,
        env: dict[str, str] | None = None,
        host: str = "127.0.0.1",
        port: int | None = None,
        log_path: str | Path | None = None,
        cwd: str | Path | None = None,
    ) -> None:
        if host not in _LOOPBACK:
            raise ValueError(f"ServerProcess only binds to loopback, not {host!r}")
        self.host = host
        self.port = port or free_port(host)
        self.database_url = database_url
        self.extra_env = dict(env or {})
        self.log_path = Path(log_path) if log_path else None
        self.cwd = Path(cwd) if cwd else Path(__file__).resolve().parent.parent
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    def start(self, *, timeout: float = 120.0) -> ServerProcess:
        env = {k: v for k, v in os.environ.items() if not k.startswith("CADENCE_")}
        env.update({"CADENCE_DATABASE_URL": self.database_url, **self.extra_env})
        env.setdefault("MPLBACKEND", "Agg")
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = self.log_path.open("ab")
        self.proc = subprocess.Popen(
            self.command(),
            cwd=self.cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log or subprocess.DEVNULL,
            stderr=subprocess.STDOUT if self._log else subprocess.DEVNULL,
            start_new_session=True,
        )
        self.wait_ready(timeout=timeout)
        return self

    def command(self) -> list[str]:
        return [
            sys.executable,
            "-m",
            "uvicorn",
            "service.app:create_app",
            "--factory",
            "--host",
            self.host,
            "--port",
            str(self.port),
            "--log-level",
            "warning",
        ]

    def wait_ready(self, *, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        last: Any = None
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"the server exited with code {self.proc.returncode} (log: {self.log_path})")
            try:
                r = httpx.get(self.url + "/readyz", timeout=15.0)
                if r.status_code == 200:
                    return
                last = r.text
            except httpx.HTTPError as exc:
                last = exc
            time.sleep(0.2)
        raise TimeoutError(f"the server at {self.url} was not ready within {timeout:.0f} s ({last})")

    def stop(self, *, timeout: float = 30.0) -> int | None:
        """SIGTERM (uvicorn shuts the app down gracefully), then SIGKILL if it lingers."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        self._kill_group()
        return self._finish()

    def kill(self) -> int | None:
        """SIGKILL the server and every process of its group (its workers) — a crash, not a shutdown."""
        if self.proc is None:
            return None
        self._kill_group()
        self.proc.wait(timeout=30)
        return self._finish()

    def _kill_group(self) -> None:
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def _finish(self) -> int | None:
        code = self.proc.returncode if self.proc is not None else None
        self.proc = None
        if self._log is not None:
            self._log.close()
            self._log = None
        return code

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class WorkerProcess(ServerProcess):
    """``cadence worker`` in a subprocess (own process group), ready once it printed its ``ready`` line.

    ``log_path`` is required: readiness and the worker id are read from it.
    """

    def __init__(
        self,
        database_url: str,
        *,
        env: dict[str, str] | None = None,
        log_path: str | Path,
        slots: int | None = None,
        cwd: str | Path | None = None,
    ) -> None:
        super().__init__(database_url, env=env, log_path=log_path, cwd=cwd)
        self.slots = slots
        self.name: str | None = None

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "service.cli", "worker"]
        if self.slots is not None:
            cmd += ["--slots", str(self.slots)]
        return cmd

    def wait_ready(self, *, timeout: float = 120.0) -> None:
        assert self.log_path is not None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"the worker exited with code {self.proc.returncode} (log: {self.log_path})")
            for line in self.log_path.read_text(errors="replace").splitlines():
                if line.startswith("cadence worker ") and " ready:" in line:
                    self.name = line.split()[2]
                    return
            time.sleep(0.1)
        raise TimeoutError(f"the worker was not ready within {timeout:.0f} s (log: {self.log_path})")

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None
