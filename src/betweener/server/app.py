"""The rig's local server: ``betweener serve`` (FastAPI + uvicorn).

- ``POST /api/inbetween``: a ``betweener.request/1`` in, a ``betweener.motion/1``
  out (the stateless form of ``betweener inbetween``).
- ``/api/sessions``: authoring sessions (rig.py) over REST: keyframes,
  constraints, undo/redo, the motion, neural motion curves, BVH takes in,
  editing mode on a take (``/editing``, with the editing model), BVH out.
- ``/``: the web editor, the Vite build in ``betweener/static`` (built from
  ``web/`` by the install script; the API works without it).
- ``/api/projects``: projects saved as ``<name>.json`` in one projects folder.
  A client names a project, never a path; names are checked and the file is
  resolved inside that folder.
- ``/api/sessions/{id}/live``: a WebSocket for live dragging. Each message
  is an edit with a sequence number. Edits are applied in order, but when
  several arrive while the model runs only the newest is answered with a
  motion: stale regenerations are dropped, so a fast drag never queues work.

Every body is validated (pydantic, strict) and refused with a 4xx naming the
field; bodies are size-limited; the server binds to 127.0.0.1 unless told
otherwise. The OpenAPI schema is at ``/openapi.json`` and a self-contained
page listing it at ``/docs`` (no CDN assets).
"""

from __future__ import annotations

import asyncio
import html
import json
import re
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import orjson
from fastapi import Body, FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from betweener.formats.bvh import format_bvh
from betweener.rig.inference import Inbetweener
from betweener.rig.request import Quat, RequestError, Vec3
from betweener.rig.session import MAX_SHOT_FRAMES, Rig

MAX_BODY_BYTES = 2 * 1024 * 1024        # a request or project: a 120-frame project is ~200 kB
MAX_TAKE_BYTES = 32 * 1024 * 1024       # an uploaded BVH take (a 3-minute take is ~10 MB)
MAX_WS_MESSAGE_BYTES = 256 * 1024
MAX_SESSIONS = 64
PROJECT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
EDITOR = Path(__file__).parent / "static"  # the web editor's build (web/, vite build)


# ---- bodies ------------------------------------------------------------------

class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class NewSession(_Strict):
    frames: int = Field(30, ge=2, le=MAX_SHOT_FRAMES)
    project: str | None = None  # open a saved project instead of a new shot
    exact: bool = True          # meet constraints exactly (the post-pass), or show the network's own answer


class KeyframeBody(_Strict):
    root_position: Vec3
    rotations: dict[str, Quat]
    drag: str | None = Field(None, max_length=64)


class ConstraintBody(_Strict):
    """Exactly one of position (global, m), rotation (global, w x y z) or contact."""

    frame: int
    joint: str = Field(max_length=64)
    position: Vec3 | None = None
    rotation: Quat | None = None
    contact: bool | None = None
    drag: str | None = Field(None, max_length=64)

    def kind_value(self):
        given = [(k, getattr(self, k)) for k in ("position", "rotation", "contact") if getattr(self, k) is not None]
        if len(given) != 1:
            raise RequestError("constraint: give exactly one of position, rotation, contact")
        return given[0]


class RadiusBody(_Strict):
    """An area of influence in frames, or null for none."""

    radius: int | None = Field(ge=0, le=MAX_SHOT_FRAMES)


class FramesBody(_Strict):
    frames: int = Field(ge=2, le=MAX_SHOT_FRAMES)


class TakeKeyframeBody(_Strict):
    take: str = Field(max_length=64)
    take_frame: int


class EditTakeBody(_Strict):
    take: str = Field(max_length=64)


class SaveBody(_Strict):
    session: str


# WebSocket edits: {"seq": n, "op": ..., ...the op's fields}
class SetConstraintOp(ConstraintBody):
    seq: int
    op: Literal["set_constraint"]


class _ConstraintOp(_Strict):
    """An edit of the constraint of one kind on (frame, joint)."""

    seq: int
    frame: int
    joint: str = Field(max_length=64)
    kind: Literal["position", "rotation", "contact"]


class RemoveConstraintOp(_ConstraintOp):
    op: Literal["remove_constraint"]


class SetRadiusOp(_ConstraintOp, RadiusBody):
    op: Literal["set_radius"]


class SetKeyframeOp(KeyframeBody):
    seq: int
    op: Literal["set_keyframe"]
    frame: int


class PlainOp(_Strict):
    seq: int
    op: Literal["undo", "redo", "regenerate"]


class LiveMessage(BaseModel):
    edit: Annotated[SetConstraintOp | RemoveConstraintOp | SetRadiusOp | SetKeyframeOp | PlainOp,
                    Field(discriminator="op")]
    curves: list[str] = Field(default_factory=list, max_length=8)  # joints whose curves to send back


