"""Raw BVH (Biovision Hierarchy) reading and writing.

This module only deals with the file format: the skeleton hierarchy, the
channel layout and the motion matrix.  No rotation maths happens here; the
Euler angles stay in degrees, exactly as in the file.  Lengths (offsets, End
Sites and position channels) are converted to meters on reading and back to
the file unit on writing.

Reading is one pass over the lines, in time linear in the file's size: the
open blocks are an explicit stack (any nesting depth, no recursion), and
arrays are sized by the values present, never by the ``Frames:`` header
alone.  The MOTION block goes through numpy's C text reader in one call (the
whole block at once); only when that fast path does not accept the block
cleanly does a strict line-by-line scan run, which raises a
:class:`BvhError` naming the offending line.

Every malformed input is a :class:`BvhError` naming the 1-based line (CRLF
and a lone CR end lines too).  Besides the syntax, it refuses numbers that
are not finite (nan, inf, or overflowing once converted to meters), a Frame
Time that is not positive or gives more than 10,000 frames per second, and a
``Frames:`` count that disagrees with the frame lines present.
"""

from __future__ import annotations

import itertools
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from betweener.formats.files import atomic_write

__all__ = [
    "BvhError",
    "Bvh",
    "CHANNEL_NAMES",
    "UNITS",
    "unit_scale",
    "parse_bvh",
    "read_bvh",
    "format_bvh",
    "write_bvh",
]

CHANNEL_NAMES: tuple[str, ...] = (
    "Xposition",
    "Yposition",
    "Zposition",
    "Xrotation",
    "Yrotation",
    "Zrotation",
)
_CHANNEL_LOOKUP = {n.lower(): n for n in CHANNEL_NAMES}
_POSITION_CHANNELS = frozenset(CHANNEL_NAMES[:3])
_ROTATION_CHANNELS = frozenset(CHANNEL_NAMES[3:])

#: meters per file unit for the named units
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}


class BvhError(ValueError):
    """A malformed BVH file.  The message reads ``"{source}:{line}: {reason}"``."""

    def __init__(self, reason: str, source: str = "<string>", line: int | None = None):
        self.reason = reason
        self.source = source
        self.line = line
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {reason}")

    def __reduce__(self):  # keep pickling (multiprocessing) working
        return (type(self), (self.reason, self.source, self.line))


def unit_scale(unit: str | float) -> float:
    """Meters per file unit for ``unit`` ("m", "cm", "mm", "in" or a positive float)."""
    if isinstance(unit, str):
        try:
            return UNITS[unit]
        except KeyError:
            valid = ", ".join(repr(u) for u in UNITS)
            raise ValueError(
                f"unknown unit {unit!r}; valid units are {valid} or a positive float "
                "(meters per file unit)"
            ) from None
    if isinstance(unit, bool) or not isinstance(unit, (int, float, np.integer, np.floating)):
        raise ValueError(f"unit must be one of {', '.join(UNITS)} or a positive float, got {unit!r}")
    scale = float(unit)
    if not (math.isfinite(scale) and scale > 0.0):
        raise ValueError(f"unit scale must be a positive finite number, got {unit!r}")
    return scale


# --------------------------------------------------------------------------- data


