"""Open authoring sessions: one :class:`~betweener.rig.session.Rig` each, at most MAX_SESSIONS.

At the limit, opening one closes the longest-unused session that no editor is
connected to (a page reloaded or closed leaves its session behind); it is refused
(429) only when every session has a live editor.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass, field

from fastapi import HTTPException
from pydantic import BaseModel

from betweener.rig.session import Rig
from betweener.server import ops

MAX_SESSIONS = 64


@dataclass
class Session:
    id: str
    rig: Rig
    lock: threading.Lock = field(default_factory=threading.Lock)  # one rig, touched by one thread at a time
    used: float = field(default_factory=time.monotonic)          # last request, for evicting abandoned ones
    connections: int = 0                                          # open live WebSockets (an open editor)

    def state(self) -> dict:
        """The session's state as the API answers it (docs/rig.md); call it holding the lock."""
        rig = self.rig
        # the take being edited is named, not sent: the client has the motion and the take's length
        return {"id": self.id, "project": rig.to_project(base=False), "can_undo": rig.can_undo,
                "can_redo": rig.can_redo, "takes": {n: m.num_frames for n, m in rig.takes.items()},
                "exact": rig.exact, "editing": rig.editing, "can_edit": rig.can_edit}

    def edit(self, name: str, fields: BaseModel) -> dict:
        """Apply the edit operation ``name`` (ops.OPS) and answer the new state."""
        with self.lock:
            ops.apply(self.rig, name, fields)
            return self.state()


class Sessions:
    """The open sessions by id."""

    def __init__(self, limit: int | None = None):
        self.limit = MAX_SESSIONS if limit is None else limit
        self._open: dict[str, Session] = {}

    def __len__(self) -> int:
        return len(self._open)

    def open(self, rig: Rig) -> Session:
        self._make_room()
        sid = secrets.token_urlsafe(9)
        self._open[sid] = Session(sid, rig)
        return self._open[sid]

    def get(self, sid: str) -> Session:
        """The session ``sid`` (404 if there is none), marked as used now."""
        s = self.find(sid)
        if s is None:
            raise HTTPException(status_code=404, detail=f"session: no session '{sid}'")
        s.used = time.monotonic()
        return s

    def find(self, sid: str) -> Session | None:
        return self._open.get(sid)

    def close(self, sid: str) -> None:
        self.get(sid)
        self._open.pop(sid, None)

    def _make_room(self) -> None:
        if len(self._open) < self.limit:
            return
        idle = [s for s in self._open.values() if s.connections == 0]
        if not idle:
            raise HTTPException(status_code=429, detail=f"sessions: at most {self.limit} open; close one first")
        del self._open[min(idle, key=lambda s: s.used).id]
