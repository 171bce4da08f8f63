"""Raw BVH (Biovision Hierarchy) reading and writing.

This module only deals with the file format: the skeleton hierarchy, the
channel layout and the motion matrix.  No rotation maths happens here; the
Euler angles stay in degrees, exactly as in the file.  Lengths (offsets, End
Sites and position channels) are converted to meters on reading and back to
the file unit on writing.

The MOTION block goes through numpy's C text reader in one call (the whole
block at once); only when that fast path does not accept the block cleanly
does a strict line-by-line scan run, which raises a :class:`BvhError` naming
the offending line.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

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
    """A BVH file as raw arrays (meters for lengths, degrees for rotations)."""

    names: list[str]
    parents: np.ndarray  # (J,) int64, parents[i] < i, root -1
    offsets: np.ndarray  # (J, 3) float64, meters
    channels: list[tuple[str, ...]]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)
    frame_time: float = 1.0 / 30.0
    motion: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (T, C)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def channel_slices(self) -> list[slice]:
        """Per joint, the columns of ``motion`` holding its channels."""
        out, start = [], 0
        for ch in self.channels:
            out.append(slice(start, start + len(ch)))
            start += len(ch)
        return out

    def joint_index(self, joint: int | str) -> int:
        if isinstance(joint, str):
            try:
                return self.names.index(joint)
            except ValueError:
                raise KeyError(f"no joint named {joint!r}") from None
        j = int(joint)
        if not 0 <= j < len(self.names):
            raise IndexError(f"joint index {j} out of range for {len(self.names)} joints")
        return j

    def channel_index(self, joint: int | str, channel: str) -> int:
        """Column of ``motion`` holding ``channel`` (e.g. "Zrotation") of ``joint``."""
        j = self.joint_index(joint)
        try:
            k = self.channels[j].index(channel)
        except ValueError:
            raise KeyError(f"joint {self.names[j]!r} has no {channel!r} channel") from None
        return self.channel_slices[j].start + k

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
        sl = self.channel_slices[j]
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
        sl = self.channel_slices[j]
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


class _Node:
    __slots__ = ("kind", "index", "line", "name", "offset", "channels")

    def __init__(self, kind: str, index: int, line: int, name: str):
        self.kind = kind  # "ROOT", "JOINT" or "End Site"
        self.index = index  # joint index (the owner's for an End Site)
        self.line = line
        self.name = name
        self.offset: np.ndarray | None = None
        self.channels: tuple[str, ...] | None = None


def _describe(node: _Node) -> str:
    if node.kind == "End Site":
        return f"End Site of {node.name!r}"
    return f"{node.kind} {node.name!r}"


def _unbalanced(node: _Node, where: str) -> str:
    return f"unbalanced braces: missing '}}' for {_describe(node)} opened at line {node.line} ({where})"


def parse_bvh(text: str, source: str = "<string>", unit: str | float = "cm") -> Bvh:
    """Parse BVH text.  ``unit`` is the unit of the file's lengths (see :func:`unit_scale`).

    Raises :class:`BvhError` (``"{source}:{line}: {reason}"``) for malformed input.
    """
    scale = unit_scale(unit)
    src = str(source)
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    nlines = len(lines)
    # number of the last line of the file (a final "\n" does not start a new line)
    last_line = nlines - 1 if nlines > 1 and lines[-1] == "" else nlines

    names: list[str] = []
    name_lines: dict[str, int] = {}
    parents: list[int] = []
    nodes: list[_Node] = []
    end_sites: dict[int, np.ndarray] = {}
    stack: list[_Node] = []
    pending: _Node | None = None  # ROOT/JOINT/End Site seen, waiting for "{"
    root_done = False
    seen_hierarchy = False
    motion_line = 0

    i = 0
    while i < nlines:
        line = lines[i]
        i += 1
        toks = line.split()
        if not toks:
            continue
        lineno = i
        kw = toks[0]
        ukw = kw.upper()
        if not seen_hierarchy:
            if ukw == "HIERARCHY" and len(toks) == 1:
                seen_hierarchy = True
                continue
            raise BvhError(f"missing HIERARCHY: expected 'HIERARCHY', got {line.strip()!r}", src, lineno)

        if pending is not None:
            if toks == ["{"]:
                stack.append(pending)
                pending = None
                continue
            raise BvhError(f"expected '{{' after {_describe(pending)}, got {line.strip()!r}", src, lineno)

        if ukw in ("ROOT", "JOINT"):
            rest = line.strip()[len(kw):].strip()
            opened = rest.endswith("{")
            if opened:
                rest = rest[:-1].rstrip()
            if not rest:
                raise BvhError(f"{ukw} without a name", src, lineno)
            if ukw == "ROOT":
                if root_done or stack:
                    raise BvhError(f"second ROOT {rest!r}: only one ROOT is supported", src, lineno)
                parent = -1
            else:
                if not stack:
                    raise BvhError(f"JOINT {rest!r} outside of any joint block", src, lineno)
                if stack[-1].kind == "End Site":
                    raise BvhError(f"JOINT {rest!r} inside an End Site block", src, lineno)
                parent = stack[-1].index
            if rest in name_lines:
                raise BvhError(
                    f"duplicate joint name {rest!r} (first defined at line {name_lines[rest]})", src, lineno
                )
            name_lines[rest] = lineno
            node = _Node(ukw, len(names), lineno, rest)
            names.append(rest)
            parents.append(parent)
            nodes.append(node)
            if opened:
                stack.append(node)
            else:
                pending = node
        elif ukw == "ENDSITE" or (ukw == "END" and len(toks) >= 2 and toks[1].upper() == "SITE"):
            extra = toks[1:] if ukw == "ENDSITE" else toks[2:]
            if extra not in ([], ["{"]):
                raise BvhError(f"unexpected text after End Site: {' '.join(extra)!r}", src, lineno)
            if not stack or stack[-1].kind == "End Site":
                raise BvhError("End Site outside of a joint block", src, lineno)
            owner = stack[-1]
            if owner.index in end_sites:
                raise BvhError(f"second End Site in {_describe(owner)}", src, lineno)
            node = _Node("End Site", owner.index, lineno, owner.name)
            end_sites[owner.index] = np.zeros(3)  # replaced by the OFFSET when the block closes
            if extra:
                stack.append(node)
            else:
                pending = node
        elif kw == "{":
            raise BvhError("unexpected '{' (no ROOT, JOINT or End Site before it)", src, lineno)
        elif kw.startswith("}"):
            if any(c != "}" for c in "".join(toks)):
                raise BvhError(f"unexpected text {line.strip()!r}", src, lineno)
            for _ in range(line.count("}")):
                if not stack:
                    raise BvhError("unbalanced braces: unmatched '}'", src, lineno)
                node = stack.pop()
                if node.offset is None:
                    raise BvhError(f"{_describe(node)} has no OFFSET", src, node.line)
                if node.kind == "End Site":
                    end_sites[node.index] = node.offset
                    continue
                if node.channels is None:
                    if node.kind == "ROOT":
                        raise BvhError(f"ROOT {node.name!r} has no CHANNELS", src, node.line)
                    node.channels = ()
                if node.kind == "ROOT":
                    root_done = True
        elif ukw == "OFFSET":
            if not stack:
                raise BvhError("OFFSET outside of a joint block", src, lineno)
            node = stack[-1]
            if node.offset is not None:
                raise BvhError(f"second OFFSET in {_describe(node)}", src, lineno)
            if len(toks) != 4:
                raise BvhError(f"OFFSET needs 3 numbers, got {len(toks) - 1}", src, lineno)
            node.offset = np.array([_number(t, src, lineno, "OFFSET value") for t in toks[1:]]) * scale
        elif ukw == "CHANNELS":
            if not stack:
                raise BvhError("CHANNELS outside of a joint block", src, lineno)
            node = stack[-1]
            if node.kind == "End Site":
                raise BvhError("CHANNELS inside an End Site block", src, lineno)
            if node.channels is not None:
                raise BvhError(f"second CHANNELS in {_describe(node)}", src, lineno)
            if len(toks) < 2 or not (toks[1].isascii() and toks[1].isdigit()):
                got = toks[1] if len(toks) > 1 else "nothing"
                raise BvhError(f"CHANNELS count must be a non-negative integer, got {got!r}", src, lineno)
            count = int(toks[1])
            listed = toks[2:]
            if count != len(listed):
                raise BvhError(f"CHANNELS declares {count} channels but lists {len(listed)}", src, lineno)
            chans: list[str] = []
            for c in listed:
                canon = _CHANNEL_LOOKUP.get(c.lower())
                if canon is None:
                    raise BvhError(
                        f"unknown channel name {c!r} (valid: {' '.join(CHANNEL_NAMES)})", src, lineno
                    )
                if canon in chans:
                    raise BvhError(f"channel {canon!r} listed twice", src, lineno)
                chans.append(canon)
            node.channels = tuple(chans)
        elif ukw == "MOTION" and len(toks) == 1:
            if stack:
                raise BvhError(_unbalanced(stack[-1], "MOTION reached"), src, lineno)
            if not names:
                raise BvhError("no ROOT joint before MOTION", src, lineno)
            motion_line = lineno
            break
        else:
            raise BvhError(f"unexpected {kw!r}", src, lineno)

    if not motion_line:
        if not seen_hierarchy:
            raise BvhError("empty file", src, 1)
        if pending is not None:
            raise BvhError(f"expected '{{' after {_describe(pending)}, reached end of file", src, last_line)
        if stack:
            raise BvhError(_unbalanced(stack[-1], "end of file"), src, last_line)
        if not names:
            raise BvhError("no ROOT joint (and no MOTION section)", src, last_line)
        raise BvhError("missing MOTION section", src, last_line)

    # --- "Frames:" and "Frame Time:" (either order, blank lines allowed)
    nframes = -1
    frames_line = 0
    frame_time = 0.0
    while nframes < 0 or frame_time <= 0.0:
        missing = "Frames:" if nframes < 0 else "Frame Time:"
        if i >= nlines:
            raise BvhError(f"missing '{missing}' line after MOTION (end of file)", src, max(last_line, motion_line))
        line = lines[i].strip()
        i += 1
        if not line:
            continue
        m = _FRAMES_RE.match(line)
        if m:
            if nframes >= 0:
                raise BvhError("second 'Frames:' line", src, i)
            val = m.group(1)
            if not (val.isascii() and val.isdigit()):
                raise BvhError(f"Frames must be a non-negative integer, got {val!r}", src, i)
            nframes = int(val)
            frames_line = i
            continue
        m = _FRAME_TIME_RE.match(line)
        if m:
            if frame_time > 0.0:
                raise BvhError("second 'Frame Time:' line", src, i)
            val = m.group(1)
            if not val:
                raise BvhError("Frame Time has no value", src, i)
            ft = _number(val, src, i, "Frame Time")
            if not ft > 0.0:
                raise BvhError(f"Frame Time must be positive, got {val!r}", src, i)
            frame_time = ft
            continue
        raise BvhError(f"expected '{missing}' line, got {line!r}", src, i)

    channels: list[tuple[str, ...]] = [node.channels for node in nodes]  # type: ignore[misc]
    nch = sum(len(c) for c in channels)
    motion = _parse_motion(lines, i, last_line, nframes, nch, src, frames_line)

    bvh = Bvh(
        names=names,
        parents=np.array(parents, dtype=np.int64),
        offsets=np.array([node.offset for node in nodes], dtype=np.float64).reshape(-1, 3),
        channels=channels,
        end_sites=end_sites,
        frame_time=frame_time,
        motion=motion,
    )
    if scale != 1.0 and motion.size:
        pos_cols = bvh.position_columns()
        if pos_cols.any():
            motion[:, pos_cols] *= scale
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
    a BvhError naming the offending line.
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
    if not (math.isfinite(ft) and ft > 0):
        raise ValueError(f"frame_time must be positive, got {bvh.frame_time!r}")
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
