"""Dataset preparation: BVH takes -> a compact cache of training data.

A cache is a folder with ``index.json`` (format ``betweener.cache/1``: the
skeleton, frame rate, contact thresholds and one entry per take) and one
``{split}.npz`` per split holding the takes of that split end to end:

- ``local_rotations`` (N, J, 4) float32 quaternions (w, x, y, z),
- ``root_positions`` (N, 3) float32 meters,
- ``contacts`` (N, F) uint8 foot contact labels (F = len(feet)),
- ``take_starts``, ``take_lengths`` (K,) int64 frame ranges of its K takes,
- ``take_offsets`` (K, J, 3) float32 each take's bone offsets (meters).

Splits: Bandai-Namco and plain BVH folders split by take number (the last
number in the file name: divisible by 10 -> test, ending in 5 ->
validation, else train; contracts.md). LAFAN1 keeps subject5 as test, as in
the literature, and holds out every tenth of the other takes for validation.
"""

from __future__ import annotations

import json
import os
import re
import tarfile
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
from tqdm import tqdm

from betweener.core.contacts import ContactThresholds, foot_contacts
from betweener.core.skeleton import Skeleton
from betweener.formats.bvh import parse_bvh
from betweener.formats.files import atomic_write
from betweener.formats.motion import Motion

CACHE_FORMAT = "betweener.cache/1"
SPLITS = ("train", "validation", "test")
# Bone offsets of takes sharing a skeleton may differ by print noise only.
_OFFSET_TOLERANCE = 1e-4


def split_by_take_number(name: str) -> str:
    """The contracts.md split for a take named ``..._{number}`` (no number: train)."""
    numbers = re.findall(r"\d+", Path(name).stem)
    if not numbers:
        return "train"
    n = int(numbers[-1])
    if n % 10 == 0:
        return "test"
    if n % 10 == 5:
        return "validation"
    return "train"


def split_lafan1(names: list[str]) -> dict[str, str]:
    """subject5 -> test; of the other takes (sorted), every tenth -> validation."""
    out = {}
    rest = sorted(n for n in names if "subject5" not in Path(n).stem)
    for n in names:
        if "subject5" in Path(n).stem:
            out[n] = "test"
    for i, n in enumerate(rest):
        out[n] = "validation" if i % 10 == 5 else "train"
    return out


@dataclass
class Take:
    name: str
    split: str
    skeleton: Skeleton
    local_rotations: np.ndarray  # (T, J, 4) float32
    root_positions: np.ndarray   # (T, 3) float32
    contacts: np.ndarray         # (T, F) uint8
    fps: float


def convert_take(item: tuple[str, str, str, str | float, ContactThresholds]) -> Take:
    """Parse one BVH text and compute its contacts (runs in a worker process)."""
    name, text, split, unit, thresholds = item
    motion = Motion.from_bvh(parse_bvh(text, source=name, unit=unit), source=name)
    _, gpos = motion.global_transforms()
    contacts = foot_contacts(gpos, motion.skeleton, motion.fps, thresholds)
    return Take(Path(name).name, split, motion.skeleton, motion.local_rotations.astype(np.float32),
                motion.root_positions.astype(np.float32), contacts.astype(np.uint8), motion.fps)


def iter_tar_bvh(path: str | os.PathLike) -> Iterator[tuple[str, str]]:
    """(member name, text) of every .bvh in a tar archive, streamed without unpacking."""
    with tarfile.open(path, mode="r|*") as tar:
        for member in tar:
            if member.isfile() and member.name.lower().endswith(".bvh"):
                f = tar.extractfile(member)
                yield member.name, f.read().decode("utf-8", errors="replace")


def iter_folder_bvh(folder: str | os.PathLike) -> Iterator[tuple[str, str]]:
    """(relative name, text) of every .bvh below a folder, in sorted order."""
    folder = Path(folder)
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix.lower() == ".bvh":
            yield str(p.relative_to(folder)), p.read_text(errors="replace")


def prepare(
    items: Iterable[tuple[str, str]],
    out: str | os.PathLike,
    split_of: Callable[[str], str],
    dataset: str,
    total: int | None = None,
    unit: str | float = "cm",
    thresholds: ContactThresholds = ContactThresholds(),
    workers: int | None = None,
    progress: bool = True,
) -> dict:
    """Convert every take and write the cache; returns the index.

    Raises ValueError if the takes do not share one skeleton (names and
    hierarchy; offsets may differ per take and are stored per take).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or os.cpu_count() or 1
    jobs = ((name, text, split_of(name), unit, thresholds) for name, text in items)
    takes: dict[str, list[Take]] = {s: [] for s in SPLITS}
    skeleton = None
    fps = None
    bar = tqdm(total=total, unit="take", desc=f"prepare {dataset}", disable=not progress)
    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) as pool:
        for take in _bounded_map(pool, convert_take, jobs, 4 * workers):
            if skeleton is None:
                skeleton, fps = take.skeleton, take.fps
            elif not take.skeleton.same_topology(skeleton):
                raise ValueError(f"{take.name}: its skeleton differs from the first take's "
                                 f"({len(take.skeleton.joints)} joints: {', '.join(take.skeleton.joints)})")
            elif abs(take.fps - fps) > 1e-3:
                raise ValueError(f"{take.name}: {take.fps:g} fps, but the first take has {fps:g} fps")
            takes[take.split].append(take)
            bar.update()
    bar.close()
    if skeleton is None:
        raise ValueError("no .bvh takes found in the source")
    index = {
        "format": CACHE_FORMAT,
        "dataset": dataset,
        "fps": fps,
        "skeleton": skeleton.to_dict(),
        "contact_thresholds": asdict(thresholds),
        "splits": {},
        "takes": [],
    }
    for split in SPLITS:
        group = sorted(takes[split], key=lambda t: t.name)
        index["splits"][split] = {"takes": len(group), "frames": int(sum(len(t.root_positions) for t in group))}
        index["takes"] += [{"name": t.name, "split": split, "frames": len(t.root_positions)} for t in group]
        _write_split(out / f"{split}.npz", group, skeleton)
    atomic_write(out / "index.json", json.dumps(index, indent=1))
    return index


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)  # one process per core already


def _bounded_map(pool, fn, items, window: int) -> Iterator:
    """``pool.map`` in order, but with at most ``window`` items in flight, so a
    streamed archive is never read far ahead of the workers."""
    pending = deque()
    for item in items:
        pending.append(pool.submit(fn, item))
        if len(pending) >= window:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


def _write_split(path: Path, takes: list[Take], skeleton: Skeleton) -> None:
    j, f = skeleton.num_joints, len(skeleton.feet)
    lengths = np.array([len(t.root_positions) for t in takes], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    arrays = dict(
        local_rotations=np.concatenate([t.local_rotations for t in takes]) if takes else np.zeros((0, j, 4), np.float32),
        root_positions=np.concatenate([t.root_positions for t in takes]) if takes else np.zeros((0, 3), np.float32),
        contacts=np.concatenate([t.contacts for t in takes]) if takes else np.zeros((0, f), np.uint8),
        take_starts=starts,
        take_lengths=lengths,
        take_offsets=np.stack([t.skeleton.offsets for t in takes]).astype(np.float32) if takes else np.zeros((0, j, 3), np.float32),
        take_names=np.array([t.name for t in takes]),
    )
    atomic_write(path, lambda f: np.savez(f, **arrays))
