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
modify their inputs. Inside they run on float64 NumPy arrays: the arrays are
tiny (tens of frames, ~20 joints), where NumPy's per-call overhead is several
times below torch's, and the whole post-pass has to fit in a few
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
  ``radius`` or more from every constraint stay bit for bit.
- **All constraints at once.** Linearised at the current motion, every
  constraint row (3 per position, 3 per rotation) of every frame is one
  equation in those combinations; their minimum-norm solution, each degree
  of freedom weighed by its stiffness (the root's shift and turn move the
  whole body, so they are stiff), is a dense system with one row per
  constraint row. Gauss-Newton repeats it until every constraint is met to
  1e-7 m and rad. Two nearby constraints share one smooth correction, where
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
  much as they need. A plant in which the foot itself carries a position
  constraint is held where the constraint moves it (the input's foot plus
  the constraint's mean displacement), over the whole plant, so a foot put
  down elsewhere stays put there.
- Last, each rotation constraint is set exactly by the joint's own local
  rotation (what Gauss-Newton left is rounding).
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np
import torch
from threadpoolctl import ThreadpoolController

__all__ = [
    "constraint_errors",
    "falloff",
    "limb_chains",
    "meet_constraints",
]

# weight of the root's shift (per m) and turn (per rad) against any other joint's turn (1): a root
# correction moves every joint, so it is what the solve reaches for last
ROOT_STIFFNESS = 100.0
ROOT_ROTATION_STIFFNESS = 10.0
ROTATION_ROW_SCALE = 0.3        # m per rad: how rotation errors weigh against position errors
# the kernel's size penalty against its jerk: one constraint's correction falls to half about 2
# frames away (on 200 validation windows, OOD: foot skating +30% at 1e-2, +14% at 3e-2 and 1e-1,
# constraint L2P 8.4, 7.5 and 7.3 mm; in distribution +3.1%, +2.2% and +2.4%)
ALPHA = 3e-2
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
DAMPING = 1e-9                  # added to the system's diagonal: rows that depend on the same joints
MAX_STEP = 0.5                  # rad: the largest joint turn of one Gauss-Newton step
ITERATIONS = 20                 # at most this many steps ...
POSITION_TOLERANCE = 1e-7       # ... they stop once every constraint is met to this (m) ...
ROTATION_TOLERANCE = 1e-7       # ... and this (rad)


# ---- small rotation helpers (NumPy, float64) --------------------------------

def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy().astype(np.float64, copy=False) if isinstance(x, torch.Tensor) else np.asarray(x, np.float64)


def _tensor(x: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x)).to(dtype=like.dtype, device=like.device)


def _T(m: np.ndarray) -> np.ndarray:
    return np.swapaxes(m, -1, -2)


def _mv(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return (m @ v[..., None])[..., 0]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(-1)


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt((v * v).sum(-1))


_EYE = np.eye(3)
_EYE.flags.writeable = False


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) with skew(v) @ u == cross(v, u)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _exp(v: np.ndarray) -> np.ndarray:
    """Axis-angle (..., 3) -> rotation matrices (..., 3, 3) (Rodrigues; Taylor series near 0)."""
    t2 = (v * v).sum(-1)[..., None, None]
    t = np.sqrt(t2)
    small = t < 1e-4
    safe = np.where(small, 1.0, t)
    a = np.where(small, 1 - t2 / 6, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(safe)) / (safe * safe))
    k = _skew(v)
    return _EYE + a * k + b * (k @ k)


def _quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) (w, x, y, z), w >= 0 (Shepperd)."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    cand = np.stack([
        np.stack([1 + m00 + m11 + m22, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
        np.stack([R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 1, 0] + R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0]], -1),
        np.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] + R[..., 0, 1], 1 - m00 + m11 - m22, R[..., 2, 1] + R[..., 1, 2]], -1),
        np.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 2, 1] + R[..., 1, 2], 1 - m00 - m11 + m22], -1),
    ], -2)                                                                  # (..., 4, 4): row k is 4 q_k q
    k = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1).argmax(-1)
    q = np.take_along_axis(cand, k[..., None, None], -2)[..., 0, :]
    q = q / _norm(q)[..., None]
    return np.where(q[..., :1] < 0, -q, q)


