"""Files written whole or not at all.

Everything the project writes (motions, BVH, projects, checkpoints, caches,
ONNX graphs) goes through :func:`atomic_path`: the data goes to a temporary
file beside the target (``.<name>.<random>.tmp``), is flushed to disk, and
is renamed over the target, so a crash or a kill leaves the old file or the
new one, never half of one. A kill between the two can leave the temporary
file itself, which :func:`remove_stale_temporaries` clears.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO, Callable, Iterator

TEMPORARY = ".*.tmp"  # the names atomic_path gives its temporary files


@contextmanager
def atomic_path(path: str | os.PathLike, mode: int = 0o644) -> Iterator[Path]:
    """A temporary path beside ``path`` for the block to write; fsynced and renamed over
    ``path`` with permissions ``mode`` when the block ends, removed when it raises."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, mode)  # mkstemp makes it private; these files are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path: str | os.PathLike, data: bytes | str | Callable[[BinaryIO], None],
                 mode: int = 0o644) -> Path:
    """Write ``data`` (bytes, text as UTF-8, or a function that writes to a binary file) to
    ``path`` atomically; returns the path."""
    with atomic_path(path, mode) as tmp, open(tmp, "wb") as f:
        if callable(data):
            data(f)
        else:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
    return Path(path)


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files that interrupted writes left in ``folder``; returns them."""
    stale = [p for p in Path(folder).glob(TEMPORARY) if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale
