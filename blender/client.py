"""HTTP/JSON calls to a running ``betweener serve``, off Blender's main thread.

A :class:`Job` is a function of a :class:`Server` (urllib only: no torch, no
betweener inside Blender) run by one worker thread; its ``apply`` callback
runs on the main thread, from :func:`pump`, which a ``bpy.app.timers`` timer
calls while jobs are pending (bpy data may only be touched there). Jobs that
share a ``coalesce`` key replace each other while waiting, so a drag sends
only its newest position. A server that cannot be reached fails the job with
one message naming the command that starts it.

Every call carries the server's per-launch token (``Authorization: Bearer``,
docs/rig.md "Security"): the one in the server URL if it has ``?token=`` (the
address ``betweener serve`` prints, for a server on another machine), otherwise
the one a server on this machine wrote to ``~/.betweener/server-<port>.json``
(``$BETWEENER_RUNTIME_DIR`` instead of ``~/.betweener``), read at each call so a
restarted server's new token is picked up.
"""

from __future__ import annotations

import atexit
import ipaddress
import json
import os
import queue
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from typing import Any, Callable

TIMEOUT_S = 30.0  # a long shot's first regeneration; an unreachable server fails at once
PUMP_INTERVAL_S = 0.05


class ServerError(Exception):
    """A failed call; the message is what the artist sees."""


def _loopback(host: str) -> bool:
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def server_file(port: int) -> str:
    """Where a server on this machine keeps its URL and token (the server's guard.server_file)."""
    folder = os.environ.get("BETWEENER_RUNTIME_DIR") or os.path.join(os.path.expanduser("~"), ".betweener")
    return os.path.join(folder, f"server-{port}.json")


class Server:
    """The REST API of one server (docs/rig.md), e.g. ``Server("http://127.0.0.1:8000")``, or
    ``Server("http://studio:8000/?token=...")`` as ``betweener serve`` prints it."""

    def __init__(self, url: str):
        parts = urllib.parse.urlsplit(url.strip())
        self.given_token = urllib.parse.parse_qs(parts.query).get("token", [None])[0]
        self.url = urllib.parse.urlunsplit((parts.scheme, parts.netloc, parts.path, "", "")).rstrip("/")

    def token(self) -> str | None:
        """The token to send: the URL's, or the one in this machine's server file for a loopback URL."""
        if self.given_token:
            return self.given_token
        parts = urllib.parse.urlsplit(self.url)
        if not _loopback(parts.hostname or ""):  # never send this machine's token elsewhere
            return None
        try:
            with open(server_file(parts.port or 80)) as f:
                return json.load(f).get("token")
        except (OSError, ValueError, AttributeError):
            return None

    def start_command(self) -> str:
        port = urllib.parse.urlsplit(self.url).port or 8000
        return f"betweener serve --port {port}"

    def call(self, method: str, path: str, body: Any = None) -> Any:
        """One request; a ``body`` string is sent as plain text (a BVH take), anything else as JSON."""
        data, headers = None, {}
        if isinstance(body, str):
            data, headers = body.encode(), {"Content-Type": "text/plain"}
        elif body is not None:
            data, headers = json.dumps(body).encode(), {"Content-Type": "application/json"}
        token = self.token()
        if token:
            headers["Authorization"] = f"Bearer {token}"
        request = urllib.request.Request(self.url + path, data=data, method=method, headers=headers)
        try:
            with urllib.request.urlopen(request, timeout=TIMEOUT_S) as reply:
                return json.loads(reply.read())
        except urllib.error.HTTPError as e:
            try:
                detail = json.loads(e.read()).get("detail", e.reason)
            except ValueError:
                detail = e.reason
            if e.code == 404 and str(detail).startswith("session:"):
                detail += " (the server was restarted or closed it: press Set up again)"
            if e.code == 401:
                detail += (f" (no token for {self.url}: a server on this machine writes it to "
                           f"{server_file(urllib.parse.urlsplit(self.url).port or 80)}; for another machine, "
                           "paste the URL it printed, with ?token=, as the Server)")
            raise ServerError(f"{method} {path}: {detail}") from None
        except (urllib.error.URLError, OSError) as e:
            raise ServerError(f"The Betweener server is not running at {self.url} ({getattr(e, 'reason', e)}); "
                              f"start it with: {self.start_command()}") from None

    def get(self, path: str) -> Any:
        return self.call("GET", path)

    def put(self, path: str, body: Any) -> Any:
        return self.call("PUT", path, body)

    def post(self, path: str, body: Any = None) -> Any:
        return self.call("POST", path, {} if body is None else body)

    def delete(self, path: str) -> Any:
        return self.call("DELETE", path)


@dataclass
class Job:
    """``work(server)`` runs on the worker thread; ``apply(result)`` then runs on the main thread
    (not when work failed: then ``error`` holds the message and nothing is changed) and may
    return a follow-up job (``next``) that needed this one's answer."""

    server: Server
    work: Callable[[Server], Any]
    apply: Callable[[Any], Any] | None = None
    failed: Callable[[str], None] | None = None  # told the error on the main thread (no operator waits)
    coalesce: str | None = None
    result: Any = None
    error: str | None = None
    done: threading.Event = field(default_factory=threading.Event)  # set once applied (or failed)
    next: "Job | None" = None
    stale: bool = False  # replaced by a newer job of the same coalesce key before it ran


_pending: "queue.Queue[Job | None]" = queue.Queue()
_finished: "queue.Queue[Job]" = queue.Queue()
_waiting: dict[str, Job] = {}  # coalesce key -> the newest job not yet started
_lock = threading.Lock()
_worker: threading.Thread | None = None
_timer_on = False
hold: Callable[[], bool] = lambda: False  # True while answers must wait (the add-on sets it)
_outstanding = 0  # submitted jobs not yet applied (stale ones included)


def submit(job: Job) -> Job:
    """Queue ``job`` for the worker and make sure the main-thread pump runs."""
    global _worker, _outstanding
    with _lock:
        _outstanding += 1
        if job.coalesce is not None:
            old = _waiting.get(job.coalesce)
            if old is not None:
                old.stale = True
            _waiting[job.coalesce] = job
        if _worker is None or not _worker.is_alive():
            _worker = threading.Thread(target=_work, name="betweener-client", daemon=True)
            _worker.start()
    _pending.put(job)
    _start_timer()
    return job


def _work() -> None:
    while True:
        job = _pending.get()
        if job is None:  # stop(): the add-on is going away
            return
        with _lock:
            if job.coalesce is not None and _waiting.get(job.coalesce) is job:
                del _waiting[job.coalesce]
        if not job.stale:
            try:
                job.result = job.work(job.server)
            except ServerError as e:
                job.error = str(e)
            except Exception as e:  # a bug must reach the artist, not die with the thread
                job.error = f"{type(e).__name__}: {e}"
        _finished.put(job)


def pump() -> float | None:
    """Apply finished jobs on the main thread. A ``bpy.app.timers`` function: returns the
    interval to be called again while work is pending, None when idle."""
    global _timer_on, _outstanding
    while not hold():
        try:
            job = _finished.get_nowait()
        except queue.Empty:
            break
        if job.error is None and not job.stale and job.apply is not None:
            try:
                job.next = job.apply(job.result)
            except Exception as e:
                job.error = f"{type(e).__name__}: {e}"
        if job.error is not None and job.failed is not None:
            job.failed(job.error)
        job.done.set()
        with _lock:
            _outstanding -= 1
    with _lock:
        if _outstanding == 0:
            _timer_on = False
            return None
    return PUMP_INTERVAL_S


def _start_timer() -> None:
    global _timer_on
    import bpy

    if not _timer_on:
        _timer_on = True
        if not bpy.app.timers.is_registered(pump):  # wait() may have pumped it idle meanwhile
            bpy.app.timers.register(pump, first_interval=PUMP_INTERVAL_S, persistent=True)


def wait(job: Job, timeout: float = TIMEOUT_S + 5) -> Job:
    """Block until ``job`` is applied, pumping on this (the main) thread. For scripts and
    operators run without a UI (``execute``), where no timer event loop runs."""
    deadline = time.monotonic() + timeout
    while not job.done.is_set():
        pump()
        if time.monotonic() > deadline:
            job.error = job.error or f"no answer from {job.server.url} within {timeout:.0f} s"
            break
        time.sleep(0.01)
    return job


def wait_idle(timeout: float = TIMEOUT_S + 5) -> bool:
    """Pump until every submitted job is applied (as :func:`wait`, for jobs that a handler
    submitted); False if some are still running after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while pump() is not None:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def stop() -> None:
    """End the worker and unregister the pump (the add-on is being disabled, or Python exits:
    a bpy module crashes at exit while the thread still waits); queued jobs are dropped."""
    global _timer_on, _worker, _outstanding
    import bpy

    if _worker is not None and _worker.is_alive():
        _pending.put(None)
        _worker.join(timeout=2.0)
    _worker = None
    _outstanding = 0
    if bpy.app.timers.is_registered(pump):
        bpy.app.timers.unregister(pump)
    _timer_on = False


atexit.register(stop)
