"""Open authoring sessions: one :class:`~betweener.rig.session.Rig` each, at most MAX_SESSIONS.

No session is closed with work in it that is not saved. At the limit, opening one
closes the longest-unused session that no editor is connected to and that has no
unsaved changes; when every such session has unsaved changes, the longest-unused
one is first saved to the projects folder as ``recovered-<id>`` (a later call to
it is answered 404 naming that project). A session with a live editor is never
closed; when every session has one, the new session is refused (429).

Live connections are limited too: MAX_LIVE_PER_SESSION WebSockets to one session
and MAX_LIVE in all (more are closed with code 1013, try again later).
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

from fastapi import HTTPException
from pydantic import BaseModel

from betweener.rig.session import Rig
from betweener.server import ops
from betweener.server.projects import ProjectFolder

MAX_SESSIONS = 64
MAX_LIVE_PER_SESSION = 4   # WebSockets to one session (a tab, a second view, a reload's overlap)
MAX_LIVE = 32              # WebSockets in all
RECOVERED = "recovered-"   # the project name prefix of a session saved to make room
_REMEMBERED = 256          # closed sessions whose 404 still says where their work went


@dataclass
class Session:
    id: str
    rig: Rig
    lock: threading.Lock = field(default_factory=threading.Lock)  # one rig, touched by one thread at a time
    used: float = field(default_factory=time.monotonic)          # last request, for evicting abandoned ones
    connections: int = 0                                          # open live WebSockets (an open editor)
    saved: dict | None = None                                     # the project as last saved or opened
    take_bytes: dict[str, int] = field(default_factory=dict)      # the size of each uploaded take
    closed: bool = False                                          # closed: edits are refused (404)

    def state(self) -> dict:
        """The session's state as the API answers it (docs/rig.md); call it holding the lock."""
        rig = self.rig
        # the take being edited is named, not sent: the client has the motion and the take's length
        return {"id": self.id, "project": rig.to_project(base=False), "can_undo": rig.can_undo,
                "can_redo": rig.can_redo, "takes": {n: m.num_frames for n, m in rig.takes.items()},
                "exact": rig.exact, "editing": rig.editing, "can_edit": rig.can_edit}

    def mark_saved(self) -> None:
        """The shot as it is now is saved (or opened, or new); call it holding the lock."""
        self.saved = self.rig.to_project(base=False)

    @property
    def unsaved(self) -> bool:
        """Whether the shot differs from what was last saved or opened; call it holding the lock."""
        return self.rig.to_project(base=False) != self.saved

    def check_open(self) -> None:
        if self.closed:
            raise HTTPException(status_code=404, detail=f"session: '{self.id}' was closed")

    def edit(self, name: str, fields: BaseModel) -> dict:
        """Apply the edit operation ``name`` (ops.OPS) and answer the new state."""
        with self.lock:
            self.check_open()
            ops.apply(self.rig, name, fields)
            return self.state()


class Sessions:
    """The open sessions by id (safe to use from several threads)."""

    def __init__(self, limit: int | None = None, folder: ProjectFolder | None = None):
        self.limit = MAX_SESSIONS if limit is None else limit
        self.folder = folder  # where a session with unsaved work is saved before it is closed
        self.live = 0         # open live WebSockets, all sessions together
        self._open: dict[str, Session] = {}
        self._closed: OrderedDict[str, str] = OrderedDict()  # id -> why it is gone (for the 404)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._open)

    def open(self, rig: Rig) -> Session:
        s = Session(secrets.token_urlsafe(9), rig)
        s.mark_saved()
        with self._lock:
            self._make_room()
            self._open[s.id] = s
        return s

    def get(self, sid: str) -> Session:
        """The session ``sid`` (404 if there is none), marked as used now."""
        s = self.find(sid)
        if s is None:
            why = self._closed.get(sid)
            raise HTTPException(status_code=404, detail=f"session: no session '{sid}'" + (f" ({why})" if why else ""))
        s.used = time.monotonic()
        return s

    def find(self, sid: str) -> Session | None:
        return self._open.get(sid)

    def close(self, sid: str) -> None:
        s = self.get(sid)
        with self._lock:
            self._open.pop(sid, None)
        s.closed = True

    def all(self) -> list[Session]:
        with self._lock:
            return list(self._open.values())

    # ---- live connections ---------------------------------------------------------

    def connect(self, s: Session) -> str | None:
        """Count a new live connection to ``s``; the reason when it is one too many (not counted)."""
        if s.connections >= MAX_LIVE_PER_SESSION:
            return f"live: at most {MAX_LIVE_PER_SESSION} connections to one session"
        if self.live >= MAX_LIVE:
            return f"live: at most {MAX_LIVE} connections in all"
        s.connections += 1
        self.live += 1
        return None

    def disconnect(self, s: Session) -> None:
        s.connections -= 1
        self.live -= 1
        s.used = time.monotonic()

    # ---- making room ----------------------------------------------------------------

    def _make_room(self) -> None:
        """Close one session when at the limit (module docstring); call it holding self._lock."""
        if len(self._open) < self.limit:
            return
        idle = sorted((s for s in self._open.values() if s.connections == 0), key=lambda s: s.used)
        for save in (False, True):  # sessions without unsaved changes first
            for s in idle:
                if self._evict(s, save):
                    return
        raise HTTPException(status_code=429, detail=f"sessions: at most {self.limit} open, each with an editor "
                                                    "connected or unsaved work that could not be saved; close one first")

    def _evict(self, s: Session, save: bool) -> bool:
        """Close ``s`` if it has no unsaved changes, or (``save``) after saving them; False when it
        is busy (a request holds it), or has unsaved changes and they were not (or could not be) saved."""
        if not s.lock.acquire(blocking=False):
            return False
        try:
            why = "closed to make room for a new session; it had no unsaved changes"
            if s.unsaved:
                if not save or self.folder is None:
                    return False
                name = f"{RECOVERED}{s.id}"
                try:
                    s.rig.save(self.folder.path(name))
                except (OSError, HTTPException):
                    return False
                why = f"closed to make room for a new session; its unsaved work was saved as project '{name}'"
            s.closed = True
            del self._open[s.id]
            self._closed[s.id] = why
            while len(self._closed) > _REMEMBERED:
                self._closed.popitem(last=False)
            return True
        finally:
            s.lock.release()
