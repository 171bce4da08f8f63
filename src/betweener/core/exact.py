"""Exact constraints: a post-pass that makes a generated motion meet its constraints.

The network meets position and rotation constraints only approximately
(SKEL-Betweener, section 6). The functions here change the local rotations
and the root translation of a motion so that every position constraint and
every rotation constraint holds to rounding, keyframes stay bit for bit, and
the change is as smooth in time as the constraints allow.

Conventions are those of ``rotations.py`` and ``kinematics.py``: Y up,
meters, quaternions (w, x, y, z), rotation matrices act on column vectors,
arrays are ``(..., T, J, C)``, joints are in topological order
(``parents[i] < i``). The public functions take and return torch tensors
(float64 recommended; the result has the input's dtype and device) and never
modify their inputs. Inside they run on float64 NumPy arrays (the rotation
and kinematics helpers of ``kinematics_np.py``): the arrays are small (tens
to hundreds of frames, ~20 joints), where NumPy's per-call overhead is
several times below torch's, and the whole post-pass has to fit in a few
milliseconds.

How a motion is corrected (:func:`meet_constraints`): one solve for the
whole window, not one per frame.

- **Unknowns.** A correction of every frame: a turn (axis-angle, world
  frame) of the global orientation of each joint that some constraint
  depends on (an ancestor of a position-constrained joint, or a
  rotation-constrained joint itself), and a shift of the root. A joint's
  turn moves the bones below it but turns none of its descendants: a joint
  that is not turned keeps its orientation in the world, so a spine bent to
  put a shoulder on its target leaves the arm's and the hand's orientations
  alone, and hips turned for the spine leave the legs' alone.
- **Smooth in time.** Each degree of freedom's correction over the window is
  a combination of one kernel's columns, one per constrained frame f: column
  f of the inverse of ``D3' D3 + ALPHA I`` (D3 the third difference over the
  window, zero at keyframes, which must not move) times a raised cosine of
  ``radius`` frames around f. It is the correction of least jerk (and size,
  through ALPHA) that takes a given value at f, cut off so that frames
  ``radius`` or more from every constraint stay bit for bit. With
  ``spread`` > 1 a big correction spreads wider (``_widening``): the kernel
  that falls to half 2 frames away suits the millimetres a network misses a
  true constraint by, not the 10 cm of a moved one, whose jerk it made.
- **All constraints at once.** Linearised at the current motion, every
  constraint row (3 per position, 3 per rotation) of every frame is one
  equation in those combinations; their minimum-norm solution, each degree
  of freedom weighed by its stiffness (the root's shift and turn move the
  whole body, so they are stiff), is a system with one row per constraint
  row. Gauss-Newton repeats it until every constraint is met to 1e-7 m and
  rad. Two nearby constraints share one smooth correction, where
  solving each frame alone and blending the corrections made each pull its
  neighbours off again. Against the network's own motion, on 200 validation
  windows with 5% constraints: mean jerk +1.1% and foot skating +2.2%, where
  the frame-by-frame pass had +16% and +11% (``betweener eval --split
  validation --windows 200 --seed 1 --exact --protocol in-distribution
  --protocol ood`` with the step-10,500 checkpoint; the figures in this
  module's comments are the same command with one constant changed).
- **Contradictory targets.** Two position targets in one frame farther apart
  than the bones between them reach (a hand moved away from its own elbow)
  are first brought together along their line, each by half the excess
  (``_reachable``): the least error any pose has for the pair. Frames
  whose constraints are still far off after ``STALL_STEP`` steps (a chest
  turned one way, the head and a shoulder on it moved another) give way to
  the least-squares sense.
- **Planted feet.** Where a foot is in contact (``planted``) and the
  correction reaches, its position in the input is one more row, held a
  little softly (``PLANT_SOFTNESS``): the legs bend to keep it where it was
  while the body is corrected, and it gives way to the constraints only as
  much as they need. A plant whose foot (or toe) carries a position
  constraint follows a path through its anchors, in frame order (a
  keyframe's foot, a constraint's target), easing from each to the next
  and holding before the first and after the last: a foot put down
  elsewhere stays put there, and a plant that holds a keyframe slides once
  to its moved constraint instead of there and back (on 500 validation
  windows, OOD, + exact: foot skating 5.48x -> 4.84x the motion's own, jerk
  6.93x -> 6.69x; at 5% 1.28x -> 1.25x and 1.36x -> 1.35x).
- Last, each rotation constraint is set exactly by the joint's own local
  rotation (what Gauss-Newton left is rounding).

Bounded work: time and memory grow linearly with the frames and with the
constraints (for a given radius and constraints per frame), never with
their square. A kernel column
is needed only within ``radius`` frames of its frame, so only that band of
the kernel is computed (a banded L D L' factorisation and Takahashi's
recurrence for the inverse's band, ``_inverse_band``) and cached, the cache
bounded by bytes (``KERNEL_CACHE_BYTES``). Two rows couple only where one's
column reaches the other's frame, so the system is block-tridiagonal over
blocks of frames (``_blocks``) and is solved block by block, never formed
whole. On 1,000 frames with 2,000 position constraints that is seconds and
tens of MB, where the dense system took minutes and most of a GB
(``benchmarks/exact_limits.py``). Every Gauss-Newton step is still one step
for the whole window, cut as a whole to MAX_STEP: with thousands of
constraints, some of them contradictory, the largest turn anywhere shortens
every step, and 20 steps leave many constraints unmet.
"""

from __future__ import annotations

import functools
import math
import threading
from collections import OrderedDict
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from threadpoolctl import ThreadpoolController

from betweener.core.footlock import least_jerk_ease
from betweener.core.kinematics_np import (
    EYE,
    ancestry,
    axis_angle_to_matrix,
    dot,
    forward_kinematics,
    global_to_local,
    local_to_global,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    norm,
    quaternion_to_matrix,
    skew,
    transpose,
)

__all__ = [
    "FALLOFF_SHAPES",
    "constraint_errors",
    "falloff",
    "limb_chains",
    "meet_constraints",
    "reach_options",
]

# the shapes of falloff(), in this order where a shape is stored as its index
FALLOFF_SHAPES = ("smooth", "linear", "constant")

# frames over which a correction fades out on each side of its constraint (meet_constraints' default):
# with the network's response smoothed first (response.py), 10 against 6 took the 25 cm hand drag's
# jerk from 1.80-2.30x to 1.72-1.96x the undragged hand's (12: 1.70-1.88x, but a character's motion
# L2P then ends 10.2% over the model's, its bar 10%); on 200 validation windows (bundled model,
# + exact) motion L2P 0.0110 -> 0.0107 m in distribution and 0.0685 -> 0.0739 m OOD (docs/model.md)
RADIUS = 10.0