# ---- sessions ----------------------------------------------------------------

@dataclass
class Session:
    rig: Rig
    lock: threading.Lock = field(default_factory=threading.Lock)  # one rig, touched by one thread at a time
    used: float = field(default_factory=time.monotonic)          # last request, for evicting abandoned ones
    connections: int = 0                                          # open live WebSockets (an open editor)


def _error(e: Exception) -> HTTPException:
    return HTTPException(status_code=422, detail=str(e))


def _validation_message(e: ValidationError | RequestValidationError) -> str:
    return "; ".join(f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in e.errors()[:10])


def create_app(model: Inbetweener, projects: str | Path) -> FastAPI:
    """The server's ASGI app, answering with ``model`` and keeping projects in ``projects``."""
    projects = Path(projects).resolve()
    projects.mkdir(parents=True, exist_ok=True)
    sessions: dict[str, Session] = {}
    app = FastAPI(title="Betweener", version="1", docs_url=None, redoc_url=None,
                  description="The neural motion rig's local API (contracts.md for the formats).")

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
        return JSONResponse({"detail": _validation_message(e)}, status_code=422)

    @app.exception_handler(RequestError)
    async def request_error(request: Request, e: RequestError):
        return JSONResponse({"detail": str(e)}, status_code=422)

    def session(sid: str) -> Session:
        if sid not in sessions:
            raise HTTPException(status_code=404, detail=f"session: no session '{sid}'")
        sessions[sid].used = time.monotonic()
        return sessions[sid]

    def make_room() -> None:
        """At the limit, close the longest-unused session that no editor is connected to (a page
        reloaded or closed leaves its session behind); refuse when every one is live."""
        if len(sessions) < MAX_SESSIONS:
            return
        idle = [sid for sid, s in sessions.items() if s.connections == 0]
        if not idle:
            raise HTTPException(status_code=429, detail=f"sessions: at most {MAX_SESSIONS} open; close one first")
        del sessions[min(idle, key=lambda sid: sessions[sid].used)]

    def project_path(name: str) -> Path:
        if not PROJECT_NAME.fullmatch(name):
            raise HTTPException(status_code=400, detail="name: a project name is 1-64 letters, digits, '_' or '-' "
                                                        "(it names a file in the projects folder, not a path)")
        path = (projects / f"{name}.json").resolve()
        if path.parent != projects:  # belt and braces: the pattern already rules out separators
            raise HTTPException(status_code=400, detail="name: outside the projects folder")
        return path

    def state(s: Session, sid: str) -> dict:
        rig = s.rig
        # the take being edited is named, not sent: the client has the motion and the take's length
        return {"id": sid, "project": rig.to_project(base=False), "can_undo": bool(rig.history.undos),
                "can_redo": bool(rig.history.redos), "takes": {n: m.num_frames for n, m in rig.takes.items()},
                "exact": rig.exact, "editing": rig.editing,
                "can_edit": model.editor is not None or model.editing}

    def edit(sid: str, change) -> dict:
        s = session(sid)
        with s.lock:
            change(s.rig)
            return state(s, sid)

    # ---- stateless -------------------------------------------------------------

    @app.get("/api/info")
    def info() -> dict:
        """The model's skeleton and config (as ``betweener info --json``)."""
        return model.info()

    @app.post("/api/inbetween")
    def inbetween(request: dict = Body(...)) -> dict:
        """A ``betweener.request/1`` -> a ``betweener.motion/1``."""
        return model(request)

    # ---- sessions ----------------------------------------------------------------

    @app.post("/api/sessions", status_code=201)
    def new_session(body: NewSession) -> dict:
        make_room()
        rig = Rig.load(model, _existing(project_path(body.project))) if body.project else Rig.new(model, body.frames)
        rig.exact = body.exact
        sid = secrets.token_urlsafe(9)
        sessions[sid] = Session(rig)
        return state(sessions[sid], sid)

    @app.get("/api/sessions/{sid}")
    def get_session(sid: str) -> dict:
        s = session(sid)
        with s.lock:
            return state(s, sid)

    @app.delete("/api/sessions/{sid}")
    def close_session(sid: str) -> dict:
        session(sid)
        del sessions[sid]
        return {"closed": sid}

    @app.put("/api/sessions/{sid}/keyframes/{frame}")
    def set_keyframe(sid: str, frame: int, body: KeyframeBody) -> dict:
        pose = {"root_position": body.root_position, "rotations": body.rotations}
        return edit(sid, lambda rig: rig.set_keyframe(frame, pose, drag=body.drag))

    @app.delete("/api/sessions/{sid}/keyframes/{frame}")
    def remove_keyframe(sid: str, frame: int) -> dict:
        return edit(sid, lambda rig: rig.remove_keyframe(frame))

    @app.post("/api/sessions/{sid}/keyframes/{frame}/from-take")
    def keyframe_from_take(sid: str, frame: int, body: TakeKeyframeBody) -> dict:
        return edit(sid, lambda rig: rig.keyframe_from_take(body.take, body.take_frame, frame))

    @app.put("/api/sessions/{sid}/constraints")
    def set_constraint(sid: str, body: ConstraintBody) -> dict:
        kind, value = body.kind_value()
        return edit(sid, lambda rig: rig.set_constraint(body.frame, body.joint, kind, value, drag=body.drag))

    @app.delete("/api/sessions/{sid}/constraints/{kind}/{frame}/{joint}")
    def remove_constraint(sid: str, kind: Literal["position", "rotation", "contact"], frame: int, joint: str) -> dict:
        return edit(sid, lambda rig: rig.remove_constraint(frame, joint, kind))

    @app.put("/api/sessions/{sid}/constraints/{kind}/{frame}/{joint}/radius")
    def set_radius(sid: str, kind: Literal["position", "rotation", "contact"], frame: int, joint: str,
                   body: RadiusBody) -> dict:
        return edit(sid, lambda rig: rig.set_radius(frame, joint, kind, body.radius))

    @app.post("/api/sessions/{sid}/editing")
    def edit_take(sid: str, body: EditTakeBody) -> dict:
        """Editing mode: the shot becomes an imported take, kept by the editing model."""
        return edit(sid, lambda rig: rig.edit_take(body.take))

    @app.delete("/api/sessions/{sid}/editing")
    def stop_editing(sid: str) -> dict:
        return edit(sid, lambda rig: rig.stop_editing())

    @app.put("/api/sessions/{sid}/frames")
    def set_frames(sid: str, body: FramesBody) -> dict:
        return edit(sid, lambda rig: rig.set_frames(body.frames))

    @app.post("/api/sessions/{sid}/undo")
    def undo(sid: str) -> dict:
        return edit(sid, lambda rig: rig.undo())

    @app.post("/api/sessions/{sid}/redo")
    def redo(sid: str) -> dict:
        return edit(sid, lambda rig: rig.redo())

    @app.get("/api/sessions/{sid}/motion")
    def motion(sid: str) -> dict:
        """The shot's ``betweener.motion/1`` (regenerating the windows that changed)."""
        s = session(sid)
        with s.lock:
            return s.rig.regenerate().to_json_dict()

    @app.get("/api/sessions/{sid}/curves")
    def curves(sid: str, joints: str) -> dict:
        """Neural motion curves of comma-separated ``joints``: positions, orientations, Euler angles."""
        names = [j for j in joints.split(",") if j][:8]
        s = session(sid)
        with s.lock:
            m = s.rig.regenerate()
            return {name: s.rig.curve(name, m) for name in names}

    @app.post("/api/sessions/{sid}/takes")
    async def import_take(sid: str, name: str, request: Request) -> dict:
        """Upload a BVH take (the body is the file's text) on the model's skeleton."""
        if not PROJECT_NAME.fullmatch(name):
            raise HTTPException(status_code=400, detail="name: 1-64 letters, digits, '_' or '-'")
        body = await request.body()
        if len(body) > MAX_TAKE_BYTES:
            raise HTTPException(status_code=413, detail=f"body: larger than the limit of {MAX_TAKE_BYTES} bytes")
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise HTTPException(status_code=422, detail="body: a BVH file must be UTF-8 (or ASCII) text") from None
        s = session(sid)

        def read():
            with s.lock:
                s.rig.import_take(text, name)
                return state(s, sid)

        return await asyncio.to_thread(read)

    @app.get("/api/sessions/{sid}/export.bvh", response_class=PlainTextResponse)
    def export_bvh(sid: str) -> PlainTextResponse:
        s = session(sid)
        with s.lock:
            text = format_bvh(s.rig.regenerate().to_bvh())
        return PlainTextResponse(text, headers={"Content-Disposition": 'attachment; filename="shot.bvh"'})

    # ---- projects ------------------------------------------------------------------

    @app.get("/api/projects")
    def list_projects() -> dict:
        return {"projects": sorted(p.stem for p in projects.glob("*.json") if PROJECT_NAME.fullmatch(p.stem))}

    @app.get("/api/projects/{name}")
    def get_project(name: str) -> dict:
        return json.loads(_existing(project_path(name)).read_text())

    @app.put("/api/projects/{name}")
    def save_project(name: str, body: SaveBody) -> dict:
        """Save a session's shot as project ``name`` (atomically: the old file survives a crash)."""
        path = project_path(name)
        s = session(body.session)
        with s.lock:
            s.rig.save(path)
        return {"saved": name}

    # ---- live editing ----------------------------------------------------------------

    @app.websocket("/api/sessions/{sid}/live")
    async def live(ws: WebSocket, sid: str):
        await ws.accept()
        if sid not in sessions:
            await ws.close(code=4404, reason=f"no session '{sid}'")
            return
        s = sessions[sid]
        s.connections += 1
        inbox: asyncio.Queue = asyncio.Queue()

        async def receive():
            try:
                while True:
                    await inbox.put(await ws.receive_text())
            except WebSocketDisconnect:
                await inbox.put(None)

        reader = asyncio.create_task(receive())
        try:
            closed = False
            while not closed:
                batch = [await inbox.get()]
                while not inbox.empty():  # everything that arrived while the model ran
                    batch.append(inbox.get_nowait())
                if None in batch:
                    batch, closed = batch[:batch.index(None)], True
                if batch:
                    for reply in await asyncio.to_thread(_apply_live, s, batch):
                        await ws.send_text(reply)
        except WebSocketDisconnect:
            pass
        finally:
            reader.cancel()
            s.connections -= 1
            s.used = time.monotonic()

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

    return app


