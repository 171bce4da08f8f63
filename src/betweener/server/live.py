"""Live editing: the WebSocket ``/api/sessions/{id}/live``.

Each message is one edit ``{"edit": {"seq": n, "op": name, ...fields}, "curves": [joints]}``
with ``op`` any operation of ops.OPS (the same table as the REST routes) or
``regenerate``. Edits are applied in order, but when several arrive while the model
runs only the newest is answered with a motion: stale regenerations are dropped, so
a fast drag never queues work. An invalid edit is answered ``{"seq", "error"}`` and
changes nothing; the connection stays open.

Limits: a message is JSON text (a binary one closes the connection with 1003) of at
most MAX_WS_MESSAGE_BYTES, nested at most 32 deep, without NaN or Infinity, with a
``seq`` from 0 to 2^53 - 1 (all refused before any edit is applied). At most
MAX_INBOX messages wait while the model runs; a drag message (one with ``drag``)
that follows one of the same drag on the same constraint or keyframe replaces it
there (latest wins), so a fast drag never fills it.
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Annotated, Literal, Union

import numpy as np
import orjson
from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from pydantic import BaseModel, Field, ValidationError, create_model

from betweener.formats.jsontext import parse_json
from betweener.rig.request import RequestError, error_lines
from betweener.server import ops
from betweener.server.schemas import NoFields
from betweener.server.sessions import Session, Sessions

MAX_WS_MESSAGE_BYTES = 256 * 1024
MAX_CURVES = 8
MAX_INBOX = 64             # messages waiting while the model runs
MAX_SEQ = 2 ** 53 - 1      # the largest integer a JavaScript number holds exactly
CLOSE_UNSUPPORTED = 1003   # a binary message
CLOSE_TRY_LATER = 1013     # too many connections
CLOSE_NO_SESSION = 4404

Seq = Annotated[int, Field(ge=0, le=MAX_SEQ)]


def _live_edit(name: str, fields: type[BaseModel]) -> type[BaseModel]:
    """The WebSocket form of an edit: its fields, a sequence number and its op's name."""
    return create_model(f"Live_{name}", __base__=fields, seq=(Seq, ...), op=(Literal[name], ...))


LIVE_EDITS = {name: _live_edit(name, op.fields) for name, op in ops.OPS.items()}
LIVE_EDITS["regenerate"] = _live_edit("regenerate", NoFields)  # no change: answer the current motion


class LiveMessage(BaseModel):
    edit: Annotated[Union[tuple(LIVE_EDITS.values())], Field(discriminator="op")]  # noqa: UP007
    curves: list[str] = Field(default_factory=list, max_length=MAX_CURVES)  # joints whose curves to send back


Item = Union[LiveMessage, dict]  # noqa: UP007  (a message, or the error reply to one)


def add_live_route(app: FastAPI, sessions: Sessions) -> None:
    @app.websocket("/api/sessions/{sid}/live")
    async def live(ws: WebSocket, sid: str):
        await ws.accept()
        s = sessions.find(sid)
        if s is None:
            await ws.close(code=CLOSE_NO_SESSION, reason=f"no session '{sid}'")
            return
        refused = sessions.connect(s)
        if refused is not None:
            await ws.close(code=CLOSE_TRY_LATER, reason=refused)
            return
        try:
            await _serve(ws, s)
        finally:
            sessions.disconnect(s)


def _drag_key(item: Item) -> tuple | None:
    """What a drag message changes (its op, drag id and slot); None for any other message."""
    if not isinstance(item, LiveMessage) or getattr(item.edit, "drag", None) is None:
        return None
    e = item.edit
    if e.op == "set_constraint":
        return e.op, e.drag, e.frame, e.joint, e.kind_value()[0]
    return (e.op, e.drag, e.frame) if e.op == "set_keyframe" else None