# weight of the root's shift (per m) and turn (per rad) against any other joint's turn (1): a root
# correction moves every joint, so it is what the solve reaches for last
ROOT_STIFFNESS = 100.0
ROOT_ROTATION_STIFFNESS = 10.0
# without options.exact the pass keeps the network's reach (kept_reach), and what it meets are the
# network's reaches toward moved constraints: met on the smoothed motion in RADIUS frames, by turning
# the neck, chest and spine (the returned motion's OOD jerk was 4.4x on the neck and head), they
# popped. So there (reach_options) the trunk below the head turns at REACH_TRUNK_STIFFNESS, the root
# at REACH_ROOT_TURN, a correction fades over REACH_RADIUS frames, and the rows are damped by
# REACH_DAMPING: a reach only a large turn meets (reaches a few frames apart that pull the trunk
# different ways; Gauss-Newton stalled on 6% of OOD windows) is met as far as small turns take it.
# On 500 validation windows, returned (step 27,750, then 29,000): OOD jerk 2.92x -> 2.77x, skating
# 2.28x -> 2.23x, motion L2P 0.0802 -> 0.0827 m; at 5% jerk 1.22x -> 1.19x; then damped (29,000): OOD
# jerk 2.75x -> 2.49x, skating 2.20x -> 1.90x, motion L2P 0.0822 -> 0.0783 m, constraint L2P 4.52 ->
# 4.65 cm; at 5% motion L2P 0.0112 -> 0.0110 m, jerk 1.22x -> 1.17x, constraint L2P 0.29 -> 0.30 cm
# (docs/model.md, with the sweeps)
REACH_TRUNK_STIFFNESS = 2.0
REACH_ROOT_TURN = 3.0
REACH_RADIUS = 16.0
REACH_DAMPING = 1e-3
ROTATION_ROW_SCALE = 0.3        # m per rad: how rotation errors weigh against position errors
# the kernel's size penalty against its jerk: one constraint's correction falls to half about 2
# frames away (on 200 validation windows, OOD: foot skating +30% at 1e-2, +14% at 3e-2 and 1e-1,
# constraint L2P 8.4, 7.5 and 7.3 mm; in distribution +3.1%, +2.2% and +2.4%)
ALPHA = 3e-2
# with ``spread`` > 1 (meet_constraints), a correction larger than SPREAD_SIZE (m) spreads wider,
# as the cube root of its size (its jerk then stays that of a correction of SPREAD_SIZE), up to
# ``spread`` times RADIUS and ALPHA's width; the rig's motion without options.exact spreads up to
# SPREAD (docs/model.md, "Big corrections spread wider")
SPREAD_SIZE = 0.02
SPREAD = 2.0
SPREAD_STEP = 0.25
# without options.exact the post-pass keeps the network's reach (kept_reach), but meets a position
# constraint the network came within NEAR (m) of, and part of the way up to 2 NEAR: on 500
# validation windows (step 24,750) at 5% motion L2P 0.0126 -> 0.0115 m, constraint L2P 0.55 -> 0.28
# cm, jerk 1.30x -> 1.24x; OOD jerk 2.89x -> 2.93x, skating 2.04x -> 2.08x at 1 cm (session 17).
# With the reach pass damped (REACH_DAMPING) 5 cm: at 5% motion L2P 0.0112 -> 0.0106 m, constraint
# L2P 0.29 -> 0.14 cm, jerk 1.16x -> 1.15x; OOD constraint L2P 4.84 -> 3.71 cm, jerk 2.43x -> 2.71x,
# skating 1.83x -> 2.07x (docs/model.md: from 1 to 10 cm, every cm more meets more and adds OOD jerk)
NEAR = 0.05
# the diagonal (m^2) of a planted foot's row, against ~0.1 for a limb's own rows: held hard (0),
# foot skating in distribution is +5.5% of the network's instead of +2.2%, since the network's
# feet slide a little themselves and the constraints are the true positions; at 0.1 the plant
# lags 1 cm behind a foot constraint that moves it 3.6 cm
PLANT_SOFTNESS = 0.01
# after this many steps, the position rows of a frame with several constraints, one of them still
# this far off (m), give way this much (m^2 on their diagonal): else the ever larger steps toward
# them (each step is cut to MAX_STEP) left OOD constraints alone in their frame 0.58 mm off on
# average, and up to 7 cm
STALL_STEP = 6
STALL_DISTANCE = 1e-3
GIVE = 1e-3
LET_GO = 1.0                    # m^2: a planted foot's row in such a frame, against a limb's ~0.1: free
DAMPING = 1e-9                  # added to the system's diagonal: rows that depend on the same joints
MAX_STEP = 0.5                  # rad: the largest joint turn of one Gauss-Newton step
ITERATIONS = 20                 # at most this many steps ...
POSITION_TOLERANCE = 1e-7       # ... they stop once every constraint is met to this (m) ...
ROTATION_TOLERANCE = 1e-7       # ... and this (rad)
# a damped solve (damping > DAMPING) converges to what small turns meet, not to 0: it stops once a
# step changes no row's error by more than this (m; rotations at ROTATION_ROW_SCALE). It ran all 20
# steps on every window before (22 FK calls against 8 undamped)
DAMPED_TOLERANCE = 1e-5
# the kernel bands kept for reuse, all together (one is 8 (2 w + 1) T bytes: 350 KB for 4,000 frames and
# a radius of 6)
KERNEL_CACHE_BYTES = 32 * 2 ** 20
# rows of the system solved together, at least: the system is block-tridiagonal over blocks of frames
# (those of a block reach no farther than the next block), solved block by block (1,000 frames with
# 2,000 position constraints, on 2 busy cores: 13.8 s at 192 rows, 8.8 s at 96, 7.0 s at 48, 6.4 s at 24;
# fewer rows, more Python per block)
BLOCK_ROWS = 48


# ---- torch <-> NumPy ---------------------------------------------------------

def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy().astype(np.float64, copy=False) if isinstance(x, torch.Tensor) else np.asarray(x, np.float64)


def _tensor(x: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x)).to(dtype=like.dtype, device=like.device)


# ---- skeleton helpers --------------------------------------------------------

def limb_chains(parents: Sequence[int]) -> dict[int, tuple[int, int]]:
    """The joints whose position constraints two-bone IK meets: {end joint: (grandparent, parent)}.

    A joint qualifies when its parent has it as its only child and its
    grandparent has the parent as its only child, so turning those two moves
    the chain below and nothing else (UpperArm -> LowerArm -> Hand, UpperLeg
    -> LowerLeg -> Foot on the bundled skeleton).
    """
    parents = tuple(int(p) for p in parents)
    counts = [0] * len(parents)
    for p in parents:
        if p >= 0:
            counts[p] += 1
    return {j: (parents[p], p) for j, p in enumerate(parents)
            if p >= 0 and parents[p] >= 0 and counts[p] == 1 and counts[parents[p]] == 1}


# ---- temporal falloff --------------------------------------------------------

