"""Live editing: the WebSocket ``/api/sessions/{id}/live``.

Each message is one edit ``{"edit": {"seq": n, "op": name, ...fields}, "curves": [joints]}``
with ``op`` any operation of ops.OPS (the same table as the REST routes) or
``regenerate``. Edits are applied in order, but when several arrive while the model
runs only the newest is answered with a motion: stale regenerations are dropped, so
a fast drag never queues work. An invalid edit is answered ``{"seq", "error"}`` and
changes nothing; the connection stays open.
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import Annotated, Literal, Union

import numpy as np
import orjson
from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from pydantic import BaseModel, Field, ValidationError, create_model

from betweener.rig.request import RequestError, error_lines
from betweener.server import ops
from betweener.server.schemas import NoFields
from betweener.server.sessions import Session, Sessions

MAX_WS_MESSAGE_BYTES = 256 * 1024
MAX_CURVES = 8


def _live_edit(name: str, fields: type[BaseModel]) -> type[BaseModel]:
    """The WebSocket form of an edit: its fields, a sequence number and its op's name."""
    return create_model(f"Live_{name}", __base__=fields, seq=(int, ...), op=(Literal[name], ...))


LIVE_EDITS = {name: _live_edit(name, op.fields) for name, op in ops.OPS.items()}
LIVE_EDITS["regenerate"] = _live_edit("regenerate", NoFields)  # no change: answer the current motion


class LiveMessage(BaseModel):
    edit: Annotated[Union[tuple(LIVE_EDITS.values())], Field(discriminator="op")]  # noqa: UP007
    curves: list[str] = Field(default_factory=list, max_length=MAX_CURVES)  # joints whose curves to send back


def add_live_route(app: FastAPI, sessions: Sessions) -> None:
    @app.websocket("/api/sessions/{sid}/live")
    async def live(ws: WebSocket, sid: str):
        await ws.accept()
        s = sessions.find(sid)
        if s is None:
            await ws.close(code=4404, reason=f"no session '{sid}'")
            return
        s.connections += 1
        try:
            await _serve(ws, s)
        finally:
            s.connections -= 1
            s.used = time.monotonic()


async def _serve(ws: WebSocket, s: Session) -> None:
    """Answer batches of messages: everything that arrived while the last batch ran is one batch."""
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
            while not inbox.empty():
                batch.append(inbox.get_nowait())
            if None in batch:
                batch, closed = batch[:batch.index(None)], True
            if batch:
                for reply in await asyncio.to_thread(apply_batch, s, batch):
                    await ws.send_text(reply)
    except WebSocketDisconnect:
        pass
    finally:
        reader.cancel()


def apply_batch(s: Session, batch: list[str]) -> list[str]:
    """Apply a batch of live edits in order; answer errors each, and the newest edit with the motion
    (JSON text, serialized here, off the event loop, by orjson straight from the arrays)."""
    replies, last, curves = [], None, []
    with s.lock:
        for text in batch:
            msg, error = _parse(text)
            if error is not None:
                replies.append(error)
                continue
            edit = msg.edit
            try:
                if edit.op != "regenerate":
                    ops.apply(s.rig, edit.op, edit)
            except RequestError as e:
                replies.append({"seq": edit.seq, "error": str(e)})
                continue
            last, curves = edit.seq, msg.curves
        if last is not None:
            try:
                replies.append(_motion_reply(s, last, curves, dropped=len(batch) - 1))
            except RequestError as e:
                replies.append({"seq": last, "error": str(e)})
    return [orjson.dumps(r, option=orjson.OPT_SERIALIZE_NUMPY).decode() for r in replies]


def _parse(text: str) -> tuple[LiveMessage | None, dict | None]:
    """A message, or the error reply to it."""
    if len(text) > MAX_WS_MESSAGE_BYTES:
        return None, {"seq": None, "error": f"message: larger than {MAX_WS_MESSAGE_BYTES} bytes"}
    try:
        return LiveMessage.model_validate_json(text), None
    except ValidationError as e:
        return None, {"seq": _seq_of(text), "error": "; ".join(error_lines(e))}


def _motion_reply(s: Session, seq: int, curves: list[str], dropped: int) -> dict:
    rig = s.rig
    motion = rig.regenerate()
    transforms = motion.global_transforms()
    # float32 on the live channel: half the text to write and to parse, and still
    # 0.1 um on positions and 1e-7 on quaternions (the REST motion keeps float64)
    body = {k: v.astype(np.float32) if isinstance(v, np.ndarray) else v
            for k, v in motion.to_json_dict(lists=False, transforms=transforms).items()}
    reply = {"seq": seq, "motion": body, "dropped": dropped, "can_undo": rig.can_undo, "can_redo": rig.can_redo}
    if curves:
        reply["curves"] = {j: rig.curve(j, motion, transforms=transforms) for j in curves}
    return reply


def _seq_of(text: str):
    """The sequence number of a message that failed validation, if it has a readable one."""
    try:
        seq = json.loads(text).get("edit", {}).get("seq")
    except (ValueError, AttributeError):
        return None
    return seq if isinstance(seq, int) else None
