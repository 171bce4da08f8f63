"""The rig's local server: ``betweener serve`` (FastAPI + uvicorn). This module wires the routes.

- ``POST /api/inbetween``: a ``betweener.request/1`` in, a ``betweener.motion/1``
  out (the stateless form of ``betweener inbetween``).
- ``/api/sessions``: authoring sessions (sessions.py, one rig/session.py Rig each):
  the edits of ops.py (keyframes, constraints, areas of influence, editing mode on
  a take, the shot's length, undo/redo), one REST route per edit; the motion, neural
  motion curves, BVH takes in, BVH out.
- ``/api/sessions/{id}/live``: a WebSocket for live dragging (live.py), taking the
  same edits as the REST routes.
- ``/api/projects``: projects saved as ``<name>.json`` in one projects folder
  (projects.py). A client names a project, never a path.
- ``/``: the web editor, the Vite build in ``betweener/static`` (built from
  ``web/`` by the install script; the API works without it).

Every body is validated (schemas.py, on the types of rig/request.py; strict) and
refused with a 4xx naming the field; bodies, takes and sessions are limited
(docs/rig.md, "Security"). guard.py lets in only requests with this machine's name
as the Host, the server's own Origin and, for the API, the launch's token; the
server binds to 127.0.0.1 unless told otherwise. The OpenAPI schema is at
``/openapi.json`` and a self-contained page listing it at ``/docs`` (no CDN assets).
"""

from __future__ import annotations

import asyncio
import html
import inspect
import threading
from collections.abc import Iterable
from pathlib import Path

from fastapi import Body, FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import ValidationError

from betweener.formats.gltf import gltf_character_file
from betweener.formats.jsontext import parse_json
from betweener.rig.character import CharacterInbetweener, character_from_file, model_of
from betweener.rig.inference import Inbetweener
from betweener.rig.request import RequestError, error_lines
from betweener.rig.session import Rig
from betweener.server.guard import Guard, is_loopback, new_token, remove_server_file, write_server_file
from betweener.server.live import MAX_CURVES, MAX_WS_MESSAGE_BYTES, add_live_route
from betweener.server.ops import OPS, Op
from betweener.server.projects import ProjectFolder, check_name
from betweener.server.schemas import NewSession, SaveProject
from betweener.server.sessions import Sessions

MAX_BODY_BYTES = 2 * 1024 * 1024        # a request or project: a 120-frame project is ~200 kB
MAX_TAKE_BYTES = 32 * 1024 * 1024       # an uploaded BVH take (a 3-minute take is ~10 MB)
MAX_TAKES = 16                          # takes in one session
MAX_SESSION_TAKE_BYTES = 64 * 1024 * 1024  # the uploads of one session's takes together
MAX_INBETWEEN_AT_ONCE = 2              # stateless requests running the model together (more: 503)
SHUTDOWN_S = 1.0                        # a stopped server waits this long for requests still running
EDITOR = Path(__file__).resolve().parents[1] / "static"  # the web editor's build (web/, vite build)
SESSION = "/api/sessions/{sid}"


def create_app(inbetweener: Inbetweener, projects: str | Path, token: str | None = None,
               allow_hosts: Iterable[str] = ()) -> FastAPI:
    """The server's ASGI app, answering with ``inbetweener`` and keeping projects in ``projects``.
    The API needs ``token`` (a new random one when None: ``app.state.token``); requests must name
    this machine as their Host, or one of ``allow_hosts`` (guard.py)."""
    folder = ProjectFolder(projects)  # stale temporary files of interrupted saves are removed here
    sessions = Sessions(folder=folder)
    app = FastAPI(title="Betweener", version="1", docs_url=None, redoc_url=None,
                  description="The neural motion rig's local API (contracts.md for the formats).")
    app.state.token = new_token() if token is None else token
    _add_limits_and_errors(app)
    app.add_middleware(Guard, token=app.state.token, allow_hosts=allow_hosts)  # added last: runs first
    _add_stateless_routes(app, inbetweener)
    _add_session_routes(app, inbetweener, sessions, folder)
    for name, op in OPS.items():
        _add_edit_route(app, sessions, name, op)
    _add_project_routes(app, sessions, folder)
    add_live_route(app, sessions)
    _add_docs_and_editor(app)
    return app


def _add_limits_and_errors(app: FastAPI) -> None:
    @app.middleware("http")
    async def limit_body(request: Request, call_next):
        limit = MAX_TAKE_BYTES if request.url.path.endswith("/takes") else MAX_BODY_BYTES
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > limit):
            return JSONResponse({"detail": f"body: larger than the limit of {limit} bytes"}, status_code=413)
        if length is None and "transfer-encoding" in request.headers:  # a streamed body could be any size
            return JSONResponse({"detail": "body: a Content-Length header is required"}, status_code=411)
        return await call_next(request)

    @app.exception_handler(RequestValidationError)
    async def invalid_body(request: Request, e: RequestValidationError):
        # "field: reason" lines without echoing the input (which may hold NaN, or be huge)
        return JSONResponse({"detail": "; ".join(error_lines(e))}, status_code=422)

    @app.exception_handler(RequestError)
    async def request_error(request: Request, e: RequestError):
        return JSONResponse({"detail": str(e)}, status_code=422)


def _add_stateless_routes(app: FastAPI, inbetweener: Inbetweener) -> None:
    running = threading.BoundedSemaphore(MAX_INBETWEEN_AT_ONCE)  # a long request holds a thread and memory

    @app.get("/api/info")
    def info() -> dict:
        """The model's skeleton and config (as ``betweener info --json``)."""
        return inbetweener.info()

    @app.post("/api/inbetween")
    def inbetween(request: dict = Body(...)) -> dict:  # noqa: B008
        """A ``betweener.request/1`` -> a ``betweener.motion/1`` (validated whole before the model runs)."""
        if not running.acquire(blocking=False):
            raise HTTPException(status_code=503, headers={"Retry-After": "1"},
                                detail=f"inbetween: {MAX_INBETWEEN_AT_ONCE} requests are running; try again")
        try:
            return inbetweener(request)
        finally:
            running.release()


def _add_session_routes(app: FastAPI, inbetweener: Inbetweener, sessions: Sessions, folder: ProjectFolder) -> None:
    @app.post("/api/sessions", status_code=201)
    def new_session(body: NewSession) -> dict:
        """A new shot (on ``character``, else on the server's own skeleton), or a saved project."""
        if body.project:
            rig = Rig.load(inbetweener, folder.existing(body.project))
        elif body.character is not None:
            rig = Rig.new(character_from_file(model_of(inbetweener), body.character), body.frames)
        else:
            rig = Rig.new(inbetweener, body.frames)
        rig.exact = body.exact
        s = sessions.open(rig)  # may save a session's unsaved work to the projects folder to make room
        with s.lock:
            return s.state()

    @app.get(SESSION)
    def get_session(sid: str) -> dict:
        s = sessions.get(sid)
        with s.lock:
            return s.state()

    @app.delete(SESSION)
    def close_session(sid: str) -> dict:
        sessions.close(sid)
        return {"closed": sid}

    @app.get(SESSION + "/info")
    def session_info(sid: str) -> dict:
        """The skeleton this session animates (as /api/info: the server's, or its character's)."""
        s = sessions.get(sid)
        return s.rig.inbetweener.info()

    @app.get(SESSION + "/character")
    def session_character(sid: str) -> dict:
        """The character this session animates as sessions take it (request.CharacterFile, with its
        file's text), under ``character``; null on the model's own skeleton."""
        rig = sessions.get(sid).rig
        return {"character": rig.inbetweener.file_entry() if isinstance(rig.inbetweener, CharacterInbetweener) else None}

    @app.get(SESSION + "/motion")
    def motion(sid: str) -> dict:
        """The shot's ``betweener.motion/1`` (regenerating the windows that changed)."""
        s = sessions.get(sid)
        with s.lock:
            return s.rig.regenerate().to_json_dict()

    @app.get(SESSION + "/curves")
    def curves(sid: str, joints: str) -> dict:
        """Neural motion curves of comma-separated ``joints``: positions, orientations, Euler angles."""
        names = [j for j in joints.split(",") if j][:MAX_CURVES]
        s = sessions.get(sid)
        with s.lock:
            m = s.rig.regenerate()
            return s.rig.curves(names, m)

    _add_take_routes(app, sessions)

    @app.get(SESSION + "/export.bvh", response_class=PlainTextResponse)
    def export_bvh(sid: str) -> PlainTextResponse:
        s = sessions.get(sid)
        with s.lock:
            text = s.rig.bvh_text()
        return PlainTextResponse(text, headers={"Content-Disposition": 'attachment; filename="shot.bvh"'})


