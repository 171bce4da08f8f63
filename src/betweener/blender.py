"""The Blender add-on's installable zip (``betweener blender-addon``).

The add-on's sources are ``blender/`` at the top of the repository, in
Blender 4.2's extension layout (``blender_manifest.toml`` beside
``__init__.py``). Blender's "Install from Disk" expects those files at the
top level of the zip, not inside a folder, so they are written that way.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

ADDON = Path(__file__).resolve().parents[2] / "blender"
SKIPPED = {"__pycache__"}


def addon_files(source: Path = ADDON) -> list[Path]:
    """The add-on's files (sorted, caches left out)."""
    if not (source / "blender_manifest.toml").exists():
        raise FileNotFoundError(f"{source}: no blender_manifest.toml (the add-on's sources live in the "
                                "repository's blender/ folder; build the zip from a checkout)")
    return sorted(p for p in source.rglob("*")
                  if p.is_file() and not SKIPPED & set(p.relative_to(source).parts) and p.suffix != ".pyc")


def build_addon_zip(out: str | Path, source: Path = ADDON) -> Path:
    """Write the extension zip to ``out`` and return its path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for path in addon_files(source):
            z.write(path, path.relative_to(source).as_posix())
    return out
