"""Who may use the server: its own page, on this machine, with this launch's token.

Three checks run on every request and WebSocket before any route does (as Jupyter's
server makes them):

- **Host**: the ``Host`` header must name this machine: ``localhost``, a loopback
  address (``127.0.0.1``, ``[::1]``), any port; or a name the user allowed with
  ``--allow-host`` (``*``: any), or the address ``--host`` binds. A web page that
  re-points its own domain at 127.0.0.1 (DNS rebinding) still sends its domain as
  the Host, and is refused (403).
- **Origin**: a WebSocket and every state-changing request (POST, PUT, PATCH,
  DELETE) that carries an ``Origin`` must come from the server's own origin (the
  Origin's host and port are the Host's); ``Origin: null`` (a sandboxed frame, a
  file) is refused (403). Another page's form or script is refused this way.
- **Token**: the whole API (``/api/...``, the live WebSocket included) needs the
  launch's token, as ``Authorization: Bearer TOKEN`` or ``?token=TOKEN`` (401
  without it). The editor's page itself (``/``, ``/assets``), ``/docs`` and
  ``/openapi.json`` load without it.

The token is made per launch (``secrets.token_urlsafe``) and written with the
server's URL to :func:`server_file` (``~/.betweener/server-<port>.json``, mode
0600, or under ``$BETWEENER_RUNTIME_DIR``), where the Blender add-on reads it; the
file goes when the server stops.
"""

from __future__ import annotations

import ipaddress
import json
import os
import secrets
from collections.abc import Iterable
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from starlette.datastructures import Headers
from starlette.responses import JSONResponse

from betweener.formats.files import atomic_write

LOOPBACK_NAMES = frozenset({"localhost"})
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
RUNTIME_ENV = "BETWEENER_RUNTIME_DIR"  # where the server files go (default ~/.betweener)
WS_POLICY = 1008                       # the WebSocket close code of a refusal (policy violation)


def new_token() -> str:
    return secrets.token_urlsafe(32)


def host_name(host: str) -> str | None:
    """The name or address of a Host header (``name``, ``name:port``, ``[v6]:port``), lower case;
    None when it is not one."""
    host = host.strip().lower()
    if host.startswith("["):
        name, bracket, rest = host[1:].partition("]")
        if not bracket or (rest and not (rest.startswith(":") and rest[1:].isdigit())):
            return None
        return name
    name, _, port = host.partition(":")
    if not name or (port and not port.isdigit()):
        return None
    return name


def is_loopback(name: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1)."""
    if name in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def remote_warning(host: str) -> str | None:
    """What ``betweener serve --host host`` warns about, None for a loopback address."""
    if is_loopback(host.strip("[]").lower()):
        return None
    return (f"warning: serving on {host}: other machines can reach the server. The token (in the URL printed "
            "below) is still required, and requests must name this machine as --allow-host allows "
            "(docs/rig.md, Security)")


def _same_origin(origin: str, host: str) -> bool:
    parts = urlsplit(origin.strip())
    return parts.scheme in ("http", "https") and bool(parts.netloc) and parts.netloc.lower() == host.strip().lower() \
        and parts.path in ("", "/") and not parts.query


class Guard:
    """ASGI middleware making the three checks (module docstring) before the app sees a request."""

    def __init__(self, app, token: str, allow_hosts: Iterable[str] = ()):
        if not token:
            raise ValueError("token: the server needs a non-empty token")
        self.app, self.token = app, token.encode()
        self.hosts = frozenset(h.strip().lower().strip("[]") for h in allow_hosts if h.strip())

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        refusal = self.refusal(scope)
        if refusal is None:
            return await self.app(scope, receive, send)
        status, detail = refusal
        if scope["type"] == "websocket":  # refused before the handshake: the client sees a 403
            await send({"type": "websocket.close", "code": WS_POLICY, "reason": detail[:120]})
            return
        headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
        await JSONResponse({"detail": detail}, status_code=status, headers=headers)(scope, receive, send)

    def host_allowed(self, name: str) -> bool:
        return is_loopback(name) or "*" in self.hosts or name in self.hosts

    def refusal(self, scope) -> tuple[int, str] | None:
        """(status, detail) of a request that fails a check, None for one that passes."""
        headers = Headers(scope=scope)
        host = headers.get("host", "")
        name = host_name(host)
        if name is None or not self.host_allowed(name):
            return 403, (f"host: '{host[:64]}' is not this machine's name (the server answers localhost and "
                         "loopback addresses; betweener serve --allow-host NAME allows another)")
        origin = headers.get("origin")
        checked = scope["type"] == "websocket" or scope.get("method") in STATE_CHANGING
        if origin is not None and checked and not _same_origin(origin, host):
            return 403, f"origin: '{origin[:64]}' is not this server's own page"
        path = scope.get("path", "")
        if (path == "/api" or path.startswith("/api/")) and not self.token_given(scope, headers):
            return 401, ("token: missing or wrong; open the URL that betweener serve printed (with ?token=), "
                         f"or send Authorization: Bearer <token> (the token is in {server_file('<port>')})")
        return None

    def token_given(self, scope, headers: Headers) -> bool:
        scheme, _, value = headers.get("authorization", "").partition(" ")
        candidates = [value.strip()] if scheme.lower() == "bearer" else []
        candidates += parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [])[:1]
        return any(secrets.compare_digest(c.encode(), self.token) for c in candidates)


# ---- the server file: where a local client finds the URL and the token ----------------

def runtime_dir() -> Path:
    return Path(os.environ.get(RUNTIME_ENV) or Path.home() / ".betweener")


def server_file(port: int | str) -> Path:
    return runtime_dir() / f"server-{port}.json"


def write_server_file(port: int, url: str, token: str) -> Path:
    """Write ``{"url", "token", "pid"}`` to :func:`server_file` (readable by this user only)."""
    folder = runtime_dir()
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    return atomic_write(server_file(port), json.dumps({"url": url, "token": token, "pid": os.getpid()}), mode=0o600)


def remove_server_file(port: int, token: str) -> None:
    """Remove the server file of ``port`` if it is still this server's (a newer one may have replaced it)."""
    path = server_file(port)
    try:
        if json.loads(path.read_text()).get("token") == token:
            path.unlink()
    except (OSError, ValueError, AttributeError):
        pass