def _gaps(frames: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances (F,) from each of ``frames`` (F,) to the nearest of ``stops`` (S,) before it and
    after it, inf where there is none."""
    gap = frames[:, None] - stops[None, :]                                     # (F, S): > 0, the stop is before
    before = np.where(gap > 0, gap, np.inf).min(1, initial=np.inf)
    after = np.where(gap < 0, -gap, np.inf).min(1, initial=np.inf)
    return before, after


def _weights(frames: np.ndarray, length: int, before: np.ndarray, after: np.ndarray,
             shape: np.ndarray) -> np.ndarray:
    """Weights (F, T): 1 at each of ``frames``, 0 from ``before`` / ``after`` (F,) frames away, each
    row of its frame's shape (F,), an index into FALLOFF_SHAPES."""
    d = np.arange(length, dtype=np.float64)[None, :] - frames[:, None]         # (F, T)
    r = np.where(d < 0, before[:, None], after[:, None])                       # (F, T)
    safe = np.maximum(r, 1e-300)
    # pi * d / r, not pi * (d / r): the smooth weights are bit for bit those from before there were shapes
    smooth = 0.5 * (1 + np.cos(math.pi * d / safe))
    w = np.select([shape[:, None] == 1, shape[:, None] == 2], [1 - np.abs(d) / safe, 1.0], smooth)
    return np.where(np.abs(d) < r, w, 0.0)


def _falloff(frames: Sequence[int], length: int, radius, stops: Sequence[int] = (),
             shape: str | Sequence[str] = "smooth") -> np.ndarray:
    frames = np.asarray(frames, dtype=np.float64)
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), frames.shape)
    names = [shape] if isinstance(shape, str) else list(shape)
    unknown = sorted(set(names) - set(FALLOFF_SHAPES))
    if unknown:
        raise ValueError(f"shape: unknown falloff {unknown[0]!r} (one of {', '.join(FALLOFF_SHAPES)})")
    codes = np.broadcast_to(np.array([FALLOFF_SHAPES.index(n) for n in names], dtype=np.int64), frames.shape)
    before, after = _gaps(frames, np.asarray(stops, dtype=np.float64))
    return _weights(frames, length, np.minimum(before, radius), np.minimum(after, radius), codes)


def falloff(frames: Sequence[int], length: int, radius, stops: Sequence[int] = (),
            shape: str | Sequence[str] = "smooth") -> torch.Tensor:
    """Weights (F, T), float64, spreading a correction at each of ``frames`` over its neighbours.
    ``radius`` is one number or one per frame (F,); ``shape`` is one of FALLOFF_SHAPES or one per
    frame (F,).

    The weight of frame t for a correction at frame f is, for ``|t - f| < r``
    and 0 beyond, where r, on each side, is ``radius`` or the distance to the
    nearest of ``stops`` on that side (keyframes, which must not move),
    whichever is smaller:

    - ``"smooth"``: ``0.5 * (1 + cos(pi * (t - f) / r))``, a raised cosine
      with zero slope at both ends (no pop);
    - ``"linear"``: ``1 - |t - f| / r``, a triangle;
    - ``"constant"``: 1, the correction held whole up to the edge.

    Every shape is 1 at f and 0 at every stop and ``radius`` frames away and
    farther. ValueError names an unknown shape.
    """
    return torch.from_numpy(_falloff(frames, length, radius, stops, shape))


# ---- the smooth kernel --------------------------------------------------------

class _BytesCache:
    """Least recently used read-only arrays, at most ``limit`` bytes in all (thread-safe)."""

    def __init__(self, limit: int):
        self.limit = limit
        self._items: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: tuple, make) -> np.ndarray:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = make()
        value.flags.writeable = False
        with self._lock:
            self._items[key] = value
            total = sum(v.nbytes for v in self._items.values())
            while total > self.limit:                                        # the oldest first, maybe this one
                total -= self._items.popitem(last=False)[1].nbytes
        return value

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def __len__(self) -> int:
        return len(self._items)

    @property
    def nbytes(self) -> int:
        """The bytes of the arrays kept."""
        with self._lock:
            return sum(v.nbytes for v in self._items.values())


_KERNELS = _BytesCache(KERNEL_CACHE_BYTES)


def _banded_system(length: int, free: np.ndarray, alpha: float) -> np.ndarray:
    """(n, 4): entry (i, k) is entry (i, i + k) of D3' D3 + alpha I over the ``free`` (n,) frames
    (D3 the third difference over ``length`` frames; 0 past the last): the matrix is symmetric, 3
    entries on each side of the diagonal."""
    c = (-1.0, 3.0, -3.0, 1.0)                                              # a row of D3
    i = np.arange(length)
    full = np.zeros((length, 4))                                            # over all frames
    for k in range(4):
        for s in range(4 - k):                                              # D3's row i - s holds frames i, i + k
            full[(i >= s) & (i - s <= length - 4), k] += c[s] * c[s + k]
    full[:, 0] += alpha
    n = len(free)
    out = np.zeros((n, 4))
    for k in range(4):
        gap = free[k:] - free[:n - k]                                       # frames between free neighbours
        out[:n - k, k] = np.where(gap <= 3, full[free[:n - k], np.minimum(gap, 3)], 0.0)
    return out


def _inverse_band(q: np.ndarray, width: int) -> np.ndarray:
    """(n, width + 1): entry (i, k) is entry (i, i + k) of the inverse of the symmetric positive
    definite (n, n) matrix with band ``q`` (n, 4) (``_banded_system``), 0 past the last; width >= 3.

    L D L' factorisation, then the inverse's band from the last row up (Takahashi's recurrence:
    Z = D^-1 L^-1 + (I - L') Z, whose band needs only the band), so time and memory are linear in n.
    Python floats: the rows are a few numbers each, where NumPy's per-call overhead dominates."""
    n = len(q)
    d = [1.0] * 3 + [0.0] * n                                               # 3 leading pads
    l1, l2, l3 = [0.0] * (n + 3), [0.0] * (n + 3), [0.0] * (n + 3)          # l_k[i + 3]: L[i + k, i]
    for i, (q0, q1, q2, q3) in enumerate(q.tolist()):
        a = i + 3
        x1, x2, x3 = l1[a - 1], l2[a - 2], l3[a - 3]                        # row i of L left of the diagonal
        d1, d2, d3 = d[a - 1], d[a - 2], d[a - 3]
        d[a] = di = q0 - x1 * x1 * d1 - x2 * x2 * d2 - x3 * x3 * d3
        l1[a] = (q1 - l2[a - 1] * x1 * d1 - l3[a - 2] * x2 * d2) / di
        l2[a] = (q2 - l3[a - 1] * x1 * d1) / di
        l3[a] = q3 / di
    z = [[0.0] * (width + 1) for _ in range(n + 3)]                         # padded: 0 past the last row
    for i in range(n - 1, -1, -1):
        a = i + 3
        k1, k2, k3 = l1[a], l2[a], l3[a]
        r1, r2, r3, row = z[i + 1], z[i + 2], z[i + 3], z[i]
        # Z[i, i + j] = -sum_k L[i + k, i] Z[i + k, i + j], Z[i + k, i + j] from row i + k or, below
        # its diagonal, row i + j
        row[1] = -(k1 * r1[0] + k2 * r1[1] + k3 * r1[2])
        row[2] = -(k1 * r1[1] + k2 * r2[0] + k3 * r2[1])
        for j in range(3, width + 1):
            row[j] = -(k1 * r1[j - 1] + k2 * r2[j - 2] + k3 * r3[j - 3])
        row[0] = 1.0 / d[a] - (k1 * row[1] + k2 * row[2] + k3 * row[3])
    return np.array(z[:n]).reshape(n, width + 1)


def _kernel_band(length: int, keys: tuple[int, ...], width: int, widen: float = 1.0) -> np.ndarray:
    """(T, 2 width + 1): entry (f, width + d) is K[f + d, f] / K[f, f], K the inverse of
    D3' D3 + ALPHA widen^-6 I over the frames that are not keyframes (0 at keyframes and off the
    window): row f is the least-jerk correction of unit size at f, out to ``width`` frames on each
    side, ``widen`` times as wide as at ALPHA (the jerk term's weight grows as a width's sixth power).
    Cached (``KERNEL_CACHE_BYTES``)."""

    def make() -> np.ndarray:
        free = np.setdiff1d(np.arange(length), keys)
        z = _inverse_band(_banded_system(length, free, ALPHA * widen ** -6), max(width, 3))
        where = np.full(length, -1)
        where[free] = np.arange(len(free))
        out = np.zeros((length, 2 * width + 1))
        for d in range(-width, width + 1):
            t = free + d
            i = np.where((t >= 0) & (t < length), where[np.clip(t, 0, length - 1)], -1)
            ok = i >= 0
            p = np.arange(len(free))[ok]
            out[free[ok], width + d] = z[np.minimum(p, i[ok]), np.abs(i[ok] - p)] / z[p, 0]
        return out

    return _KERNELS.get((length, keys, width, widen), make)


class _Columns:
    """The correction of each constrained frame over the window (module docstring), banded: column
    i is ``values[i, width + d]`` at frame ``frames[i] + d`` and 0 farther than ``width`` frames.
    ``reach`` (N,): the frames where some column is above 0, ascending (the frames a solve changes)."""

    def __init__(self, frames: np.ndarray, width: int, values: np.ndarray):
        self.frames, self.width, self.values = frames, width, values    # (F,), (F, 2 width + 1)
        t = frames[:, None] + np.arange(-width, width + 1)[None, :]        # (F, 2 width + 1) each entry's frame
        self.reach = np.unique(t[values > 0])
        # the entries on frames in reach, by frame: spread() sums each run
        inside = np.zeros(int(t.max()) + 1 if t.size else 0, bool)
        inside[self.reach] = True
        keep = (t >= 0) & inside[np.clip(t, 0, None)] & (values != 0)
        by = np.argsort(t[keep], kind="stable")
        self._entry = np.nonzero(keep.ravel())[0][by]                       # into values.ravel()
        self._starts = np.nonzero(np.diff(t[keep][by], prepend=-1))[0]    # each reach frame's first entry

    def at(self, rows: np.ndarray, of: np.ndarray) -> np.ndarray:
        """(len(rows), len(of)): column ``of[b]`` at frame ``frames[rows[a]]`` (indices into frames)."""
        d = self.frames[rows][:, None] - self.frames[of][None, :]
        w = self.width
        return np.where(np.abs(d) <= w, self.values[of[None, :], np.clip(d, -w, w) + w], 0.0)

    def spread(self, per_frame: np.ndarray) -> np.ndarray:
        """(N, D): on each frame in reach, the sum of each column times its row of ``per_frame`` (F, D)."""
        parts = self.values.ravel()[self._entry, None] * per_frame[self._entry // self.values.shape[1]]
        return np.add.reduceat(parts, self._starts, axis=0)


def _columns(frames: np.ndarray, length: int, keys: Sequence[int], spans: np.ndarray,
             widen: np.ndarray | None = None) -> _Columns:
    """The kernel column of each constrained frame (F,), 1 at its frame and 0 from ``spans`` (F,)
    frames away, each ``widen`` (F,) times as wide as at ALPHA (default 1; see the module docstring)."""
    width = int(max(0, min(length, math.ceil(min(float(spans.max()), length))) - 1))  # 0 from spans away
    d = np.arange(-width, width + 1, dtype=np.float64)[None, :]
    r = spans[:, None].astype(np.float64)
    fall = np.where(np.abs(d) < r, 0.5 * (1 + np.cos(math.pi * d / np.maximum(r, 1e-300))), 0.0)
    widen = np.ones(len(frames)) if widen is None else widen
    values = np.empty((len(frames), 2 * width + 1))
    for w in np.unique(widen).tolist():
        at = widen == w
        values[at] = _kernel_band(length, tuple(keys), width, w)[frames[at]]
    return _Columns(frames, width, values * fall)


# ---- the window solve --------------------------------------------------------

@functools.cache
def _threadpools() -> ThreadpoolController:
    return ThreadpoolController()


@functools.lru_cache(maxsize=16)
def _path_child(parents: tuple[int, ...]) -> np.ndarray:
    """(J, J) int: entry (j, a) is the child of a on the way down to j (a strict ancestor of j), else 0."""
    out = np.zeros((len(parents), len(parents)), dtype=int)
    for j in range(len(parents)):
        a = j
        while parents[a] >= 0:
            out[j, parents[a]] = a
            a = parents[a]
    return out


def _blocks(row_frame: np.ndarray, columns: _Columns) -> tuple[np.ndarray, np.ndarray]:
    """The rows (R,) of the system (``row_frame``: index of each row's frame) in blocks: frame order,
    each frame's rows in one block, at least BLOCK_ROWS rows a block, and every block but the last
    spanning ``columns.width`` frames or more, so that no row of block i reaches one of block i + 2
    (block-tridiagonal). Returns the rows in that order (R,) and where each block starts in it, and
    the last block ends (m + 1,)."""
    order = np.argsort(row_frame, kind="stable")
    f = columns.frames[row_frame[order]]
    bounds = [0]
    for end in (np.nonzero(np.diff(f))[0] + 1).tolist():
        if end - bounds[-1] >= BLOCK_ROWS and f[end - 1] - f[bounds[-1]] >= columns.width:
            bounds.append(end)
    return order, np.array(bounds + [len(f)])


class _System:
    """The Gauss-Newton system ``((J W) J') * couple + diag(diag)`` of one step (module docstring),
    block-tridiagonal over ``_blocks``; ``couple`` [a, b]: the kernel column of row b's frame at row
    a's frame, kept per block (diagonal, above, below), never the whole (R, R)."""

    def __init__(self, row_frame: np.ndarray, columns: _Columns):
        self.order, self.bounds = _blocks(row_frame, columns)
        self.starts = np.nonzero(np.diff(row_frame[self.order], prepend=-1))[0]   # each frame's first row
        b, f = self.bounds, row_frame[self.order]
        rows = [f[b[i]:b[i + 1]] for i in range(len(b) - 1)]
        self.couple = [(columns.at(r, r), columns.at(r, rows[i + 1]) if i + 1 < len(rows) else None,
                        columns.at(r, rows[i - 1]) if i else None) for i, r in enumerate(rows)]

    def per_frame(self, rows: np.ndarray) -> np.ndarray:
        """(F, ...): the sum of ``rows`` (R, ...) over each frame's rows."""
        return np.add.reduceat(rows[self.order], self.starts, axis=0)

    def solve(self, weighted: np.ndarray, jac: np.ndarray, diag: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Block LU without pivoting between blocks (within a block, LAPACK's): the system is close to
        a symmetric positive definite one times a positive diagonal (the kernel's columns scaled to 1
        at their frames)."""
        o, b, m = self.order, self.bounds, len(self.bounds) - 1
        weighted, jac, diag, rhs = weighted[o], jac[o], diag[o], rhs[o]
        ahead, first = [None] * m, [None] * m       # A_i^-1 U_i and A_i^-1 y_i, A_i and y_i after elimination
        for i in range(m):
            rows = slice(b[i], b[i + 1])
            a = (weighted[rows] @ jac[rows].T) * self.couple[i][0]
            a[np.arange(b[i + 1] - b[i]), np.arange(b[i + 1] - b[i])] += diag[rows]
            y = rhs[rows]
            if i:
                below = (weighted[rows] @ jac[b[i - 1]:b[i]].T) * self.couple[i][2]
                a -= below @ ahead[i - 1]
                y = y - below @ first[i - 1]
            if i + 1 < m:
                above = (weighted[rows] @ jac[b[i + 1]:b[i + 2]].T) * self.couple[i][1]
                both = np.linalg.solve(a, np.concatenate([above, y[:, None]], 1))
                ahead[i], first[i] = both[:, :-1], both[:, -1]
            else:
                first[i] = np.linalg.solve(a, y)
        lam = np.empty(len(rhs))
        x = first[-1]
        lam[o[b[-2]:]] = x
        for i in range(m - 2, -1, -1):
            x = first[i] - ahead[i] @ x
            lam[o[b[i]:b[i + 1]]] = x
        return lam


class _Rows(NamedTuple):
    """The unknowns and the constraint rows of a window solve (``_rows``)."""
    pf: np.ndarray          # (cp,) position rows: frame (index into frames) ...
    pj: np.ndarray          # (cp,) ... and joint
    rf: np.ndarray          # (cr,) rotation rows likewise
    rj: np.ndarray
    dofs: np.ndarray        # (nd,) the joints turned
    need: np.ndarray        # (J,) bool: dofs as a mask
    stiff: np.ndarray       # (D,) D = 3 nd + 3: each degree of freedom's stiffness
    jac: np.ndarray         # (R, D) R = 3 cp + 3 cr: the Jacobian, rotation rows and root shift filled in
    above: np.ndarray       # (cp, nd) bool: the dof turns the position row's joint
    child: np.ndarray       # (cp, nd) the dof's child on the way down to the row's joint
    row_frame: np.ndarray   # (R,) each row's frame (index into frames)


def _rows(parents: tuple[int, ...], pm: np.ndarray, rm: np.ndarray, stiffness: np.ndarray | None = None,
          root_turn: float = ROOT_ROTATION_STIFFNESS) -> _Rows:
    """The unknowns and rows of the constraints pm, rm (F, J): joints turned (every ancestor of a
    position-constrained joint, and each rotation-constrained joint) and the root's shift; each
    joint's turn weighed by ``stiffness`` (J,) (default 1), the root's by ``root_turn``."""
    nj = len(parents)
    strict = ancestry(parents) & ~np.eye(nj, dtype=bool)                   # (J, J): [j, a] a above j
    pf, pj = np.nonzero(pm)                                                  # position rows (frame, joint)
    rf, rj = np.nonzero(rm)
    need = strict[pj].any(0)
    need[rj] = True
    dofs = np.nonzero(need)[0]
    nd, cp, cr = len(dofs), len(pf), len(rf)
    col = np.zeros(nj, dtype=int)
    col[dofs] = np.arange(nd)
    stiff = np.full(3 * nd + 3, ROOT_STIFFNESS)
    stiff[:3 * nd] = 1.0 if stiffness is None else np.repeat(stiffness[dofs], 3)
    if nd and dofs[0] == 0:
        stiff[:3] = root_turn
    jac = np.zeros((3 * cp + 3 * cr, 3 * nd + 3))
    jac[:3 * cp, 3 * nd:] = np.tile(EYE, (cp, 1))
    rot_cols = (3 * col[rj][:, None] + np.arange(3)).reshape(-1)
    jac[3 * cp + np.arange(3 * cr), rot_cols] = ROTATION_ROW_SCALE
    row_frame = np.concatenate([np.repeat(pf, 3), np.repeat(rf, 3)])
    return _Rows(pf, pj, rf, rj, dofs, need, stiff, jac, strict[pj][:, dofs], _path_child(parents)[pj][:, dofs],
                 row_frame)


def _solve_window(L, x, offsets, parents, frames, pt, pm, rt, rm, columns: _Columns, softness,
                  stiffness: np.ndarray | None = None, root_turn: float = ROOT_ROTATION_STIFFNESS,
                  damping: float = DAMPING) -> None:
    """Gauss-Newton on the whole window (module docstring); L (T, J, 3, 3) and x (T, 3) change in place.

    frames (F,): the constrained frames; pt (F, J, 3), pm (F, J), rt (F, J, 3, 3), rm (F, J) their
    constraints; columns their kernel columns; softness (F, J): diagonal added to each position
    row (0: hard); damping: every row's diagonal (DAMPING: met exactly)."""
    rows = _rows(parents, pm, rm, stiffness, root_turn)
    pf, pj, rf, rj, dofs, jac = rows.pf, rows.pj, rows.rf, rows.rj, rows.dofs, rows.jac
    nd, cp = len(dofs), len(pf)
    system = _System(rows.row_frame, columns)
    diag = np.full(len(rows.row_frame), damping)
    diag[:3 * cp] += np.repeat(softness[pf, pj], 3)
    changed = np.nonzero(rows.need | rows.need[np.maximum(parents, 0)])[0]   # turned, or a turned joint's child
    reach = columns.reach
    hard = softness[pf, pj] == 0                                             # (cp,): soft rows only shape the correction
    planted = ~hard                                                          # (cp,) the feet's rows, not constraints
    constraints = np.bincount(pf[hard], minlength=len(frames)) + np.bincount(rf, minlength=len(frames))
    shared = constraints[pf] > 1                                             # (cp,) another constraint in its frame
    whole = False                                                            # a step taken uncut (not shortened to MAX_STEP)
    last = None                                                              # the errors a step ago (damped solves)
    for step in range(ITERATIONS):
        G, P = forward_kinematics(L[frames], x[frames], offsets, parents)
        e_pos = pt[pf, pj] - P[pf, pj]                                       # (cp, 3)
        # (cr, 3); NumPy's calls cost as much on no rows as on a few (a drag step has none)
        e_rot = matrix_to_axis_angle(rt[rf, rj] @ transpose(G[rf, rj])) if len(rf) else np.zeros((0, 3))
        if (whole or step == STALL_STEP) and not hard.all():
            # soft rows have had their say: they hold where the first whole step balanced them, or
            # each later step would give way a little more, as many times as the hard rows take to
            # converge. Not after a shortened step: held where it stopped half-way (a rotation far
            # from the motion cut it), a planted foot kept the root 6 mm off a constraint it gave way to
            pt = pt.copy()
            pt[pf[~hard], pj[~hard]] = P[pf[~hard], pj[~hard]]
            e_pos[~hard] = 0.0
            diag[:3 * cp] = damping
            hard[:] = True
        if (norm(e_pos[hard]) < POSITION_TOLERANCE).all() and (norm(e_rot) < ROTATION_TOLERANCE).all():
            break
        if damping > DAMPING:
            errors = np.concatenate([e_pos.reshape(-1), ROTATION_ROW_SCALE * e_rot.reshape(-1)])
            if last is not None and np.abs(errors - last).max(initial=0.0) < DAMPED_TOLERANCE:
                break
            last = errors
        if step == STALL_STEP:
            # a frame with a constraint still far off: first its planted feet let go (a root raised
            # beyond the legs' reach lifts them), and constraints that share the frame contradict
            # each other (a chest turned one way, the head and a shoulder on it moved another): they
            # are met in the least-squares sense, or their ever larger steps would stall every other
            # frame's solve
            stuck = np.isin(pf, pf[hard & ~planted & (norm(e_pos) > STALL_DISTANCE)])
            free = stuck & planted
            give = stuck & ~planted & shared
            hard = hard & ~free & ~give
            diag[:3 * cp] += np.repeat(np.where(free, LET_GO, np.where(give, GIVE, 0.0)), 3)
        # a turn w of dof a moves joint j by w x (bone of a towards j)
        bone = (P[pf[:, None], rows.child] - P[pf[:, None], dofs[None]]) * rows.above[..., None]   # (cp, nd, 3)
        jac[:3 * cp, :3 * nd] = (-skew(bone)).transpose(0, 2, 1, 3).reshape(3 * cp, 3 * nd)
        weighted = jac / rows.stiff                                          # (R, D)
        lam = system.solve(weighted, jac, diag, np.concatenate([e_pos.reshape(-1),
                                                                 ROTATION_ROW_SCALE * e_rot.reshape(-1)]))
        delta = columns.spread(system.per_frame(weighted * lam[:, None]))    # (n_reach, D)
        turn = delta[:, :3 * nd].reshape(-1, nd, 3)
        scale = min(1.0, MAX_STEP / max(float(norm(turn).max(initial=0.0)), 1e-300))
        whole = scale == 1.0
        G = local_to_global(L[reach], parents)
        G[:, dofs] = axis_angle_to_matrix(turn * scale) @ G[:, dofs]
        L[np.ix_(reach, changed)] = global_to_local(G, parents)[:, changed]  # the others keep their bits
        x[reach] += delta[:, 3 * nd:] * scale
    # rotation constraints exactly, by each joint's own local rotation (parents first)
    for j in np.unique(rj):
        G = local_to_global(L[frames], parents)
        gp = G[:, parents[j]] if parents[j] >= 0 else EYE
        L[frames, j] = np.where(rm[:, j, None, None], transpose(gp) @ rt[:, j], L[frames, j])


@functools.lru_cache(maxsize=16)
def _bones_between(parents: tuple[int, ...]) -> np.ndarray:
    """(J, J, J) bool: entry (i, k, b) is True when the bone from b's parent to b lies on the way from i to k."""
    anc = ancestry(parents)
    on = anc[:, None, :] ^ anc[None, :, :]                                   # below the common ancestor on one side
    on[..., 0] = False
    return on


def _reachable(pt: np.ndarray, pm: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...],
               sweeps: int = 20) -> np.ndarray:
    """Position targets (T, J, 3) the bones can meet together: where two in one frame are farther
    apart than the bones between them reach (or, for a joint and its parent, at another distance
    than their bone's length, or nearer than a folded chain allows), both move along their line,
    each by half the excess, in a few sweeps over the pairs. For one pair that is the least total
    error any pose can have; the exact solve then meets the moved targets."""
    out = pt
    lengths = norm(offsets)                                                 # (J,) the bone to each joint's parent
    between = _bones_between(parents)
    for f in np.nonzero(pm.sum(1) > 1)[0]:
        joints = np.nonzero(pm[f])[0]
        pairs = []
        for a in range(len(joints)):
            for b in range(a + 1, len(joints)):
                i, k = joints[a], joints[b]
                bones = lengths[between[i, k]]
                pairs.append((i, k, max(0.0, 2 * bones.max() - bones.sum()), bones.sum()))
        for _ in range(sweeps):
            worst = 0.0
            for i, k, near, far in pairs:
                d = out[f, k] - out[f, i]
                n = float(norm(d))
                excess = n - min(max(n, near), far)
                if abs(excess) > 1e-12:
                    out = out.copy() if out is pt else out
                    out[f, i] += d * (0.5 * excess / max(n, 1e-300))
                    out[f, k] -= d * (0.5 * excess / max(n, 1e-300))
                    worst = max(worst, abs(excess))
            if worst < 1e-10:
                break
    return out


def _plant_rows(L0, x0, offsets, parents, planted, pm, rm, pt, near, whole, keys) -> tuple[np.ndarray, ...]:
    """Position rows that hold planted feet: (targets (T, J, 3), mask (T, J), softness (T, J)).

    On the planted frames in ``near`` (T,) where the foot's limb carries no constraint of its own;
    a plant whose foot (or toe) carries a position constraint follows its plant path
    (``_plant_path``), and with ``whole`` over all its frames."""
    t, nj = planted.shape
    targets, mask, soft = np.zeros((t, nj, 3)), np.zeros((t, nj), bool), np.zeros((t, nj))
    chains = limb_chains(parents)
    below = ancestry(parents)                     # (J, J): [k, j] true when j is k or an ancestor of k
    p0 = None
    for end in np.nonzero(planted.any(0))[0]:
        if end not in chains:
            continue
        p0 = forward_kinematics(L0, x0, offsets, parents)[1] if p0 is None else p0
        held = ((pm | rm) & below[:, chains[end][0]][None]).any(1)          # (T,) the limb carries a constraint
        tips = [end] + [k for k in range(nj) if parents[k] == end]           # the foot, then its toes
        run = np.cumsum(np.diff(planted[:, end].astype(int), prepend=0) == 1) * planted[:, end]   # (T,) 0: not planted
        for r in np.unique(run[run > 0]):
            frames = np.nonzero(run == r)[0]
            shift, moved = _plant_path(frames, p0, pt, pm, tips, keys)
            rows = (run == r) & (True if moved and whole else near) & ~held
            targets[rows, end] = p0[rows, end] + shift[rows[frames]]
            mask[rows, end] = True
            soft[rows, end] = PLANT_SOFTNESS
    return targets, mask, soft


def _plant_path(frames: np.ndarray, p0: np.ndarray, pt: np.ndarray, pm: np.ndarray, tips: list[int],
                keys: Sequence[int]) -> tuple[np.ndarray, bool]:
    """Where a plant's foot goes: (its shift (len(frames), 3) from the input's foot, and whether any
    frame moves).

    The plant passes its anchors in frame order: a keyframe's foot where it is, a foot constraint's
    target, and for a toe constraint the least shift that puts the toe's target one toe bone from
    the foot (the foot turns for the rest; shifted as far as the toe, validation OOD + exact foot
    skating was 5.03x the motion's own, against 4.84x). Between two anchors it eases from one
    shift to the next (least jerk: 10 s^3 - 15 s^4 + 6 s^5), before the first and after the last it
    holds, so the foot slides as far as its anchors lie apart, once, where holding it put and
    going to each moved constraint and back slid it there and back."""
    hit = pm[np.ix_(frames, tips)]                                           # (n, tips)
    if not hit.any():   # keyframes alone: the foot stays where the input has it
        return np.zeros((len(frames), 3)), False
    at, shift = [], []
    foot = tips[0]
    keyed = np.isin(frames, keys)
    anchored = keyed | hit.any(1)
    for f, key in zip(frames[anchored], keyed[anchored]):
        tip = tips[int(np.argmax(pm[f, tips]))]
        if key:
            d = np.zeros(3)
        elif tip == foot:
            d = pt[f, foot] - p0[f, foot]
        else:
            away = pt[f, tip] - p0[f, foot]
            d = away * (1.0 - norm(p0[f, tip] - p0[f, foot]) / max(float(norm(away)), 1e-12))
        at.append(f)
        shift.append(d)
    at, shift = np.asarray(at, dtype=np.float64), np.asarray(shift)
    i = np.clip(np.searchsorted(at, frames, side="right") - 1, 0, len(at) - 1)     # (n,) the anchor at or before
    j = np.minimum(i + 1, len(at) - 1)
    s = np.clip((frames - at[i]) / np.maximum(at[j] - at[i], 1.0), 0.0, 1.0)
    s = np.where(frames < at[0], 0.0, s)
    ease = least_jerk_ease(s)[:, None]
    return shift[i] + ease * (shift[j] - shift[i]), bool(np.abs(shift).max() > 0)


# ---- the post-pass -----------------------------------------------------------

def kept_reach(reached: torch.Tensor, targets: torch.Tensor, near: float = NEAR) -> torch.Tensor:
    """Position targets (..., 3) that keep a motion's reach: where the motion has each joint
    (``reached`` (..., 3)), but a constraint's own target (``targets`` (..., 3)) where the motion
    came within ``near`` (m) of it, and a linear mix of the two up to ``2 near`` away, so that a drag
    across that distance moves the joint continuously (at most 3x as fast as the drag)."""
    w = ((2 * near - (reached - targets).norm(dim=-1, keepdim=True)) / near).clamp(0.0, 1.0)   # (..., 1)
    return torch.lerp(reached, targets, w)


def reach_options(parents: Sequence[int], head: int | None) -> dict:
    """meet_constraints' keywords for the pass that keeps the network's reach (REACH_RADIUS,
    REACH_ROOT_TURN, REACH_DAMPING, and REACH_TRUNK_STIFFNESS on the joints strictly between the
    root and ``head``: spine, chest, neck; without a head every joint's stiffness is 1)."""
    stiffness = None
    if head is not None:
        trunk = ancestry(tuple(parents))[head].copy()          # (J,) the head and every joint above it
        trunk[[0, head]] = False
        stiffness = np.where(trunk, REACH_TRUNK_STIFFNESS, 1.0)
    return {"radius": REACH_RADIUS, "root_turn": REACH_ROOT_TURN, "stiffness": stiffness, "damping": REACH_DAMPING}


def meet_constraints(local_rotations: torch.Tensor, root_positions: torch.Tensor, offsets: torch.Tensor,
                     parents: Sequence[int], position_targets: torch.Tensor | None = None,
                     position_mask: torch.Tensor | None = None, rotation_targets: torch.Tensor | None = None,
                     rotation_mask: torch.Tensor | None = None, keyframes: Sequence[int] = (),
                     radius: float = RADIUS, planted: torch.Tensor | None = None,
                     limits: torch.Tensor | None = None, spread: float = 1.0, apart: bool = False,
                     stiffness: Sequence[float] | None = None, root_turn: float = ROOT_ROTATION_STIFFNESS,
                     damping: float = DAMPING) -> tuple[torch.Tensor, torch.Tensor]:
    """A motion changed so that it meets every position and rotation constraint exactly.

    Args:
        local_rotations: (T, J, 4) local quaternions (w, x, y, z) of the motion.
        root_positions: (T, 3) root positions, meters.
        offsets: (J, 3) bone offsets; parents: J ints in topological order.
        position_targets: (T, J, 3) global joint positions, used where
            position_mask (T, J) bool is True.
        rotation_targets: (T, J, 3, 3) global orientations as matrices, or
            (T, J, 4) quaternions, used where rotation_mask (T, J) is True.
        keyframes: frames that must not change (no constraint may be on one).
        radius: frames over which a correction fades out on each side (> 0);
            frames ``radius`` (times its widening, below) or more away from
            every constrained frame are returned unchanged, bit for bit.
        planted: (T, J) bool, limb ends (feet) in contact: held where the
            input has them while the rest is corrected (module docstring).
        limits: (T,) areas of influence, frames (inf: none): a correction at a
            frame f changes no frame farther than limits[f] from f.
        spread: (>= 1) a correction spreads up to this many times wider than
            ``radius`` and ALPHA's width, by the cube root of its size over
            SPREAD_SIZE (``_widening``); 1: every one as wide.
        apart: a correction widens only within the gap to the next constrained
            frame without a limit of its own (overlapping ones made it stall).
        stiffness: (J,) how stiff each joint's turn is against the others' (> 0;
            default 1; the root's is ``root_turn``): the suppler ones turn first.
        damping: (>= DAMPING, m^2) on each row's diagonal: a damped row is met
            as far as small turns meet it, not by large ones (REACH_DAMPING).

    Returns:
        local rotations (T, J, 4) and root positions (T, 3), new tensors of
        the inputs' dtype and device. Frames no correction reaches
        (keyframes among them) are bit-for-bit the inputs; every constrained
        entry meets its target to rounding, unless the targets contradict
        each other (a hand and its elbow moved apart by more than the
        forearm's length), or are damped: then positions in the least-squares
        sense (damped: as far as ITERATIONS steps go) and rotations exactly.
    """
    parents = tuple(int(p) for p in parents)
    stiffness = _checked(radius, spread, stiffness, len(parents), root_turn, damping)
    q_in, off = _np(local_rotations), _np(offsets)
    t, nj = q_in.shape[:2]
    pt, pm, rt, rm = _targets(t, nj, position_targets, position_mask, rotation_targets, rotation_mask)
    pt = _reachable(pt, pm, off, parents)
    constrained = (pm | rm).any(-1)
    keys = sorted({int(k) % t for k in keyframes})
    if any(constrained[k] for k in keys):
        raise ValueError("keyframes: a keyframe frame carries a constraint; a keyframe is met already")
    if not constrained.any():
        return local_rotations.clone(), root_positions.clone()
    L0, x0 = quaternion_to_matrix(q_in), _np(root_positions)
    widen, span = _reach(L0, x0, off, parents, pt, pm, rt, rm, float(radius), float(spread), limits, apart)
    # how far the constraints' corrections reach: a planted foot's row spreads no farther
    room = _room(constrained, span)
    room[keys] = 0
    soft = np.zeros((t, nj))
    if planted is not None:
        plant_pt, plant_pm, soft = _plant_rows(L0, x0, off, parents, _np(planted).astype(bool), pm, rm, pt, room > 0,
                                               limits is None or np.isinf(_np(limits)).all(), keys)
        pt = np.where(plant_pm[..., None], plant_pt, pt)
        pm = pm | plant_pm
    frames = np.nonzero((pm | rm).any(-1))[0]
    # a plant row spreads as far as the constraints' corrections still reach it, or, on a plant
    # that moves along with its foot's constraint, as far as any
    spans = np.where(constrained[frames], span[frames], np.where(room[frames] > 0, room[frames], span[frames]))
    columns = _columns(frames, t, keys, spans, widen[frames])
    L, x = L0.copy(), x0.copy()
    # on blocks of a few hundred rows BLAS threads only wait on each other (200 rows: 38 ms beside training, 0.7 ms)
    with _threadpools().limit(limits=1, user_api="blas"):
        _solve_window(L, x, off, parents, frames, pt[frames], pm[frames], rt[frames], rm[frames], columns,
                      soft[frames], stiffness, root_turn, damping)
    q, x = _changed(q_in, L0, x0, L, x, columns.reach)
    return _tensor(q, local_rotations), _tensor(x, root_positions)


def _checked(radius: float, spread: float, stiffness: Sequence[float] | None, joints: int, root_turn: float,
             damping: float) -> np.ndarray | None:
    """meet_constraints' radius, spread, root_turn and damping checked (ValueError), and its stiffness
    as a (J,) array."""
    if radius <= 0:
        raise ValueError(f"radius: must be positive, got {radius}")
    if not root_turn > 0:
        raise ValueError(f"root_turn: must be positive, got {root_turn}")
    if not damping >= DAMPING:
        raise ValueError(f"damping: must be at least {DAMPING}, got {damping}")
    if not spread >= 1:
        raise ValueError(f"spread: must be at least 1, got {spread}")
    if stiffness is None:
        return None
    out = np.asarray(stiffness, dtype=np.float64)
    if out.shape != (joints,) or not (out > 0).all():
        raise ValueError(f"stiffness: {joints} positive numbers, one per joint")
    return out


def _reach(L0: np.ndarray, x0: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...], pt: np.ndarray,
           pm: np.ndarray, rt: np.ndarray, rm: np.ndarray, radius: float, spread: float,
           limits: torch.Tensor | None, apart: bool) -> tuple[np.ndarray, np.ndarray]:
    """(T,) each frame's widening (``_widening``) and span, frames: how far a correction there reaches."""
    # the falloff is 0 from r frames away, so a limit of n frames is a radius of n + 1
    limit = np.broadcast_to((np.inf if limits is None else _np(limits)) + 1, (len(pm),))            # (T,)
    widen = _widening(L0, x0, offsets, parents, pt, pm, rt, rm, radius, spread, limit, apart)       # (T,)
    return widen, np.minimum(radius * widen, limit)


def _widening(L0: np.ndarray, x0: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...], pt: np.ndarray,
              pm: np.ndarray, rt: np.ndarray, rm: np.ndarray, radius: float, spread: float,
              limit: np.ndarray, apart: bool) -> np.ndarray:
    """(T,): how many times wider than RADIUS and ALPHA's the corrections reaching each frame
    spread. A constrained frame's is the cube root of its largest constraint error (m; rotations
    at ROTATION_ROW_SCALE) over SPREAD_SIZE, from 1 to ``spread`` in steps of SPREAD_STEP (a few
    kernels serve every window), and with ``apart`` at most the gap to the nearest other
    constrained frame without a limit of its own, over ``radius``; every frame its correction
    reaches (within its frame's ``limit`` (T,) of frames) takes the largest that reaches it, so the
    rows there (a planted foot's, a small constraint's) spread as wide as the correction they meet."""
    out = np.ones(len(pm))
    frames = np.nonzero((pm | rm).any(-1))[0]
    if spread <= 1 or not len(frames):
        return out
    G, P = forward_kinematics(L0[frames], x0[frames], offsets, parents)
    size = np.where(pm[frames], norm(pt[frames] - P), 0.0)                                     # (F, J)
    turn = norm(matrix_to_axis_angle(rt[frames] @ transpose(G)))
    size = np.maximum(size, np.where(rm[frames], ROTATION_ROW_SCALE * turn, 0.0)).max(-1)      # (F,)
    own = np.clip(np.cbrt(size / SPREAD_SIZE), 1.0, spread)                                    # (F,)
    if apart:  # frames whose corrections have a limit of their own narrow no other (they are the user's)
        others = frames[np.isinf(limit[frames])]
        gap = np.abs(frames[:, None] - others[None, :]).astype(np.float64)                        # (F, O)
        gap = np.where(gap > 0, gap, np.inf).min(1, initial=np.inf)                                # (F,)
        own = np.minimum(own, np.maximum(1.0, gap / radius))
    own = np.round(own / SPREAD_STEP) * SPREAD_STEP
    for w in np.unique(own[own > 1]).tolist():
        at = np.zeros(len(pm), bool)
        at[frames[own == w]] = True
        out[_room(at, np.minimum(radius * w, limit)) > 0] = w   # ascending: the largest wins
    return out


def _changed(q_in: np.ndarray, L0: np.ndarray, x0: np.ndarray, L: np.ndarray, x: np.ndarray,
             idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The solved motion L (T, J, 3, 3), x (T, 3) on the frames ``idx`` the correction reaches, as
    quaternions on the input's (q_in (T, J, 4)) side of the sphere; every entry the solve left alone
    (same matrix as L0, root as x0) keeps the input's bits."""
    q = q_in.copy()
    new_q = matrix_to_quaternion(L[idx])
    new_q = np.where(dot(new_q, q_in[idx])[..., None] < 0, -new_q, new_q)    # the input's hemisphere
    moved = (L[idx] != L0[idx]).any((-1, -2))[..., None]                       # others keep their bits
    q[idx] = np.where(moved, new_q, q_in[idx])
    x_out = x0.copy()
    x_out[idx] = x[idx]
    return q, x_out


def _targets(t: int, nj: int, position_targets, position_mask, rotation_targets,
             rotation_mask) -> tuple[np.ndarray, ...]:
    """meet_constraints' constraints as float64 arrays: position targets (T, J, 3) and mask (T, J),
    rotation targets as matrices (T, J, 3, 3) and mask (T, J); absent ones empty."""
    pm = np.zeros((t, nj), bool) if position_mask is None else _np(position_mask).astype(bool)
    rm = np.zeros((t, nj), bool) if rotation_mask is None else _np(rotation_mask).astype(bool)
    pt = np.zeros((t, nj, 3)) if position_targets is None else _np(position_targets)
    if rotation_targets is None:
        rt = np.broadcast_to(EYE, (t, nj, 3, 3))
    else:
        rt = _np(rotation_targets)
        rt = quaternion_to_matrix(rt) if rt.shape[-1] == 4 else rt
    return pt, pm, rt, rm


def _room(constrained: np.ndarray, span: np.ndarray) -> np.ndarray:
    """(T,): the most any constrained frame u's span (T,) has left at frame t, ``max_u span[u] - |t - u|``
    (one pass each way, not (U, T))."""
    i = np.arange(len(span), dtype=np.float64)
    s = np.where(constrained, span, -np.inf)
    before = np.maximum.accumulate(s + i) - i                              # from frames u <= t
    after = np.maximum.accumulate((s - i)[::-1])[::-1] + i                 # from frames u >= t
    return np.maximum(before, after)


def constraint_errors(local_rotations: torch.Tensor, root_positions: torch.Tensor, offsets: torch.Tensor,
                      parents: Sequence[int], position_targets: torch.Tensor | None = None,
                      position_mask: torch.Tensor | None = None, rotation_targets: torch.Tensor | None = None,
                      rotation_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The distance (m) to each position target and the angle (rad) to each rotation target.

    Args: as :func:`meet_constraints`; local rotations (T, J, 4) quaternions
    or (T, J, 3, 3) matrices.

    Returns:
        position errors (P,) and rotation errors (R,), float64, one per
        masked entry in row-major order of the masks.
    """
    L = _np(local_rotations)
    L = quaternion_to_matrix(L) if L.shape[-1] == 4 else L
    G, P = forward_kinematics(L, _np(root_positions), _np(offsets), tuple(int(p) for p in parents))
    pos = np.zeros(0) if position_mask is None else norm((P - _np(position_targets))[_np(position_mask).astype(bool)])
    if rotation_mask is None:
        return torch.from_numpy(pos), torch.zeros(0, dtype=torch.float64)
    rt = _np(rotation_targets)
    rt = quaternion_to_matrix(rt) if rt.shape[-1] == 4 else rt
    rel = (rt @ transpose(G))[_np(rotation_mask).astype(bool)]
    return torch.from_numpy(pos), torch.from_numpy(norm(matrix_to_axis_angle(rel)))