@dataclass(eq=False)
class Bvh:
    """A BVH file as raw arrays (meters for lengths, degrees for rotations).

    The per-joint accessors look columns up in a layout computed once per
    ``channels`` list, so visiting every joint stays linear in the joint count;
    give ``channels`` a new list rather than editing its items in place.
    """

    # slots keep the caches out of vars(), so Bvh(**vars(b)) still copies a Bvh
    __slots__ = ("__dict__", "__weakref__", "_lookup", "_starts")

    names: list[str]
    parents: np.ndarray  # (J,) int64, parents[i] < i, root -1
    offsets: np.ndarray  # (J, 3) float64, meters
    channels: list[tuple[str, ...]]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)
    frame_time: float = 1.0 / 30.0
    motion: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (T, C)

    def __post_init__(self) -> None:
        self._starts: tuple[list, list[int]] | None = None  # (the channels list, its column starts)
        self._lookup: dict[str, int] = {}  # joint name -> index

    def _column_starts(self) -> list[int]:
        """Per joint its first column of ``motion``, then the column count."""
        cached = self._starts
        # holding the list itself (not its id) means a new list can never pass for it
        if cached is None or cached[0] is not self.channels or len(cached[1]) != len(self.channels) + 1:
            cached = (self.channels, list(itertools.accumulate(map(len, self.channels), initial=0)))
            self._starts = cached
        return cached[1]

    def _columns(self, j: int) -> slice:
        starts = self._column_starts()
        return slice(starts[j], starts[j + 1])

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def num_channels(self) -> int:
        return self._column_starts()[-1]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def channel_slices(self) -> list[slice]:
        """Per joint, the columns of ``motion`` holding its channels."""
        return [slice(a, b) for a, b in itertools.pairwise(self._column_starts())]

    def joint_index(self, joint: int | str) -> int:
        if isinstance(joint, str):
            return self._name_index(joint)
        j = int(joint)
        if not 0 <= j < len(self.names):
            raise IndexError(f"joint index {j} out of range for {len(self.names)} joints")
        return j

    def _name_index(self, name: str) -> int:
        j = self._lookup.get(name)
        # a stale table (names edited since) is rebuilt; a verified hit is O(1)
        if j is None or j >= len(self.names) or self.names[j] != name:
            lookup: dict[str, int] = {}
            for i, n in enumerate(self.names):
                lookup.setdefault(n, i)  # the first of equal names, as list.index
            self._lookup = lookup
            j = lookup.get(name)
            if j is None:
                raise KeyError(f"no joint named {name!r}")
        return j

    def channel_index(self, joint: int | str, channel: str) -> int:
        """Column of ``motion`` holding ``channel`` (e.g. "Zrotation") of ``joint``."""
        j = self.joint_index(joint)
        try:
            k = self.channels[j].index(channel)
        except ValueError:
            raise KeyError(f"joint {self.names[j]!r} has no {channel!r} channel") from None
        return self._columns(j).start + k

    def rotation_order(self, joint: int | str) -> str:
        """Axis letters of the joint's rotation channels in file order, e.g. "ZXY"."""
        j = self.joint_index(joint)
        order = "".join(c[0] for c in self.channels[j] if c in _ROTATION_CHANNELS)
        if not order:
            raise ValueError(f"joint {self.names[j]!r} has no rotation channels")
        return order

    def rotations_deg(self, joint: int | str) -> np.ndarray:
        """(T, k) rotation channel values in degrees, in channel (file) order."""
        j = self.joint_index(joint)
        sl = self._columns(j)
        cols = [sl.start + k for k, c in enumerate(self.channels[j]) if c in _ROTATION_CHANNELS]
        if not cols:
            raise ValueError(f"joint {self.names[j]!r} has no rotation channels")
        return self.motion[:, cols]

    def positions(self, joint: int | str) -> np.ndarray | None:
        """(T, 3) position channels in meters, X Y Z order; None if the joint has none.

        An axis without a channel (partial position channels) is filled with the
        joint's OFFSET component.
        """
        j = self.joint_index(joint)
        sl = self._columns(j)
        chans = self.channels[j]
        if not any(c in _POSITION_CHANNELS for c in chans):
            return None
        out = np.empty((self.num_frames, 3), dtype=np.float64)
        for axis, name in enumerate(("Xposition", "Yposition", "Zposition")):
            if name in chans:
                out[:, axis] = self.motion[:, sl.start + chans.index(name)]
            else:
                out[:, axis] = self.offsets[j, axis]
        return out

    def position_columns(self) -> np.ndarray:
        """Boolean mask over the motion columns: True for position channels."""
        return np.array(
            [c in _POSITION_CHANNELS for ch in self.channels for c in ch], dtype=bool
        )


# ------------------------------------------------------------------------ parsing

# A faster rate is a corrupt header, not a capture (and 1e-320 s would even make fps inf).
_MAX_FPS = 10_000.0
# A longer count describes no real file (and int() refuses strings of 4,300+ digits).
_MAX_DIGITS = 18

_NUM_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z", re.ASCII)
_FRAMES_RE = re.compile(r"frames\s*:\s*(.*?)\s*\Z", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"frame\s*time\s*:\s*(.*?)\s*\Z", re.IGNORECASE)


def _number(tok: str, src: str, line: int, what: str = "value") -> float:
    """Strict float conversion: plain decimal / scientific notation only, finite."""
    if _NUM_RE.match(tok):
        v = float(tok)
        if math.isfinite(v):
            return v
        raise BvhError(f"non-finite {what} {tok!r} (overflow)", src, line)
    try:
        v = float(tok)
    except ValueError:
        pass
    else:
        if not math.isfinite(v):
            raise BvhError(f"non-finite {what} {tok!r}", src, line)
    raise BvhError(f"non-numeric {what} {tok!r}", src, line)


def _count(tok: str, src: str, line: int, what: str) -> int:
    """Strict non-negative integer: ASCII digits only, at most _MAX_DIGITS significant ones."""
    if not (tok.isascii() and tok.isdigit()):
        raise BvhError(f"{what} must be a non-negative integer, got {tok!r}", src, line)
    if len(tok.lstrip("0")) > _MAX_DIGITS:
        raise BvhError(f"{what} is too large ({len(tok)} digits)", src, line)
    return int(tok)


def _frame_time(val: str, src: str, line: int) -> float:
    """Seconds per frame: finite, positive and giving at most _MAX_FPS frames per second."""
    if not val:
        raise BvhError("Frame Time has no value", src, line)
    ft = _number(val, src, line, "Frame Time")
    if not ft > 0.0:
        raise BvhError(f"Frame Time must be positive, got {val!r}", src, line)
    if ft < 1.0 / _MAX_FPS:
        raise BvhError(f"Frame Time {val!r} is too small: over {_MAX_FPS:g} frames per second", src, line)
    return ft


def _channel_names(listed: list[str], src: str, line: int) -> tuple[str, ...]:
    """Canonical channel names (the file's spelling is case-insensitive), each at most once."""
    chans: list[str] = []
    for c in listed:
        canon = _CHANNEL_LOOKUP.get(c.lower())
        if canon is None:
            raise BvhError(f"unknown channel name {c!r} (valid: {' '.join(CHANNEL_NAMES)})", src, line)
        if canon in chans:
            raise BvhError(f"channel {canon!r} listed twice", src, line)
        chans.append(canon)
    return tuple(chans)


class _Node:
    __slots__ = ("kind", "index", "line", "name", "parent", "offset", "channels")

    def __init__(self, kind: str, index: int, line: int, name: str, parent: int):
        self.kind = kind  # "ROOT", "JOINT" or "End Site"
        self.index = index  # joint index (the owner's for an End Site)
        self.line = line
        self.name = name  # the owner's name for an End Site
        self.parent = parent
        self.offset: tuple[float, ...] | None = None  # meters
        self.channels: tuple[str, ...] | None = None


def _describe(node: _Node) -> str:
    if node.kind == "End Site":
        return f"End Site of {node.name!r}"
    return f"{node.kind} {node.name!r}"


def _unbalanced(node: _Node, where: str) -> str:
    return f"unbalanced braces: missing '}}' for {_describe(node)} opened at line {node.line} ({where})"