def _apply_live(s: Session, batch: list[str]) -> list[str]:
    """Apply a batch of live edits in order; answer errors each, and the newest edit with the motion
    (JSON text, serialized here, off the event loop, by orjson straight from the arrays)."""
    replies, last, curves = [], None, []
    with s.lock:
        rig = s.rig
        for text in batch:
            if len(text) > MAX_WS_MESSAGE_BYTES:
                replies.append({"seq": None, "error": f"message: larger than {MAX_WS_MESSAGE_BYTES} bytes"})
                continue
            try:
                msg = LiveMessage.model_validate_json(text)
            except ValidationError as e:
                replies.append({"seq": _seq_of(text), "error": _validation_message(e)})
                continue
            op = msg.edit
            try:
                if op.op == "set_constraint":
                    kind, value = op.kind_value()
                    rig.set_constraint(op.frame, op.joint, kind, value, drag=op.drag)
                elif op.op == "remove_constraint":
                    rig.remove_constraint(op.frame, op.joint, op.kind)
                elif op.op == "set_radius":
                    rig.set_radius(op.frame, op.joint, op.kind, op.radius)
                elif op.op == "set_keyframe":
                    rig.set_keyframe(op.frame, {"root_position": op.root_position, "rotations": op.rotations},
                                     drag=op.drag)
                elif op.op == "undo":
                    rig.undo()
                elif op.op == "redo":
                    rig.redo()
            except RequestError as e:
                replies.append({"seq": op.seq, "error": str(e)})
                continue
            last, curves = op.seq, msg.curves
        if last is not None:
            try:
                motion = rig.regenerate()
                transforms = motion.global_transforms()
                # float32 on the live channel: half the text to write and to parse, and still
                # 0.1 um on positions and 1e-7 on quaternions (the REST motion keeps float64)
                body = {k: v.astype(np.float32) if isinstance(v, np.ndarray) else v
                        for k, v in motion.to_json_dict(lists=False, transforms=transforms).items()}
                reply = {"seq": last, "motion": body, "dropped": len(batch) - 1,
                         "can_undo": bool(rig.history.undos), "can_redo": bool(rig.history.redos)}
                if curves:
                    reply["curves"] = {j: rig.curve(j, motion, transforms=transforms) for j in curves}
                replies.append(reply)
            except RequestError as e:
                replies.append({"seq": last, "error": str(e)})
    return [orjson.dumps(r, option=orjson.OPT_SERIALIZE_NUMPY).decode() for r in replies]


def _seq_of(text: str):
    """The sequence number of a message that failed validation, if it has a readable one."""
    try:
        seq = json.loads(text).get("edit", {}).get("seq")
    except (ValueError, AttributeError):
        return None
    return seq if isinstance(seq, int) else None


def _existing(path: Path) -> Path:
    if not path.exists():
        raise HTTPException(status_code=404, detail=f"project: no project '{path.stem}'")
    return path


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


def serve(model: Inbetweener, projects: str | Path, host: str = "127.0.0.1", port: int = 8000,
          on_ready=None) -> None:
    """Run the server until interrupted; ``on_ready(url)`` is called once it accepts connections."""
    import uvicorn

    config = uvicorn.Config(create_app(model, projects), host=host, port=port, ws_max_size=MAX_WS_MESSAGE_BYTES,
                            log_level="warning")
    server = uvicorn.Server(config)
    if on_ready is not None:
        def wait_until_started():
            while not server.started and not server.should_exit:
                threading.Event().wait(0.05)
            if server.started:
                on_ready(f"http://{'127.0.0.1' if host in ('0.0.0.0', '::') else host}:{port}/")

        threading.Thread(target=wait_until_started, daemon=True).start()
    server.run()