def _log(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi].

    From the skew part and the trace (cheap, exact near 0); through the
    quaternion when some angle is near pi.
    """
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s2 = _norm(v)                                   # 2 sin(angle)
    c2 = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1   # 2 cos(angle)
    if (c2 > -1.9).all():                           # every angle below ~2.69 rad
        angle = np.arctan2(s2, c2)
        scale = np.where(s2 < 1e-12, 0.5, angle / np.maximum(s2, 1e-300))
        return v * scale[..., None]
    q = _quat(R)
    s = _norm(q[..., 1:])
    angle = 2 * np.arctan2(s, q[..., 0])
    scale = np.where(s < 1e-12, 2 / np.maximum(q[..., 0], 1e-12), angle / np.maximum(s, 1e-300))
    return q[..., 1:] * scale[..., None]


def _matrix(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) (normalised first) -> rotation matrices (..., 3, 3)."""
    q = q / _norm(q)[..., None]
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(q.shape[:-1] + (3, 3))


# ---- skeleton helpers --------------------------------------------------------

@functools.lru_cache(maxsize=16)
def _levels(parents: tuple[int, ...]) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Joints grouped by depth, root excluded: ((joints, their parents), ...)."""
    depth = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    out = []
    for d in range(1, max(depth) + 1):
        js = np.array([j for j in range(len(parents)) if depth[j] == d])
        out.append((js, np.array([parents[j] for j in js])))
    return tuple(out)


@functools.lru_cache(maxsize=16)
def _ancestry(parents: tuple[int, ...]) -> np.ndarray:
    """(J, J) bool: entry (j, a) is True when a is j or one of j's ancestors."""
    anc = np.zeros((len(parents), len(parents)), dtype=bool)
    for j, p in enumerate(parents):
        if p >= 0:
            anc[j] = anc[p]
        anc[j, j] = True
    return anc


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


def _fk(L: np.ndarray, x: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...]):
    """Forward kinematics one depth level at a time: (..., J, 3, 3), (..., 3) -> globals, positions."""
    G = L.copy()
    P = np.empty(L.shape[:-1])
    P[..., 0, :] = x
    for js, ps in _levels(parents):
        gp = G[..., ps, :, :]
        G[..., js, :, :] = gp @ L[..., js, :, :]
        P[..., js, :] = P[..., ps, :] + _mv(gp, offsets[js])
    return G, P