class Inbox:
    """The messages waiting to be applied: at most ``size``, a drag message replacing the one before
    it when both move the same thing; ``close`` ends it (with a close code to send, or None)."""

    def __init__(self, size: int = MAX_INBOX):
        self.size, self.items, self.replaced = size, deque(), 0
        self.closed, self.close_code, self.close_reason = False, None, ""
        self._changed = asyncio.Condition()

    async def put(self, item: Item) -> None:
        async with self._changed:
            key = _drag_key(item)
            if key is not None and self.items and _drag_key(self.items[-1]) == key:
                self.items[-1] = item  # superseded: the older position is never applied
                self.replaced += 1
            else:
                await self._changed.wait_for(lambda: len(self.items) < self.size)
                self.items.append(item)
            self._changed.notify_all()

    async def close(self, code: int | None = None, reason: str = "") -> None:
        async with self._changed:
            self.closed, self.close_code, self.close_reason = True, code, reason
            self._changed.notify_all()

    async def take(self) -> tuple[list[Item], int]:
        """Everything waiting (once there is something, or the inbox is closed) and how many
        messages were replaced meanwhile."""
        async with self._changed:
            await self._changed.wait_for(lambda: self.items or self.closed)
            batch, replaced = list(self.items), self.replaced
            self.items.clear()
            self.replaced = 0
            self._changed.notify_all()
            return batch, replaced


async def _receive(ws: WebSocket, inbox: Inbox) -> None:
    """Read messages into the inbox until the client goes (or sends a binary message)."""
    try:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                break
            text = message.get("text")
            if text is None:
                await inbox.close(CLOSE_UNSUPPORTED, "live: binary messages are not accepted (send JSON text)")
                return
            await inbox.put(parse_message(text))
    except (WebSocketDisconnect, RuntimeError):
        pass
    await inbox.close()


async def _serve(ws: WebSocket, s: Session) -> None:
    """Answer batches of messages: everything that arrived while the last batch ran is one batch."""
    inbox = Inbox()
    reader = asyncio.create_task(_receive(ws, inbox))
    try:
        while True:
            batch, replaced = await inbox.take()
            if batch:
                replies = await asyncio.to_thread(apply_batch, s, batch, replaced)
                if not (inbox.closed and inbox.close_code is None):  # not when the client has gone
                    for reply in replies:
                        await ws.send_text(reply)
            if inbox.closed and not inbox.items:
                break
        if inbox.close_code is not None:
            await ws.close(code=inbox.close_code, reason=inbox.close_reason)
    except (WebSocketDisconnect, RuntimeError):
        pass  # the client went while a reply was on its way
    finally:
        reader.cancel()


def apply_batch(s: Session, batch: list[Item], replaced: int = 0) -> list[str]:
    """Apply a batch of live edits (messages parsed by :func:`parse_message`) in order; answer errors
    each, and the newest edit with the motion (JSON text, serialized here, off the event loop, by
    orjson straight from the arrays)."""
    replies, last, curves = [], None, []
    with s.lock:
        for msg in batch:
            if not isinstance(msg, LiveMessage):
                replies.append(msg)
                continue
            edit = msg.edit
            try:
                if s.closed:
                    raise RequestError(f"session: '{s.id}' was closed")
                if edit.op != "regenerate":
                    ops.apply(s.rig, edit.op, edit)
            except RequestError as e:
                replies.append({"seq": edit.seq, "error": str(e)})
                continue
            last, curves = edit.seq, msg.curves
        if last is not None:
            try:
                replies.append(_motion_reply(s, last, curves, dropped=len(batch) - 1 + replaced))
            except RequestError as e:
                replies.append({"seq": last, "error": str(e)})
    return [orjson.dumps(r, option=orjson.OPT_SERIALIZE_NUMPY).decode() for r in replies]


def parse_message(text: str) -> Item:
    """A message, or the error reply to it (nothing of it is applied)."""
    if len(text) > MAX_WS_MESSAGE_BYTES:
        return {"seq": None, "error": f"message: larger than {MAX_WS_MESSAGE_BYTES} bytes"}
    try:
        data = parse_json(text, "message")  # nesting and NaN/Infinity refused before anything is built
    except ValueError as e:
        return {"seq": None, "error": str(e)}
    try:
        return LiveMessage.model_validate(data)
    except ValidationError as e:
        return {"seq": _seq_of(data), "error": "; ".join(error_lines(e))}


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
        reply["curves"] = rig.curves(curves, motion, transforms=transforms)
    return reply


def _seq_of(data) -> int | None:
    """The sequence number of a message that failed validation, if it has a valid one."""
    seq = data.get("edit", {}).get("seq") if isinstance(data, dict) and isinstance(data.get("edit"), dict) else None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) and 0 <= seq <= MAX_SEQ else None