def _add_take_routes(app: FastAPI, sessions: Sessions) -> None:
    @app.post(SESSION + "/takes")
    async def import_take(sid: str, name: str, request: Request) -> dict:
        """Upload a BVH take (the body is the file's text) on the model's skeleton."""
        check_name(name)
        body = await request.body()
        if len(body) > MAX_TAKE_BYTES:
            raise HTTPException(status_code=413, detail=f"body: larger than the limit of {MAX_TAKE_BYTES} bytes")
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise HTTPException(status_code=422, detail="body: a BVH file must be UTF-8 (or ASCII) text") from None
        s = sessions.get(sid)

        def read():
            with s.lock:
                s.check_open()
                _check_take_room(s, name, len(body))  # before the file is read
                s.rig.import_take(text, name)
                s.take_bytes[name] = len(body)
                return s.state()

        return await asyncio.to_thread(read)

    @app.get(SESSION + "/takes/{name}/frames/{frame}")
    def take_frame(sid: str, name: str, frame: int) -> dict:
        """One frame of an imported take as a pose: ``{"rotations": {joint: [w,x,y,z]}, "root_position"}`` (read only)."""
        s = sessions.get(sid)
        with s.lock:
            if name not in s.rig.takes:
                raise HTTPException(status_code=404, detail=f"take: unknown take '{name}' "
                                                            f"(imported: {', '.join(s.rig.takes) or 'none'})")
            try:
                pose = s.rig.take_pose(name, frame)
            except RequestError as e:  # a frame outside the take
                raise HTTPException(status_code=422, detail=str(e).replace("take_frame:", "frame:", 1)) from None
            joints = s.rig.skeleton.joints
            return {"rotations": {j: list(q) for j, q in zip(joints, pose.rotations)},
                    "root_position": list(pose.root_position)}


def _check_take_room(s, name: str, size: int) -> None:
    """Refuse a take that would make the session hold more than MAX_TAKES takes or MAX_SESSION_TAKE_BYTES."""
    if name not in s.rig.takes and len(s.rig.takes) >= MAX_TAKES:
        raise HTTPException(status_code=422, detail=f"takes: at most {MAX_TAKES} in a session")
    total = size + sum(b for n, b in s.take_bytes.items() if n != name)
    if total > MAX_SESSION_TAKE_BYTES:
        raise HTTPException(status_code=413, detail=f"body: the session's takes would hold {total} bytes, more "
                                                    f"than the limit of {MAX_SESSION_TAKE_BYTES}")


def _add_edit_route(app: FastAPI, sessions: Sessions, name: str, op: Op) -> None:
    """The REST route of edit ``name``: its path fields from the path, the others from the body, validated
    together as the op's fields (as the WebSocket validates them) and applied through ops.apply."""

    def route(sid: str, body=None, **path) -> dict:
        values = {**path, **(body.model_dump(exclude_unset=True) if body is not None else {})}
        try:
            fields = op.fields.model_validate(values)
        except ValidationError as e:
            raise RequestError("; ".join(error_lines(e))) from None
        return sessions.get(sid).edit(name, fields)

    # FastAPI reads the parameters from the signature: sid, the path fields with their types, the body
    keyword = inspect.Parameter.KEYWORD_ONLY
    params = [inspect.Parameter("sid", keyword, annotation=str)]
    params += [inspect.Parameter(f, keyword, annotation=op.fields.model_fields[f].annotation) for f in op.path_fields]
    if op.body is not None:
        params.append(inspect.Parameter("body", keyword, annotation=op.body))
    route.__signature__ = inspect.Signature(params, return_annotation=dict)
    route.__name__ = name
    app.add_api_route(SESSION + op.path, route, methods=[op.method], name=name, description=op.doc)


def _add_project_routes(app: FastAPI, sessions: Sessions, folder: ProjectFolder) -> None:
    @app.get("/api/projects")
    def list_projects() -> dict:
        return {"projects": folder.names()}

    @app.post("/api/characters/gltf")
    async def character_from_gltf(name: str, request: Request) -> dict:
        """A glTF/GLB character (the body is the file) as POST /api/sessions takes it: ``character``
        (request.CharacterFile: its skin's skeleton as a BVH, formats/gltf.py; ``gltf``, the SHA-256
        by which the projects folder now keeps the file) and ``nodes``, the file's node of each of
        its joints, in order (what the editor drives the file's mesh by)."""
        check_name(name)
        body = await request.body()
        if len(body) > MAX_TAKE_BYTES:
            raise HTTPException(status_code=413, detail=f"body: larger than the limit of {MAX_TAKE_BYTES} bytes")

        def read() -> dict:
            try:
                character, nodes = gltf_character_file(body, name)
            except ValueError as e:
                raise RequestError(f"character: {e}") from None
            return {"character": {**character, "gltf": folder.keep_character(body)}, "nodes": nodes}

        return await asyncio.to_thread(read)

    @app.get("/api/characters/gltf/{digest}")
    def character_gltf(digest: str) -> Response:
        """A glTF character's file as POST /api/characters/gltf kept it (``character.gltf``): what
        the editor draws a project's character with when it reopens."""
        return Response(folder.character(digest), media_type="model/gltf-binary")

    @app.get("/api/characters/gltf/{digest}/nodes")
    def character_gltf_nodes(digest: str) -> dict:
        """``nodes`` of a kept glTF character's file, as POST /api/characters/gltf answered them:
        so that a reopened project's mesh is driven without sending the file back."""
        data = folder.character(digest)
        try:
            return {"nodes": gltf_character_file(data, "character")[1]}
        except ValueError as e:
            raise RequestError(f"character: {e}") from None

    @app.get("/api/projects/{name}")
    def get_project(name: str) -> dict:
        try:
            return parse_json(folder.existing(name).read_bytes(), f"project '{name}'")
        except ValueError as e:
            raise RequestError(str(e)) from None

    @app.put("/api/projects/{name}")
    def save_project(name: str, body: SaveProject) -> dict:
        """Save a session's shot as project ``name`` (atomically: the old file survives a crash)."""
        path = folder.path(name)
        s = sessions.get(body.session)
        with s.lock:
            s.check_open()
            s.rig.save(path)  # formats/files.py: fsynced, then renamed over the old file
            s.mark_saved()
        return {"saved": name}