def _globals(L: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    G = L.copy()
    for js, ps in _levels(parents):
        G[..., js, :, :] = G[..., ps, :, :] @ L[..., js, :, :]
    return G


def _locals(G: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    L = G.copy()
    for js, ps in _levels(parents):
        L[..., js, :, :] = _T(G[..., ps, :, :]) @ G[..., js, :, :]
    return L


# ---- temporal falloff --------------------------------------------------------

def _gaps(frames: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances (F,) from each of ``frames`` (F,) to the nearest of ``stops`` (S,) before it and
    after it, inf where there is none."""
    gap = frames[:, None] - stops[None, :]                                     # (F, S): > 0, the stop is before
    before = np.where(gap > 0, gap, np.inf).min(1, initial=np.inf)
    after = np.where(gap < 0, -gap, np.inf).min(1, initial=np.inf)
    return before, after


def _raised_cosine(frames: np.ndarray, length: int, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Weights (F, T): 1 at each of ``frames``, 0 from ``before`` / ``after`` (F,) frames away."""
    d = np.arange(length, dtype=np.float64)[None, :] - frames[:, None]         # (F, T)
    r = np.where(d < 0, before[:, None], after[:, None])                       # (F, T)
    return np.where(np.abs(d) < r, 0.5 * (1 + np.cos(math.pi * d / np.maximum(r, 1e-300))), 0.0)


def _falloff(frames: Sequence[int], length: int, radius, stops: Sequence[int] = ()) -> np.ndarray:
    frames = np.asarray(frames, dtype=np.float64)
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), frames.shape)
    before, after = _gaps(frames, np.asarray(stops, dtype=np.float64))
    return _raised_cosine(frames, length, np.minimum(before, radius), np.minimum(after, radius))


def falloff(frames: Sequence[int], length: int, radius, stops: Sequence[int] = ()) -> torch.Tensor:
    """Raised-cosine weights (F, T), float64, spreading a correction at each of ``frames`` over its neighbours.
    ``radius`` is one number or one per frame (F,).

    The weight of frame t for a correction at frame f is
    ``0.5 * (1 + cos(pi * (t - f) / r))`` for ``|t - f| < r`` and 0 beyond,
    where r, on each side, is ``radius`` or the distance to the nearest of
    ``stops`` on that side (keyframes, which must not move), whichever is
    smaller: 1 at f, 0 at every stop and ``radius`` frames away and farther,
    with zero slope at both ends (no pop).
    """
    return torch.from_numpy(_falloff(frames, length, radius, stops))


# ---- the window solve --------------------------------------------------------

@functools.cache
def _threadpools() -> ThreadpoolController:
    return ThreadpoolController()


@functools.lru_cache(maxsize=64)
def _smooth_kernel(length: int, keys: tuple[int, ...]) -> np.ndarray:
    """(T, T): the inverse of D3' D3 + ALPHA I over the frames that are not keyframes (zero rows and
    columns at keyframes); column f is the least-jerk correction of unit size at f."""
    free = np.setdiff1d(np.arange(length), keys)
    d3 = np.diff(np.eye(length), 3, axis=0)
    q = d3.T @ d3 + ALPHA * np.eye(length)
    k = np.zeros((length, length))
    k[np.ix_(free, free)] = np.linalg.inv(q[np.ix_(free, free)])
    k.flags.writeable = False
    return k


def _columns(frames: np.ndarray, length: int, keys: Sequence[int], spans: np.ndarray) -> np.ndarray:
    """(F, T): the correction of each constrained frame over the window, 1 at its frame and 0 from
    ``spans`` (F,) frames away (see the module docstring)."""
    k = _smooth_kernel(length, tuple(keys))[:, frames].T                     # (F, T)
    k = k / k[np.arange(len(frames)), frames][:, None]
    return k * _falloff(frames, length, spans)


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


def _solve_window(L, x, offsets, parents, frames, pt, pm, rt, rm, columns, softness) -> None:
    """Gauss-Newton on the whole window (module docstring); L (T, J, 3, 3) and x (T, 3) change in place.

    frames (F,): the constrained frames; pt (F, J, 3), pm (F, J), rt (F, J, 3, 3), rm (F, J) their
    constraints; columns (F, T) the kernel columns; softness (F, J): diagonal added to each
    position row (0: hard)."""
    nj = len(parents)
    strict = _ancestry(parents) & ~np.eye(nj, dtype=bool)                   # (J, J): [j, a] a above j
    pf, pj = np.nonzero(pm)                                                  # position rows (frame, joint)
    rf, rj = np.nonzero(rm)
    need = strict[pj].any(0)
    need[rj] = True
    dofs = np.nonzero(need)[0]
    nd, cp, cr = len(dofs), len(pf), len(rf)
    col = np.zeros(nj, dtype=int)
    col[dofs] = np.arange(nd)
    stiff = np.ones(3 * nd + 3)
    stiff[3 * nd:] = ROOT_STIFFNESS
    if nd and dofs[0] == 0:
        stiff[:3] = ROOT_ROTATION_STIFFNESS
    row_frame = np.concatenate([np.repeat(pf, 3), np.repeat(rf, 3)])          # (R,)
    n = len(row_frame)
    couple = columns[:, frames][row_frame][:, row_frame].T                   # (R, R): [a, b] k_b at a's frame
    diag = np.full(n, DAMPING)
    diag[:3 * cp] += np.repeat(softness[pf, pj], 3)
    jac = np.zeros((n, 3 * nd + 3))
    jac[:3 * cp, 3 * nd:] = np.tile(_EYE, (cp, 1))
    rot_cols = (3 * col[rj][:, None] + np.arange(3)).reshape(-1)
    jac[3 * cp + np.arange(3 * cr), rot_cols] = ROTATION_ROW_SCALE
    above = strict[pj][:, dofs]                                              # (cp, nd)
    child = _path_child(parents)[pj][:, dofs]                                # (cp, nd)
    changed = np.nonzero(need | need[np.maximum(parents, 0)])[0]             # turned, or a turned joint's child
    reach = np.nonzero((columns > 0).any(0))[0]
    spread = columns[:, reach].T                                             # (n_reach, F)
    hard = softness[pf, pj] == 0                                             # (cp,): soft rows only shape the correction
    shared = np.bincount(row_frame, minlength=len(frames))[pf] > 3           # (cp,) more than one row in its frame
    for step in range(ITERATIONS):
        G, P = _fk(L[frames], x[frames], offsets, parents)
        e_pos = pt[pf, pj] - P[pf, pj]                                       # (cp, 3)
        e_rot = _log(rt[rf, rj] @ _T(G[rf, rj]))                             # (cr, 3)
        if step == 1 and not hard.all():
            # soft rows have had their say: they hold where the first step balanced them, or each
            # later step would give way a little more, as many times as the hard rows take to converge
            pt = pt.copy()
            pt[pf[~hard], pj[~hard]] = P[pf[~hard], pj[~hard]]
            e_pos[~hard] = 0.0
            diag[:3 * cp] = DAMPING
            hard[:] = True
        if (_norm(e_pos[hard]) < POSITION_TOLERANCE).all() and (_norm(e_rot) < ROTATION_TOLERANCE).all():
            break
        if step == STALL_STEP:
            # constraints that share a frame and are still far off contradict each other (a chest
            # turned one way, the head and a shoulder on it moved another): they are met in the
            # least-squares sense, or their ever larger steps would stall every other frame's solve
            stuck = hard & shared & (_norm(e_pos) > STALL_DISTANCE)
            give = np.isin(pf, pf[stuck]) & hard
            hard = hard & ~give
            diag[:3 * cp] += np.repeat(np.where(give, GIVE, 0.0), 3)
        # a turn w of dof a moves joint j by w x (bone of a towards j)
        bone = (P[pf[:, None], child] - P[pf[:, None], dofs[None]]) * above[..., None]   # (cp, nd, 3)
        jac[:3 * cp, :3 * nd] = (-_skew(bone)).transpose(0, 2, 1, 3).reshape(3 * cp, 3 * nd)
        weighted = jac / stiff                                               # (R, D)
        system = (weighted @ jac.T) * couple
        system[np.arange(n), np.arange(n)] += diag
        lam = np.linalg.solve(system, np.concatenate([e_pos.reshape(-1), ROTATION_ROW_SCALE * e_rot.reshape(-1)]))
        per_frame = np.zeros((len(frames), 3 * nd + 3))
        np.add.at(per_frame, row_frame, weighted * lam[:, None])
        delta = spread @ per_frame                                           # (n_reach, D)
        turn = delta[:, :3 * nd].reshape(-1, nd, 3)
        scale = min(1.0, MAX_STEP / max(float(_norm(turn).max(initial=0.0)), 1e-300))
        G = _globals(L[reach], parents)
        G[:, dofs] = _exp(turn * scale) @ G[:, dofs]
        L[np.ix_(reach, changed)] = _locals(G, parents)[:, changed]          # the others keep their bits
        x[reach] += delta[:, 3 * nd:] * scale
    # rotation constraints exactly, by each joint's own local rotation (parents first)
    for j in np.unique(rj):
        G = _globals(L[frames], parents)
        gp = G[:, parents[j]] if parents[j] >= 0 else _EYE
        L[frames, j] = np.where(rm[:, j, None, None], _T(gp) @ rt[:, j], L[frames, j])


@functools.lru_cache(maxsize=16)
def _bones_between(parents: tuple[int, ...]) -> np.ndarray:
    """(J, J, J) bool: entry (i, k, b) is True when the bone from b's parent to b lies on the way from i to k."""
    anc = _ancestry(parents)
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
    lengths = _norm(offsets)                                                 # (J,) the bone to each joint's parent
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
                n = float(_norm(d))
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
    a plant in which the foot carries a position constraint is held where the constraint moves it,
    and with ``whole`` over all its frames, unless it holds one of ``keys``."""
    t, nj = planted.shape
    targets, mask, soft = np.zeros((t, nj, 3)), np.zeros((t, nj), bool), np.zeros((t, nj))
    chains = limb_chains(parents)
    below = _ancestry(parents)                     # (J, J): [k, j] true when j is k or an ancestor of k
    p0 = None
    for end in np.nonzero(planted.any(0))[0]:
        if end not in chains:
            continue
        p0 = _fk(L0, x0, offsets, parents)[1] if p0 is None else p0
        held = ((pm | rm) & below[:, chains[end][0]][None]).any(1)          # (T,) the limb carries a constraint
        run = np.cumsum(np.diff(planted[:, end].astype(int), prepend=0) == 1) * planted[:, end]   # (T,) 0: not planted
        for r in np.unique(run[run > 0]):
            pinned = (run == r) & pm[:, end]
            shift = (pt[pinned, end] - p0[pinned, end]).mean(0) if pinned.any() else np.zeros(3)
            along = pinned.any() and whole and not (run[list(keys)] == r).any()
            rows = (run == r) & (True if along else near) & ~held
            targets[rows, end] = p0[rows, end] + shift
            mask[rows, end] = True
            soft[rows, end] = PLANT_SOFTNESS
    return targets, mask, soft


# ---- the post-pass -----------------------------------------------------------

def meet_constraints(local_rotations: torch.Tensor, root_positions: torch.Tensor, offsets: torch.Tensor,
                     parents: Sequence[int], position_targets: torch.Tensor | None = None,
                     position_mask: torch.Tensor | None = None, rotation_targets: torch.Tensor | None = None,
                     rotation_mask: torch.Tensor | None = None, keyframes: Sequence[int] = (),
                     radius: float = 6.0, planted: torch.Tensor | None = None,
                     limits: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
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
            frames ``radius`` or more away from every constrained frame are
            returned unchanged, bit for bit.
        planted: (T, J) bool, limb ends (feet) in contact: held where the
            input has them while the rest is corrected (module docstring).
        limits: (T,) areas of influence, frames (inf: none): a correction at a
            frame f changes no frame farther than limits[f] from f.

    Returns:
        local rotations (T, J, 4) and root positions (T, 3), new tensors of
        the inputs' dtype and device. Frames no correction reaches
        (keyframes among them) are bit-for-bit the inputs; every constrained
        entry meets its target to rounding, unless the targets contradict
        each other (a hand and its elbow moved apart by more than the
        forearm's length): then positions in the least-squares sense and
        rotations exactly.
    """
    if radius <= 0:
        raise ValueError(f"radius: must be positive, got {radius}")
    parents = tuple(int(p) for p in parents)
    q_in = _np(local_rotations)
    t, nj = q_in.shape[:2]
    pm = np.zeros((t, nj), bool) if position_mask is None else _np(position_mask).astype(bool)
    rm = np.zeros((t, nj), bool) if rotation_mask is None else _np(rotation_mask).astype(bool)
    pt = np.zeros((t, nj, 3)) if position_targets is None else _np(position_targets)
    if rotation_targets is None:
        rt = np.broadcast_to(_EYE, (t, nj, 3, 3))
    else:
        rt = _np(rotation_targets)
        rt = _matrix(rt) if rt.shape[-1] == 4 else rt
    pt = _reachable(pt, pm, _np(offsets), parents)
    constrained = (pm | rm).any(-1)
    keys = sorted({int(k) % t for k in keyframes})
    if any(constrained[k] for k in keys):
        raise ValueError("keyframes: a keyframe frame carries a constraint; a keyframe is met already")
    if not constrained.any():
        return local_rotations.clone(), root_positions.clone()
    off = _np(offsets)
    L0 = _matrix(q_in)
    x0 = _np(root_positions)
    # the falloff is 0 from r frames away, so a limit of n frames is a radius of n + 1
    span = np.minimum(float(radius), (np.inf if limits is None else _np(limits)) + 1) * np.ones(t)   # (T,)
    user = np.nonzero(constrained)[0]
    # how far the constraints' corrections reach: a planted foot's row spreads no farther
    room = (span[user, None] - np.abs(np.arange(t)[None, :] - user[:, None])).max(0)   # (T,)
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
    columns = _columns(frames, t, keys, spans)
    L, x = L0.copy(), x0.copy()
    # the systems are a few hundred rows: BLAS threads only wait on each other (a 200-row solve took
    # 38 ms with them while training ran on the other cores, 0.7 ms on one thread)
    with _threadpools().limit(limits=1, user_api="blas"):
        _solve_window(L, x, off, parents, frames, pt[frames], pm[frames], rt[frames], rm[frames], columns,
                      soft[frames])
    idx = np.nonzero((columns > 0).any(0))[0]
    q = q_in.copy()
    new_q = _quat(L[idx])
    new_q = np.where(_dot(new_q, q_in[idx])[..., None] < 0, -new_q, new_q)    # the input's hemisphere
    moved = (L[idx] != L0[idx]).any((-1, -2))[..., None]                       # others keep their bits
    q[idx] = np.where(moved, new_q, q_in[idx])
    x_out = x0.copy()
    x_out[idx] = x[idx]
    return _tensor(q, local_rotations), _tensor(x_out, root_positions)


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
    L = _matrix(L) if L.shape[-1] == 4 else L
    G, P = _fk(L, _np(root_positions), _np(offsets), tuple(int(p) for p in parents))
    pos = np.zeros(0) if position_mask is None else _norm((P - _np(position_targets))[_np(position_mask).astype(bool)])
    if rotation_mask is None:
        return torch.from_numpy(pos), torch.zeros(0, dtype=torch.float64)
    rt = _np(rotation_targets)
    rt = _matrix(rt) if rt.shape[-1] == 4 else rt
    rel = (rt @ _T(G))[_np(rotation_mask).astype(bool)]
    return torch.from_numpy(pos), torch.from_numpy(_norm(_log(rel)))