class _Hierarchy:
    """The HIERARCHY section read so far: the joints in file order and the open blocks.

    The open blocks are an explicit stack, not recursion, so any nesting depth
    reads in one pass; every line costs time proportional to its own length.
    """

    def __init__(self, src: str, scale: float):
        self.src = src
        self.scale = scale
        self.joints: list[_Node] = []
        self.name_lines: dict[str, int] = {}  # where each joint name was defined
        self.end_sites: dict[int, _Node] = {}  # by owner joint index
        self.stack: list[_Node] = []  # open blocks, innermost last
        self.pending: _Node | None = None  # ROOT/JOINT/End Site seen, waiting for "{"
        self.root_done = False

    def error(self, reason: str, line: int) -> BvhError:
        return BvhError(reason, self.src, line)

    def feed(self, toks: list[str], line: str, lineno: int) -> bool:
        """Take one non-blank line; True when it is the MOTION line that ends the section."""
        if self.pending is not None:
            self.open_pending(toks, line, lineno)
            return False
        kw = toks[0].upper()
        if kw == "MOTION" and len(toks) == 1:
            self.check_complete(lineno)
            return True
        self.handlers.get(kw, _Hierarchy.other)(self, toks, line, lineno)
        return False

    def open_pending(self, toks: list[str], line: str, lineno: int) -> None:
        if toks != ["{"]:
            raise self.error(f"expected '{{' after {_describe(self.pending)}, got {line.strip()!r}", lineno)
        self.stack.append(self.pending)
        self.pending = None

    def open(self, node: _Node, braced: bool) -> None:
        """Open ``node``'s block now if its "{" ended its line, else expect "{" next."""
        if braced:
            self.stack.append(node)
        else:
            self.pending = node

    def innermost(self, what: str, lineno: int) -> _Node:
        if not self.stack:
            raise self.error(f"{what} outside of a joint block", lineno)
        return self.stack[-1]

    def joint(self, toks: list[str], line: str, lineno: int) -> None:
        """ROOT or JOINT: a new joint, child of the innermost open joint."""
        kw = toks[0].upper()
        name = line.strip()[len(toks[0]) :].strip()  # names may contain spaces
        braced = name.endswith("{")
        if braced:
            name = name[:-1].rstrip()
        if not name:
            raise self.error(f"{kw} without a name", lineno)
        parent = self.parent_of(kw, name, lineno)
        if name in self.name_lines:
            first = self.name_lines[name]
            raise self.error(f"duplicate joint name {name!r} (first defined at line {first})", lineno)
        self.name_lines[name] = lineno
        node = _Node(kw, len(self.joints), lineno, name, parent)
        self.joints.append(node)
        self.open(node, braced)

    def parent_of(self, kw: str, name: str, lineno: int) -> int:
        if kw == "ROOT":
            if self.root_done or self.stack:
                raise self.error(f"second ROOT {name!r}: only one ROOT is supported", lineno)
            return -1
        if not self.stack:
            raise self.error(f"JOINT {name!r} outside of any joint block", lineno)
        if self.stack[-1].kind == "End Site":
            raise self.error(f"JOINT {name!r} inside an End Site block", lineno)
        return self.stack[-1].index

    def end_site(self, toks: list[str], line: str, lineno: int) -> None:
        """An End Site ("End Site" or "EndSite", any case): the tip of the innermost open joint."""
        kw = toks[0].upper()
        if kw == "END" and (len(toks) < 2 or toks[1].upper() != "SITE"):
            raise self.error(f"unexpected {toks[0]!r}", lineno)
        extra = toks[1:] if kw == "ENDSITE" else toks[2:]
        if extra not in ([], ["{"]):
            raise self.error(f"unexpected text after End Site: {' '.join(extra)!r}", lineno)
        if not self.stack or self.stack[-1].kind == "End Site":
            raise self.error("End Site outside of a joint block", lineno)
        owner = self.stack[-1]
        if owner.index in self.end_sites:
            raise self.error(f"second End Site in {_describe(owner)}", lineno)
        node = _Node("End Site", owner.index, lineno, owner.name, owner.index)
        self.end_sites[owner.index] = node
        self.open(node, bool(extra))

    def offset(self, toks: list[str], line: str, lineno: int) -> None:
        node = self.innermost("OFFSET", lineno)
        if node.offset is not None:
            raise self.error(f"second OFFSET in {_describe(node)}", lineno)
        if len(toks) != 4:
            raise self.error(f"OFFSET needs 3 numbers, got {len(toks) - 1}", lineno)
        meters = tuple(_number(t, self.src, lineno, "OFFSET value") * self.scale for t in toks[1:])
        # finite in the file, but a unit scale above 1 can still overflow it
        if not all(map(math.isfinite, meters)):
            raise self.error(f"OFFSET {' '.join(toks[1:])} overflows when converted to meters", lineno)
        node.offset = meters

    def channels(self, toks: list[str], line: str, lineno: int) -> None:
        node = self.innermost("CHANNELS", lineno)
        if node.kind == "End Site":
            raise self.error("CHANNELS inside an End Site block", lineno)
        if node.channels is not None:
            raise self.error(f"second CHANNELS in {_describe(node)}", lineno)
        count = _count(toks[1] if len(toks) > 1 else "nothing", self.src, lineno, "CHANNELS count")
        listed = toks[2:]
        if count != len(listed):
            raise self.error(f"CHANNELS declares {count} channels but lists {len(listed)}", lineno)
        node.channels = _channel_names(listed, self.src, lineno)

    def close(self, toks: list[str], line: str, lineno: int) -> None:
        """One or more "}" (nothing else) closing as many blocks."""
        if "".join(toks).strip("}"):
            raise self.error(f"unexpected text {line.strip()!r}", lineno)
        for _ in range(line.count("}")):
            if not self.stack:
                raise self.error("unbalanced braces: unmatched '}'", lineno)
            self.finish(self.stack.pop())

    def finish(self, node: _Node) -> None:
        """Check a closed block; its errors name the line that opened it."""
        if node.offset is None:
            raise self.error(f"{_describe(node)} has no OFFSET", node.line)
        if node.kind == "End Site":
            return
        if node.channels is None:
            if node.kind == "ROOT":
                raise self.error(f"ROOT {node.name!r} has no CHANNELS", node.line)
            node.channels = ()
        if node.kind == "ROOT":
            self.root_done = True

    def other(self, toks: list[str], line: str, lineno: int) -> None:
        """A line not starting with a keyword: closing braces, else an error."""
        if toks[0].startswith("}"):
            self.close(toks, line, lineno)
        elif toks[0] == "{":
            raise self.error("unexpected '{' (no ROOT, JOINT or End Site before it)", lineno)
        else:
            raise self.error(f"unexpected {toks[0]!r}", lineno)

    # upper-cased first token -> handler; anything else goes to other()
    handlers: ClassVar[dict[str, Callable[..., None]]] = {
        "ROOT": joint,
        "JOINT": joint,
        "END": end_site,
        "ENDSITE": end_site,
        "OFFSET": offset,
        "CHANNELS": channels,
        "}": close,
    }

    def check_complete(self, lineno: int) -> None:
        """At MOTION: every block closed and a ROOT read."""
        if self.stack:
            raise self.error(_unbalanced(self.stack[-1], "MOTION reached"), lineno)
        if not self.joints:
            raise self.error("no ROOT joint before MOTION", lineno)

    def unfinished(self, last_line: int) -> BvhError:
        """Why the file ended without a MOTION line."""
        if self.pending is not None:
            return self.error(f"expected '{{' after {_describe(self.pending)}, reached end of file", last_line)
        if self.stack:
            return self.error(_unbalanced(self.stack[-1], "end of file"), last_line)
        if not self.joints:
            return self.error("no ROOT joint (and no MOTION section)", last_line)
        return self.error("missing MOTION section", last_line)

    def num_channels(self) -> int:
        return sum(len(node.channels) for node in self.joints)  # type: ignore[arg-type]

    def bvh(self, frame_time: float, motion: np.ndarray) -> Bvh:
        joints = self.joints
        return Bvh(
            names=[node.name for node in joints],
            parents=np.array([node.parent for node in joints], dtype=np.int64),
            offsets=np.array([node.offset for node in joints], dtype=np.float64).reshape(-1, 3),
            channels=[node.channels for node in joints],  # type: ignore[misc]
            end_sites={j: np.array(node.offset, dtype=np.float64) for j, node in self.end_sites.items()},
            frame_time=frame_time,
            motion=motion,
        )


