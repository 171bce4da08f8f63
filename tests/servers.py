"""A real ``betweener serve`` for the tests that drive it from outside (the browser, Blender)."""

import contextlib
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def running_server(folder: Path, *args: str):
    """``betweener serve`` on a free port with projects in ``folder``/projects (more options in
    ``args``), once it answers; gives (url, process) and stops it afterwards."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "betweener", "serve", "--port", str(port),
                             "--projects", str(folder / "projects"), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            urllib.request.urlopen(url + "/api/info", timeout=2).read()
            break
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                pytest.fail("the server did not start:\n" + (proc.stdout.read() if proc.stdout else ""))
            time.sleep(0.2)
    try:
        yield url, proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=10)