def _add_docs_and_editor(app: FastAPI) -> None:
    @app.get("/docs", response_class=HTMLResponse, include_in_schema=False)
    def docs() -> str:
        return _docs_page(app.openapi())

    if (EDITOR / "index.html").exists():
        # mounted last so that /api and /docs win; StaticFiles refuses paths outside the folder
        app.mount("/", StaticFiles(directory=EDITOR, html=True), name="editor")
    else:
        @app.get("/", response_class=HTMLResponse, include_in_schema=False)
        def no_editor() -> str:
            return ("<!doctype html><meta charset=utf-8><title>Betweener</title><p>The editor is not built: "
                    "run <code>make run</code> (or <code>npm ci &amp;&amp; npm run build</code> in "
                    "<code>web/</code>). The API is at <a href=/docs>/docs</a>.")


def _docs_page(schema: dict) -> str:
    """A self-contained HTML page of the API's endpoints (the full schema is /openapi.json)."""
    rows = []
    for route, methods in schema.get("paths", {}).items():
        for method, op in methods.items():
            rows.append(f"<tr><td><code>{method.upper()}</code></td><td><code>{html.escape(route)}</code></td>"
                        f"<td>{html.escape(op.get('summary', ''))}</td>"
                        f"<td>{html.escape((op.get('description') or '').split(chr(10))[0])}</td></tr>")
    return ("<!doctype html><meta charset=utf-8><title>Betweener API</title>"
            "<style>body{font:14px sans-serif;margin:2em}td{padding:2px 8px;border-bottom:1px solid #ddd}</style>"
            f"<h1>Betweener API</h1><p>{html.escape(schema['info'].get('description', ''))} "
            "The machine-readable schema: <a href=/openapi.json>/openapi.json</a>. Live editing: WebSocket "
            "<code>/api/sessions/{id}/live</code>, messages <code>{\"edit\": {\"seq\": n, \"op\": ...}, "
            "\"curves\": [joints]}</code>.</p><table>" + "".join(rows) + "</table>")


def server_url(host: str, port: int) -> str:
    """The address a browser on this machine uses for a server bound to ``host``."""
    name = "127.0.0.1" if host in ("", "0.0.0.0") else "::1" if host == "::" else host
    return f"http://{'[' + name + ']' if ':' in name else name}:{port}/"


def serve(inbetweener: Inbetweener, projects: str | Path, host: str = "127.0.0.1", port: int = 8000,
          on_ready=None, allow_hosts: Iterable[str] = ()) -> None:
    """Run the server until interrupted (SIGINT, SIGTERM); ``on_ready(url)`` is called once it accepts
    connections, with the URL that opens the editor (``?token=``). The token is also written to
    guard.server_file(port) for local clients (the Blender add-on), and removed on the way out."""
    import uvicorn

    token = new_token()
    hosts = [*allow_hosts, *([host] if host not in ("", "0.0.0.0", "::") and not is_loopback(host) else [])]
    config = uvicorn.Config(create_app(inbetweener, projects, token=token, allow_hosts=hosts), host=host, port=port,
                            ws_max_size=MAX_WS_MESSAGE_BYTES, log_level="warning",
                            timeout_graceful_shutdown=SHUTDOWN_S)
    url = server_url(host, port)

    class Server(uvicorn.Server):
        async def shutdown(self, sockets=None):
            remove_server_file(port, token)
            await super().shutdown(sockets)

    server = Server(config)

    def wait_until_started():
        while not server.started and not server.should_exit:
            threading.Event().wait(0.05)
        if server.started:
            write_server_file(port, url, token)
            if on_ready is not None:
                on_ready(f"{url}?token={token}")

    threading.Thread(target=wait_until_started, daemon=True).start()
    try:
        server.run()
    finally:
        remove_server_file(port, token)