def _split_lines(text: str) -> list[str]:
    """The text's lines, without a byte order mark; "\\r\\n" and "\\r" end lines too."""
    text = text.removeprefix("\ufeff")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text.split("\n")


def _last_line(lines: list[str]) -> int:
    """Number of the last line (a final "\\n" does not start a new line)."""
    return len(lines) - 1 if len(lines) > 1 and lines[-1] == "" else len(lines)


def _skip_hierarchy_keyword(lines: list[str], src: str) -> int:
    """Index of the line after "HIERARCHY", which must be the first non-blank line."""
    for i, line in enumerate(lines):
        toks = line.split()
        if not toks:
            continue
        if toks[0].upper() == "HIERARCHY" and len(toks) == 1:
            return i + 1
        raise BvhError(f"missing HIERARCHY: expected 'HIERARCHY', got {line.strip()!r}", src, i + 1)
    raise BvhError("empty file", src, 1)


def _read_hierarchy(lines: list[str], start: int, tree: _Hierarchy) -> int:
    """Feed ``lines[start:]`` to ``tree`` up to MOTION; the index of the line after it."""
    for i in range(start, len(lines)):
        toks = lines[i].split()
        if toks and tree.feed(toks, lines[i], i + 1):
            return i + 1
    raise tree.unfinished(_last_line(lines))


def _read_frame_header(lines: list[str], start: int, src: str) -> tuple[int, int, float, int]:
    """The "Frames:" and "Frame Time:" lines after MOTION (either order, blank lines allowed).

    ``lines[start - 1]`` is the MOTION line.  Returns the frame count, its line
    number, the frame time and the index of the first line after the header.
    """
    nframes, frames_line, frame_time = -1, 0, 0.0
    i = start
    while nframes < 0 or frame_time <= 0.0:
        missing = "Frames:" if nframes < 0 else "Frame Time:"
        if i >= len(lines):
            end = max(_last_line(lines), start)
            raise BvhError(f"missing '{missing}' line after MOTION (end of file)", src, end)
        line = lines[i].strip()
        i += 1  # now the line's number
        if not line:
            continue
        m = _FRAMES_RE.match(line)
        if m:
            if nframes >= 0:
                raise BvhError("second 'Frames:' line", src, i)
            nframes, frames_line = _count(m.group(1), src, i, "Frames"), i
            continue
        m = _FRAME_TIME_RE.match(line)
        if m:
            if frame_time > 0.0:
                raise BvhError("second 'Frame Time:' line", src, i)
            frame_time = _frame_time(m.group(1), src, i)
            continue
        raise BvhError(f"expected '{missing}' line, got {line!r}", src, i)
    return nframes, frames_line, frame_time, i


def parse_bvh(text: str, source: str = "<string>", unit: str | float = "cm") -> Bvh:
    """Parse BVH text.  ``unit`` is the unit of the file's lengths (see :func:`unit_scale`).

    Raises :class:`BvhError` (``"{source}:{line}: {reason}"``) for malformed input.
    """
    scale = unit_scale(unit)
    src = str(source)
    lines = _split_lines(text)
    tree = _Hierarchy(src, scale)
    after_motion = _read_hierarchy(lines, _skip_hierarchy_keyword(lines, src), tree)
    nframes, frames_line, frame_time, first = _read_frame_header(lines, after_motion, src)
    motion = _parse_motion(lines, first, _last_line(lines), nframes, tree.num_channels(), src, frames_line)
    bvh = tree.bvh(frame_time, motion)
    _scale_positions(bvh, scale, lines, first, src)
    return bvh


def read_bvh(path: str | os.PathLike, unit: str | float = "cm") -> Bvh:
    """Read and parse a BVH file (UTF-8 / ASCII); errors name ``str(path)``."""
    src = str(path)
    data = Path(path).read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise BvhError(f"not valid UTF-8 text ({e.reason})", src, line) from None
    return parse_bvh(text, source=src, unit=unit)


# ---- MOTION block


def _parse_motion(
    lines: list[str], start: int, last_line: int, nframes: int, nch: int, src: str, frames_line: int
) -> np.ndarray:
    """Frame lines are ``lines[start:]`` (0-based index, so line numbers start at start+1).

    Fast path: numpy's C text reader over the whole block (it skips blank lines
    and rejects rows whose column count changes).  Anything it does not accept
    cleanly -- a conversion error, a column change, a shape other than
    (nframes, nch), nan/inf -- sends us to the line-by-line scan, which raises
    a BvhError naming the offending line.  Either way the array is sized by
    the values present, never by the declared ``nframes``.
    """
    block = lines[start:]
    if nframes > 0 and any(s and not s.isspace() for s in block):
        try:
            values = np.loadtxt(block, dtype=np.float64, comments=None, ndmin=2)
        except ValueError:
            pass
        else:
            if values.shape == (nframes, nch) and np.isfinite(values).all():
                return values
    return _scan_motion(block, start + 1, last_line, nframes, nch, src, frames_line)


def _scan_motion(
    block: list[str], first_line: int, last_line: int, nframes: int, nch: int, src: str, frames_line: int
) -> np.ndarray:
    """Slow, strict line-by-line parse that names the offending line."""
    rows: list[list[float]] = []
    for k, line in enumerate(block):
        toks = line.split()
        if not toks:
            continue
        ln = first_line + k
        if len(rows) == nframes:
            found = nframes + sum(1 for rest in block[k:] if not rest.isspace() and rest)
            raise BvhError(
                f"frame count mismatch: 'Frames: {nframes}' (line {frames_line}) "
                f"but the file has {found} frame lines",
                src,
                ln,
            )
        if len(toks) != nch:
            raise BvhError(f"frame {len(rows) + 1}: expected {nch} values, got {len(toks)}", src, ln)
        rows.append([_number(t, src, ln) for t in toks])
    if len(rows) < nframes:
        raise BvhError(
            f"truncated MOTION: 'Frames: {nframes}' (line {frames_line}) expected "
            f"{nframes} frames, found {len(rows)}",
            src,
            max(last_line, frames_line),
        )
    if not rows:
        return np.zeros((0, nch))
    return np.array(rows, dtype=np.float64).reshape(nframes, nch)


def _scale_positions(bvh: Bvh, scale: float, lines: list[str], first: int, src: str) -> None:
    """Convert the position channels to meters in place, refusing values that overflow."""
    if scale == 1.0 or not bvh.motion.size:
        return
    cols = bvh.position_columns()
    if not cols.any():
        return
    with np.errstate(over="ignore"):  # finite in the file, but a unit scale above 1 can overflow them
        meters = bvh.motion[:, cols] * scale
    bvh.motion[:, cols] = meters
    bad = np.argwhere(~np.isfinite(meters))
    if len(bad):
        row, k = bad[0]
        frame_lines = (i + 1 for i in range(first, len(lines)) if lines[i].split())
        line = next(itertools.islice(frame_lines, int(row), None))
        tok = lines[line - 1].split()[np.flatnonzero(cols)[k]]
        raise BvhError(f"frame {row + 1}: position value {tok!r} overflows when converted to meters", src, line)


# ------------------------------------------------------------------------ writing


def _fmt_len(v: float) -> str:
    s = "%.12g" % v
    return "0" if s == "-0" else s


def _check(bvh: Bvh) -> None:
    J = len(bvh.names)
    if J == 0:
        raise ValueError("Bvh has no joints")
    parents = np.asarray(bvh.parents)
    if parents.shape != (J,):
        raise ValueError(f"parents has shape {parents.shape}, expected ({J},)")
    if parents[0] != -1 or any(not 0 <= int(parents[i]) < i for i in range(1, J)):
        raise ValueError("parents must be topological: parents[0] == -1 and 0 <= parents[i] < i")
    if np.asarray(bvh.offsets).shape != (J, 3):
        raise ValueError(f"offsets has shape {np.asarray(bvh.offsets).shape}, expected ({J}, 3)")
    if len(bvh.channels) != J:
        raise ValueError(f"{len(bvh.channels)} channel tuples for {J} joints")
    if len(set(bvh.names)) != J:
        raise ValueError("joint names must be unique")
    for name in bvh.names:
        if not name or name != name.strip() or "\n" in name or "\r" in name or name.endswith("{"):
            raise ValueError(f"joint name {name!r} cannot be written to a BVH file")
    for j, ch in enumerate(bvh.channels):
        if len(set(ch)) != len(ch) or any(c not in CHANNEL_NAMES for c in ch):
            raise ValueError(f"invalid channels for joint {bvh.names[j]!r}: {ch!r}")
    if not bvh.channels[0]:
        raise ValueError("the root joint needs at least one channel")
    for j, off in bvh.end_sites.items():
        if not 0 <= int(j) < J or np.asarray(off).shape != (3,):
            raise ValueError(f"invalid End Site entry for joint {j!r}")
    motion = np.asarray(bvh.motion)
    C = sum(len(c) for c in bvh.channels)
    if motion.ndim != 2 or (motion.shape[1] != C and motion.shape[0] > 0):
        raise ValueError(f"motion has shape {motion.shape}, expected (T, {C})")
    ft = float(bvh.frame_time)
    if not (math.isfinite(ft) and ft >= 1.0 / _MAX_FPS):  # what parse_bvh reads back
        raise ValueError(f"frame_time must be positive, at most {_MAX_FPS:g} fps, got {bvh.frame_time!r}")
    if not (np.isfinite(motion).all() and np.isfinite(bvh.offsets).all()):
        raise ValueError("motion and offsets must be finite")


def format_bvh(bvh: Bvh, unit: str | float = "cm", precision: int = 6) -> str:
    """BVH text for ``bvh`` (lengths converted to ``unit``, motion with ``precision`` decimals).

    Joints are written depth-first with children in index order; if ``bvh`` is
    topological but not depth-first, joints and motion columns are reordered.
    """
    scale = unit_scale(unit)
    if isinstance(precision, bool) or not isinstance(precision, (int, np.integer)) or precision < 0:
        raise ValueError(f"precision must be a non-negative integer, got {precision!r}")
    _check(bvh)
    J = len(bvh.names)
    parents = [int(p) for p in bvh.parents]
    children: list[list[int]] = [[] for _ in range(J)]
    for i in range(1, J):
        children[parents[i]].append(i)
    offsets = np.asarray(bvh.offsets, dtype=np.float64) / scale
    slices = bvh.channel_slices

    out = ["HIERARCHY"]
    order: list[int] = []
    # iterative depth-first walk: ("open", j, depth) / ("close", j, depth)
    todo: list[tuple[bool, int, int]] = [(True, 0, 0)]
    while todo:
        opening, j, depth = todo.pop()
        ind = "\t" * depth
        if not opening:
            if j in bvh.end_sites:
                e = np.asarray(bvh.end_sites[j], dtype=np.float64) / scale
                out.append(f"{ind}\tEnd Site")
                out.append(f"{ind}\t{{")
                out.append(f"{ind}\t\tOFFSET {_fmt_len(e[0])} {_fmt_len(e[1])} {_fmt_len(e[2])}")
                out.append(f"{ind}\t}}")
            out.append(f"{ind}}}")
            continue
        order.append(j)
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {bvh.names[j]}")
        out.append(f"{ind}{{")
        o = offsets[j]
        out.append(f"{ind}\tOFFSET {_fmt_len(o[0])} {_fmt_len(o[1])} {_fmt_len(o[2])}")
        ch = bvh.channels[j]
        out.append(f"{ind}\tCHANNELS {len(ch)}" + "".join(" " + c for c in ch))
        todo.append((False, j, depth))
        for k in reversed(children[j]):
            todo.append((True, k, depth + 1))

    motion = np.array(bvh.motion, dtype=np.float64)
    T = motion.shape[0]
    if order != list(range(J)):
        cols = np.concatenate([np.arange(slices[j].start, slices[j].stop) for j in order])
        motion = motion[:, cols] if T else motion
    ch_flat = [c for j in order for c in bvh.channels[j]]
    if scale != 1.0 and T:
        pos = np.array([c in _POSITION_CHANNELS for c in ch_flat], dtype=bool)
        if pos.any():
            motion[:, pos] /= scale
    out.append("MOTION")
    out.append(f"Frames: {T}")
    out.append(f"Frame Time: {float(bvh.frame_time)!r}")
    if T:
        rowfmt = " ".join([f"%.{int(precision)}f"] * len(ch_flat))
        out.extend(rowfmt % tuple(r) for r in motion.tolist())
    out.append("")
    return "\n".join(out)


def write_bvh(bvh: Bvh, path: str | os.PathLike, unit: str | float = "cm", precision: int = 6) -> Path:
    """Write ``bvh`` to ``path`` atomically (formats.files)."""
    return atomic_write(path, format_bvh(bvh, unit=unit, precision=precision))
