"""A real ``betweener serve`` for the tests that drive it from outside (the browser, Blender)."""

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class RunningServer:
    """A started server: ``url, proc = server`` as before, and its token and runtime folder (where
    it wrote ``server-<port>.json``; clients find it through ``env``)."""

    url: str
    proc: subprocess.Popen
    token: str
    runtime: Path

    def __iter__(self):
        return iter((self.url, self.proc))

    @property
    def editor_url(self) -> str:
        return f"{self.url}/?token={self.token}"

    @property
    def env(self) -> dict:
        return {"BETWEENER_RUNTIME_DIR": str(self.runtime)}

    def get(self, path: str, timeout: float = 10):
        request = urllib.request.Request(self.url + path, headers={"Authorization": f"Bearer {self.token}"})
        with urllib.request.urlopen(request, timeout=timeout) as reply:
            return json.loads(reply.read())


def start_server(folder: Path, *args: str, command: str = "serve") -> tuple[subprocess.Popen, int, Path]:
    """Start ``betweener serve`` (or ``edit``) on a free port, its runtime folder in ``folder``."""
    port, runtime = free_port(), folder / "runtime"
    proc = subprocess.Popen([sys.executable, "-m", "betweener", command, "--port", str(port),
                             "--projects", str(folder / "projects"), *args],
                            env={**os.environ, "BETWEENER_RUNTIME_DIR": str(runtime)},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return proc, port, runtime


def wait_for(proc: subprocess.Popen, port: int, runtime: Path, timeout: float = 60) -> RunningServer:
    """The server once its server file is written and it answers /api/info with the token in it."""
    deadline, file = time.monotonic() + timeout, runtime / f"server-{port}.json"
    while True:
        try:
            token = json.loads(file.read_text())["token"]
            server = RunningServer(f"http://127.0.0.1:{port}", proc, token, runtime)
            server.get("/api/info", timeout=2)
            return server
        except (OSError, ValueError, KeyError):
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail("the server did not start:\n" + (proc.stdout.read() if proc.stdout else ""))
            time.sleep(0.2)


@contextlib.contextmanager
def running_server(folder: Path, *args: str):
    """``betweener serve`` on a free port with projects in ``folder``/projects (more options in
    ``args``), once it answers; gives a RunningServer (``url, proc = ...``) and stops it afterwards."""
    proc, port, runtime = start_server(folder, *args)
    server = wait_for(proc, port, runtime)
    try:
        yield server
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=10)
