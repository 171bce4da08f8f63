"""The projects folder: projects are only ever files ``<name>.json`` directly inside it, and
the glTF characters they use are files ``characters/<sha-256>.glb`` (named by their content).

A client sends a name of letters, digits, ``_`` and ``-``, never a path, and the
resolved file is checked to lie in the folder. Projects are written by
session.Rig.save through formats/files.py (fsynced, then renamed over the old
file); the temporary files that a save killed half-way leaves are removed when
the folder is opened (at the server's start).
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from fastapi import HTTPException

from betweener.formats.files import atomic_write, remove_stale_temporaries
from betweener.rig.request import SHA256_HEX

DIGEST = re.compile(SHA256_HEX)  # a kept character file's name: its bytes' SHA-256
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")  # a project's name, and an uploaded take's


def check_name(name: str, what: str = "name") -> str:
    if not NAME.fullmatch(name):
        raise HTTPException(status_code=400, detail=f"{what}: 1-64 letters, digits, '_' or '-' "
                                                    "(it names a file in the projects folder, not a path)")
    return name


class ProjectFolder:
    def __init__(self, folder: str | Path):
        self.folder = Path(folder).resolve()
        self.folder.mkdir(parents=True, exist_ok=True)
        self.removed = remove_stale_temporaries(self.folder)  # leftovers of saves interrupted by a crash

    def path(self, name: str) -> Path:
        """The file of project ``name`` (400 for a name that is not one)."""
        path = (self.folder / f"{check_name(name)}.json").resolve()
        if path.parent != self.folder:  # belt and braces: the pattern already rules out separators
            raise HTTPException(status_code=400, detail="name: outside the projects folder")
        return path

    def existing(self, name: str) -> Path:
        """The file of project ``name``, which must exist (404)."""
        path = self.path(name)
        if not path.exists():
            raise HTTPException(status_code=404, detail=f"project: no project '{name}'")
        return path

    def names(self) -> list[str]:
        return sorted(p.stem for p in self.folder.glob("*.json") if NAME.fullmatch(p.stem))

    def keep_character(self, data: bytes) -> str:
        """Keep a glTF character's file (so that a project on it reopens with its mesh); returns
        the name it is kept by, its SHA-256 in hex. The same file is kept once."""
        digest = hashlib.sha256(data).hexdigest()
        path = self._character_path(digest)
        if not path.exists():
            path.parent.mkdir(exist_ok=True)
            atomic_write(path, data)
        return digest

    def character(self, digest: str) -> bytes:
        """A kept character file by its SHA-256 (400 for a name that is not one, 404 if not kept)."""
        if not DIGEST.fullmatch(digest):
            raise HTTPException(status_code=400, detail="gltf: a SHA-256 in lowercase hex (64 digits)")
        path = self._character_path(digest)
        if not path.exists():
            raise HTTPException(status_code=404, detail=f"gltf: no character file {digest[:12]}... is kept "
                                                        "in the projects folder (load the file again)")
        return path.read_bytes()

    def _character_path(self, digest: str) -> Path:
        return self.folder / "characters" / f"{digest}.glb"
