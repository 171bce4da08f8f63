"""Exact constraints: a post-pass that makes a generated motion meet its constraints.

The network meets position and rotation constraints only approximately
(SKEL-Betweener, section 6). The functions here change the local rotations
and the root translation of a motion so that every position constraint and
every rotation constraint holds to rounding, keyframes stay bit for bit, and
the change fades in and out smoothly in time.

Conventions are those of ``rotations.py`` and ``kinematics.py``: Y up,
meters, quaternions (w, x, y, z), rotation matrices act on column vectors,
arrays are ``(..., T, J, C)``, joints are in topological order
(``parents[i] < i``). The public functions take and return torch tensors
(float64 recommended; the result has the input's dtype and device) and never
modify their inputs. Inside they run on float64 NumPy arrays: the arrays are
tiny (tens of frames, ~20 joints), where NumPy's per-call overhead is several
times below torch's, and the whole post-pass has to fit in a few
milliseconds.

How a motion is corrected (:func:`meet_constraints`):

1. Pose solve (:func:`solve_poses`), batched over the constrained frames.
   A position constraint on a limb end (a joint whose parent and grandparent
   each have a single child: Hand, Foot, Toes, LowerArm on the bundled
   skeleton, see :func:`limb_chains`) is met by analytic two-bone IK
   (:func:`two_bone_ik`): the knee bends in the chain's own plane, the chain
   swings so that its new plane is the one through the target nearest the
   network's, the end keeps its global orientation, and an unreachable
   target is met as closely as the bones allow (fully extended toward it).
   Then a few weighted, damped Gauss-Newton steps over the rotations of every
   ancestor of a constrained joint and the root translation meet whatever is
   left (head, spine, hips, unreachable limbs, several constraints in one
   frame) together with the rotation constraints. The root is stiff (the body
   moves only when limbs and spine cannot reach); a rotation-constrained
   joint's own rotation is cheap (its orientation is met by itself, not by
   its ancestors); a joint that the constraints of nearby frames also depend
   on is stiffer (``BUSY_STIFFNESS``), since its correction cannot spread
   past them. Then every joint that no constraint of its frame depends
   on (neither constrained by rotation nor an ancestor of a constrained
   joint) keeps its orientation in the world: a spine turned to put a
   shoulder on its target would otherwise swing the arm and its hand, and
   hips turned for the spine would swing the legs (mean jerk 1.96 -> 1.84,
   foot skating 0.55 -> 0.51 cm/frame on 100 validation windows). Last, each
   rotation constraint is set exactly by the joint's own local rotation,
   which does not move the joint.
2. Temporal falloff (:func:`falloff`). The correction at a constrained frame,
   a left delta ``exp(a) @ L`` of each local rotation (axis-angle ``a`` in the
   parent's frame) plus a root offset, is spread over the neighbouring frames
   with a raised-cosine weight: 1 at the frame, 0 at ``radius`` frames or at
   the nearest keyframe, whichever is nearer, with zero slope at both ends.
   Where the falloffs of nearby constraints overlap, their deltas are summed
   per joint and divided by how many of them move that joint (weighted by
   size), so two constraints that want the same change do not double it.
   This is done ``passes`` times, each solving the residual on the motion as
   corrected so far. A last pass solves the remaining residual at every
   constrained frame and spreads it per degree of freedom (each joint's
   rotation, the root translation), stopping at the other constrained frames
   whose constraints depend on that degree of freedom (the constrained
   joints, their ancestors, the root for positions): every constraint keeps
   exactly its own solve, so all are exact at once, while a correction passes
   frames it cannot disturb (a hand's goes on through frames where only a foot
   is constrained), which keeps the motion smoother than stopping at every
   constrained frame (mean jerk 2.35 against 2.70 cm/frame^3 on 50
   validation windows, 5% constraints).
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np
import torch

__all__ = [
    "constraint_errors",
    "falloff",
    "limb_chains",
    "meet_constraints",
    "solve_poses",
    "two_bone_ik",
]

# weight of the root's rotation (per rad) and translation (per m): a root correction moves every
# joint, so frame-to-frame differences in it show as jitter of the whole body (at 10 the post-pass
# doubled the hips' mean jerk; at 100 the in-distribution jerk fell 1.84 -> 1.67 cm/frame^3)
ROOT_STIFFNESS = 100.0
JOINT_STIFFNESS = 1.0           # weight of any other joint's rotation
OWN_ROTATION_STIFFNESS = 0.01   # weight of a rotation-constrained joint's own rotation
ROTATION_ROW_SCALE = 0.3        # m per rad: how rotation errors weigh against position errors
# how much a degree of freedom stiffens, at a frame, per nearby frame whose constraints depend on
# it (weighted by closeness, raised-cosine radius): it cannot spread its correction there, so a
# frame-by-frame solve on it is a frame-by-frame jitter; at 3, the solve leans on freer joints
# (the neck for a head, not the chest) and the mean jerk with exact fell 1.59 -> 1.43 cm/frame^3
BUSY_STIFFNESS = 3.0
DAMPING = 1e-6                  # Levenberg-Marquardt damping, times the stiffness
MAX_STEP = 0.5                  # rad: the largest joint turn of one least-squares step
POSITION_TOLERANCE = 1e-7       # m: the least-squares steps stop below this ...
ROTATION_TOLERANCE = 1e-7       # rad: ... and this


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


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(_norm(v), 1e-300)[..., None]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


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


def _perpendicular(v: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each (..., 3)."""
    e = np.zeros_like(v)
    np.put_along_axis(e, np.abs(v).argmin(-1)[..., None], 1.0, -1)
    return _unit(_cross(v, e))


def _turn(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation (..., 3, 3) turning direction u onto direction v (both (..., 3))."""
    u, v = _unit(u), _unit(v)
    axis = _cross(u, v)
    s = _norm(axis)
    angle = np.arctan2(s, _dot(u, v))
    axis = np.where((s > 1e-12)[..., None], axis / np.maximum(s, 1e-300)[..., None], _perpendicular(u))
    return _exp(axis * angle[..., None])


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


# ---- two-bone IK -------------------------------------------------------------

def _two_bone(a, b, c, target):
    x, y = a - b, c - b
    l1, l2 = _norm(x), _norm(y)
    dt = _norm(target - a)
    m = _cross(x, y)
    mn = _norm(m)
    straight = mn <= 1e-9 * l1 * l2
    m = np.where(straight[..., None], _perpendicular(x), m / np.maximum(mn, 1e-300)[..., None])
    beta = np.arctan2(mn, _dot(x, y))
    cos_new = np.clip((l1 * l1 + l2 * l2 - dt * dt) / np.maximum(2 * l1 * l2, 1e-300), -1.0, 1.0)
    rot_b = _exp(m * (np.arccos(cos_new) - beta)[..., None])
    e1 = _unit(b + _mv(rot_b, y) - a)
    u = target - a
    un = _norm(u)
    f1 = np.where((un > 1e-12)[..., None], u / np.maximum(un, 1e-300)[..., None], e1)
    n = m - _dot(m, f1)[..., None] * f1          # the chain's plane normal, made perpendicular to the new axis
    nn = _norm(n)
    f2 = n / np.maximum(nn, 1e-300)[..., None]
    e2 = _unit(m - _dot(m, e1)[..., None] * e1)  # m is perpendicular to e1 but for rounding
    E = np.stack([e1, e2, _cross(e1, e2)], -1)
    F = np.stack([f1, f2, _cross(f1, f2)], -1)
    rot_a = np.where((nn > 1e-6)[..., None, None], F @ _T(E), _turn(e1, f1))
    return rot_a, rot_b


def two_bone_ik(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor,
                target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Analytic two-bone IK: the global turns at a and b that bring the chain end c onto target.

    Args:
        a, b, c: (..., 3) global positions of the chain's root ("hip"),
            middle ("knee") and end ("foot").
        target: (..., 3) where c should go.

    Returns:
        rot_a, rot_b: (..., 3, 3) global rotations. Turning the bone b -> c
        about b by rot_b, then the whole chain about a by rot_a, puts c on the
        target. The knee bends in the chain's own plane (about its normal
        ``(a - b) x (c - b)``; any normal for a straight chain), and the chain
        swings so that its new plane is, of the planes through a and the
        target, the one whose normal is nearest the old one: the knee keeps
        pointing where it did. A target nearer than |ab - bc| or farther than
        |ab| + |bc| is met as closely as the bones allow (fully folded or
        fully extended toward it).
    """
    rot_a, rot_b = _two_bone(_np(a), _np(b), _np(c), _np(target))
    return _tensor(rot_a, a), _tensor(rot_b, a)


# ---- per-frame solve ---------------------------------------------------------

def _solve(L, x, offsets, parents, pt, pm, rt, rm, iterations=12, busy=None):
    """solve_poses on float64 arrays; L (F, J, 3, 3) and x (F, 3) are changed in place and returned.
    ``busy`` (F, J + 1) scales each frame's stiffness of each joint's rotation and of the root
    translation (last column) by 1 + BUSY_STIFFNESS x busy."""
    nj = len(parents)
    anc = _ancestry(parents)
    pos_joints = np.nonzero(pm.any(0))[0].tolist()
    rot_joints = np.nonzero(rm.any(0))[0].tolist()
    if not pos_joints and not rot_joints:
        return L, x
    f = L.shape[0]
    eye = np.broadcast_to(_EYE, (f, 3, 3))
    G0 = _globals(L, parents)

    # 1. two-bone IK on limb ends whose chains do not overlap
    chains = limb_chains(parents)
    todo, used = [], []
    for j in pos_joints:
        if j in chains and not any(anc[chains[j][0], u] or anc[u, chains[j][0]] for u in used):
            used.append(chains[j][0])
            todo.append((j,) + chains[j])
    if todo:
        G, P = _fk(L, x, offsets, parents)
        for j, g, p in todo:
            mask = pm[:, j, None, None]
            rot_a, rot_b = _two_bone(P[:, g], P[:, p], P[:, j], pt[:, j])
            gpar = G[:, parents[g]] if parents[g] >= 0 else eye
            new_g = rot_a @ G[:, g]
            new_p = rot_a @ rot_b @ G[:, p]
            L[:, g] = np.where(mask, _T(gpar) @ new_g, L[:, g])
            L[:, p] = np.where(mask, _T(new_g) @ new_p, L[:, p])
            L[:, j] = np.where(mask, _T(new_p) @ G[:, j], L[:, j])    # the end keeps its orientation

    # 2. weighted damped least squares over the ancestors' rotations and the root translation
    # a rotation row depends on the joint's own rotation only here: ancestors that turn it are put
    # right by the next step, and a rotation constraint alone leaves the ancestors as they are
    pj, rj = np.array(pos_joints, dtype=int), np.array(rot_joints, dtype=int)
    wanted = (anc[pj] & ~np.eye(nj, dtype=bool)[pj]).any(0)
    wanted[rj] = True
    dofs = np.nonzero(wanted)[0]
    cp, cr, nd = len(pj), len(rj), len(dofs)
    a_pos = anc[pj][:, dofs] & (pj[:, None] != dofs[None, :])                # (cp, nd)
    a_rot = (rj[:, None] == dofs[None, :]).astype(np.float64)                 # (cr, nd)
    stiff = np.full((f, nd + 1), JOINT_STIFFNESS)
    stiff[:, nd] = ROOT_STIFFNESS
    if dofs[0] == 0:
        stiff[:, 0] = ROOT_STIFFNESS
    stiff[:, :nd] = np.where(rm[:, dofs], OWN_ROTATION_STIFFNESS, stiff[:, :nd])
    if busy is not None:
        stiff *= 1.0 + BUSY_STIFFNESS * busy[:, np.append(dofs, nj)]
    diag = np.repeat(stiff, 3, axis=1) * DAMPING                              # (F, 3 nd + 3)
    w = np.concatenate([np.repeat(pm[:, pj], 3, axis=1), np.repeat(rm[:, rj], 3, axis=1)], 1).astype(np.float64)
    jac = np.zeros((f, 3 * (cp + cr), 3 * nd + 3))
    jac[:, :3 * cp, 3 * nd:] = np.tile(_EYE, (cp, 1))
    jac[:, 3 * cp:, :3 * nd] = np.kron(a_rot, _EYE) * ROTATION_ROW_SCALE
    t_pos, t_rot = pt[:, pj], rt[:, rj]
    par_d = np.array([max(parents[d], 0) for d in dofs])
    root_d = np.array([parents[d] < 0 for d in dofs])
    mask_p, mask_r = pm[:, pj, None], rm[:, rj, None]
    ii = np.arange(3 * nd + 3)
    for _ in range(iterations if cp else 0):
        G, P = _fk(L, x, offsets, parents)
        e_pos = (t_pos - P[:, pj]) * mask_p                                   # (F, cp, 3)
        e_rot = _log(t_rot @ _T(G[:, rj])) * mask_r if cr else np.zeros((f, 0, 3))
        active = _norm(e_pos).max(-1) >= POSITION_TOLERANCE                      # (F,) frames still off
        if cr:
            active |= _norm(e_rot).max(-1) >= ROTATION_TOLERANCE
        if not active.any():
            break
        if cp:
            r = P[:, pj, None, :] - P[:, None, dofs, :]                       # (F, cp, nd, 3)
            jp = -_skew(r) * a_pos[None, :, :, None, None]                    # (F, cp, nd, 3, 3)
            jac[:, :3 * cp, :3 * nd] = jp.transpose(0, 1, 3, 2, 4).reshape(f, 3 * cp, 3 * nd)
        err = np.concatenate([e_pos.reshape(f, -1), e_rot.reshape(f, -1) * ROTATION_ROW_SCALE], 1)
        jw = _T(jac) * w[:, None, :]
        lhs = jw @ jac
        lhs[:, ii, ii] += diag
        step = np.linalg.solve(lhs, jw @ err[..., None])[..., 0]
        omega = step[:, :3 * nd].reshape(f, nd, 3)
        scale = np.minimum(MAX_STEP / np.maximum(_norm(omega).max(-1), 1e-300), 1.0)[:, None]
        x = np.where(active[:, None], x + step[:, 3 * nd:] * scale, x)
        gpar = np.where(root_d[None, :, None, None], _EYE, G[:, par_d])
        L[:, dofs] = np.where(active[:, None, None, None], _T(gpar) @ _exp(omega * scale[..., None]) @ G[:, dofs],
                              L[:, dofs])                                       # frames met keep their bits

    # 3. what no constraint of its frame depends on keeps its orientation in the world: a spine
    # turned to put a shoulder on its target would otherwise swing the arm and its hand with it
    strict = anc & ~np.eye(nj, dtype=bool)                                   # (J, J): [j, a] a above j
    involved = (pm[:, :, None] & strict[None]).any(1) | rm                    # (F, J)
    par = np.array([max(q, 0) for q in parents])
    boundary = ~involved & involved[:, par]
    boundary[:, 0] = False
    if boundary.any():
        G = _globals(L, parents)
        for j in np.nonzero(boundary.any(0))[0]:
            L[:, j] = np.where(boundary[:, j, None, None], _T(G[:, parents[j]]) @ G0[:, j], L[:, j])

    # 4. rotation constraints exactly, by each joint's own local rotation (parents first)
    for j in rot_joints:
        G = _globals(L, parents)
        gp = G[:, parents[j]] if parents[j] >= 0 else eye
        L[:, j] = np.where(rm[:, j, None, None], _T(gp) @ rt[:, j], L[:, j])
    return L, x


def solve_poses(local_rotations: torch.Tensor, root_positions: torch.Tensor, offsets: torch.Tensor,
                parents: Sequence[int], position_targets: torch.Tensor, position_mask: torch.Tensor,
                rotation_targets: torch.Tensor, rotation_mask: torch.Tensor,
                iterations: int = 12) -> tuple[torch.Tensor, torch.Tensor]:
    """Poses that meet their constraints exactly, each changed little (see the module docstring).

    Args:
        local_rotations: (F, J, 3, 3) local rotation matrices of F independent poses.
        root_positions: (F, 3) root positions.
        offsets: (J, 3) bone offsets; parents: J ints, topological order.
        position_targets: (F, J, 3) global positions, used where position_mask (F, J) is True.
        rotation_targets: (F, J, 3, 3) global orientations, used where rotation_mask (F, J) is True.
        iterations: at most this many least-squares steps (they stop once
            every constraint is met to 1e-7 m and 1e-7 rad).

    Returns:
        local rotations (F, J, 3, 3) and root positions (F, 3). Joints that
        are neither constrained nor an ancestor of a constrained joint keep
        their local rotations. Constraints no pose can meet together (a
        rotation and a position that contradict each other) are met in the
        least-squares sense, and then the rotations exactly.
    """
    parents = tuple(int(p) for p in parents)
    L, x = _solve(_np(local_rotations).copy(), _np(root_positions).copy(), _np(offsets), parents,
                  _np(position_targets), _np(position_mask).astype(bool), _np(rotation_targets),
                  _np(rotation_mask).astype(bool), iterations)
    return _tensor(L, local_rotations), _tensor(x, root_positions)


# ---- temporal falloff --------------------------------------------------------

def _gaps(frames: np.ndarray, stops: np.ndarray, lock: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distances (F, K) from each of ``frames`` (F,) to the nearest of ``stops`` (S,) before it and
    after it, inf where there is none; with ``lock`` (S, K) stop s counts for column k only where
    lock[s, k] (K = 1 without)."""
    gap = (frames[:, None] - stops[None, :])[..., None]                        # (F, S, 1): > 0, the stop is before
    on = (np.ones((len(stops), 1), bool) if lock is None else lock)[None]      # (1, S, K)
    before = np.where((gap > 0) & on, gap, np.inf).min(1, initial=np.inf)
    after = np.where((gap < 0) & on, -gap, np.inf).min(1, initial=np.inf)
    return before, after


def _raised_cosine(frames: np.ndarray, length: int, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Weights (F, T, K): 1 at each of ``frames``, 0 from ``before`` / ``after`` (F, K) frames away."""
    d = (np.arange(length, dtype=np.float64)[None, :] - frames[:, None])[..., None]  # (F, T, 1)
    r = np.where(d < 0, before[:, None], after[:, None])                       # (F, T, K)
    return np.where(np.abs(d) < r, 0.5 * (1 + np.cos(math.pi * d / np.maximum(r, 1e-300))), 0.0)


def _falloff(frames: Sequence[int], length: int, radius, stops: Sequence[int] = ()) -> np.ndarray:
    frames = np.asarray(frames, dtype=np.float64)
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), frames.shape)[:, None]
    before, after = _gaps(frames, np.asarray(stops, dtype=np.float64))
    return _raised_cosine(frames, length, np.minimum(before, radius), np.minimum(after, radius))[..., 0]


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


def _joint_falloff(frames: np.ndarray, length: int, spans: np.ndarray, keys: Sequence[int],
                   lock: np.ndarray) -> np.ndarray:
    """Raised-cosine weights (F, T, K) of the correction at each constrained frame, one column per
    degree of freedom (lock's K: the joints, then the root translation).

    On each side a column stops at the nearest keyframe, at ``spans`` frames, and at the nearest
    other constrained frame whose constraints depend on it (``lock`` (F, K)): there only that
    frame's own solve may act, so every constraint is met exactly, while a hand's correction
    passes frames where only a foot is constrained instead of stopping short of them.
    """
    fr = frames.astype(np.float64)
    key_before, key_after = _gaps(fr, np.asarray(keys, dtype=np.float64))    # (F, 1)
    before, after = _gaps(fr, fr, lock)                                       # (F, K)
    edge = spans[:, None]
    return _raised_cosine(fr, length, np.minimum(np.minimum(before, key_before), edge),
                          np.minimum(np.minimum(after, key_after), edge))


def _spread(delta: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-frame sums (n, ..., C) of the deltas (F, ..., C) under weights (F, n) (or (F, n, ...) per
    joint), each joint divided
    by how many deltas move it there (their weights times their size over the largest one), at least 1."""
    size = _norm(delta)                                                        # (F, ...)
    w = weights.reshape(weights.shape + (1,) * (delta.ndim - weights.ndim))    # (F, n, 1...) or per joint
    big = np.where(w > 0, size[:, None], 0.0).max(0)                           # (n, ...)
    share = (w * size[:, None]).sum(0) / np.maximum(big, 1e-300)
    total = (w[..., None] * delta[:, None]).sum(0)
    return total / np.maximum(share, 1.0)[..., None]


# ---- the post-pass -----------------------------------------------------------

def meet_constraints(local_rotations: torch.Tensor, root_positions: torch.Tensor, offsets: torch.Tensor,
                     parents: Sequence[int], position_targets: torch.Tensor | None = None,
                     position_mask: torch.Tensor | None = None, rotation_targets: torch.Tensor | None = None,
                     rotation_mask: torch.Tensor | None = None, keyframes: Sequence[int] = (),
                     radius: float = 6.0, passes: int = 2, planted: torch.Tensor | None = None,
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
            returned unchanged, bit for bit. Where constraints are dense a
            shorter falloff disturbs less (mean jerk 1.43 at 8 frames, 1.36
            at 6, 1.28 at 4 on 100 validation windows with 5% constraints);
            6 keeps a lone drag's change from popping.
        passes: blended passes (solve at the constrained frames, spread the
            corrections) before the final exact pass; each starts the next
            solve from its neighbours' corrections, so adjacent frames solve
            alike (2 against 1: mean jerk 1.67 -> 1.59 cm/frame^3 on 100
            validation windows). Skipped when no two constrained frames are
            within ``radius`` of each other: the exact pass alone then gives
            the same motion, at a third of the cost.
        planted: (T, J) bool, limb ends (feet) in contact: wherever the
            correction reached them they are put back where the input had
            them, with the input's global orientation, by two-bone IK on their
            limb, so a drag elsewhere does not make a planted foot slide.
            Skipped on frames where the limb itself carries a constraint; the
            rest of such a plant moves with the constraint instead (over the
            whole plant when no keyframe is in it and no constraint has an area
            of influence), so a foot put down elsewhere stays put there (foot
            skating with exact 0.46 -> 0.43 cm/frame on 100 validation windows).
        limits: (T,) areas of influence, frames (inf: none): a correction at a
            frame f changes no frame farther than limits[f] from f.

    Returns:
        local rotations (T, J, 4) and root positions (T, 3), new tensors of
        the inputs' dtype and device. Frames no correction reaches
        (keyframes among them; a moved plant counts as reached) are
        bit-for-bit the inputs; every constrained
        entry meets its target to rounding, unless the targets contradict
        each other (then positions in the least-squares sense, rotations
        exactly).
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
    constrained = (pm | rm).any(-1)
    frames = np.nonzero(constrained)[0]
    keys = sorted({int(k) % t for k in keyframes})
    if any(constrained[k] for k in keys):
        raise ValueError("keyframes: a keyframe frame carries a constraint; a keyframe is met already")
    if len(frames) == 0:
        return local_rotations.clone(), root_positions.clone()
    off = _np(offsets)
    L0 = _matrix(q_in)
    L = L0.copy()
    x = _np(root_positions).copy()
    touched = np.zeros(t, bool)
    pt_f, pm_f, rt_f, rm_f = pt[frames], pm[frames], rt[frames], rm[frames]

    # what each constrained frame's constraints depend on: its constrained joints and their
    # ancestors, and the root translation when it has a position constraint
    lock = np.concatenate([(_ancestry(parents)[None] & (pm_f | rm_f)[..., None]).any(1),
                           pm_f.any(1, keepdims=True)], 1)                    # (F, J + 1)

    apart = np.abs(frames[:, None] - frames[None, :]).astype(np.float64)
    near = np.clip(1.0 - apart / radius, 0.0, None)
    np.fill_diagonal(near, 0.0)
    busy = near @ lock.astype(np.float64)                                      # (F, J + 1)

    def correct(weights: np.ndarray, exact: bool) -> None:
        """Solve at the constrained frames and spread each correction by ``weights`` (F, T), or
        per degree of freedom (F, T, J + 1) in the exact pass, which keeps each solve where it is locked."""
        nonlocal x
        Ls, xs = _solve(L[frames].copy(), x[frames].copy(), off, parents, pt_f, pm_f, rt_f, rm_f, busy=busy)
        delta = _log(Ls @ _T(L[frames]))                                       # (F, J, 3), parent frames
        shift = xs - x[frames]
        reach = np.nonzero((weights > 0).reshape(len(frames), t, -1).any((0, 2)))[0]
        w = weights[:, reach]                                                  # (F, n) or (F, n, J + 1)
        if exact:
            spread, move = _spread(delta, w[..., :nj]), _spread(shift, w[..., nj])
        else:
            spread, move = _spread(delta, w), _spread(shift, w)
        L[reach] = _exp(spread) @ L[reach]
        x[reach] += move
        if exact:  # bit for bit the solve where it is locked (the spread gives it to rounding)
            L[frames] = np.where(lock[:, :nj, None, None], Ls, L[frames])
            x[frames] = np.where(lock[:, nj:], xs, x[frames])
        touched[reach] = True

    # the falloff is 0 from r frames away, so a limit of n frames is a radius of n + 1
    spans = np.full(len(frames), float(radius)) if limits is None else np.minimum(radius, _np(limits)[frames] + 1)
    # blended passes only matter where corrections overlap: a lone drag is one solve, not three
    for _ in range(max(passes, 0) if near.any() else 0):
        correct(_falloff(frames, t, spans, keys), exact=False)
    correct(_joint_falloff(frames, t, spans, keys, lock), exact=True)

    if planted is not None:
        # a plant that a constraint moved goes along as a whole, unless an area of influence forbids
        free = np.isinf(_np(limits)).all() if limits is not None else True
        _replant(L, x, L0, _np(root_positions), off, parents, _np(planted).astype(bool), touched, pm | rm, free,
                 keys)
    idx = np.nonzero(touched)[0]
    q = q_in.copy()
    new_q = _quat(L[idx])
    new_q = np.where(_dot(new_q, q_in[idx])[..., None] < 0, -new_q, new_q)    # the input's hemisphere
    moved = (L[idx] != L0[idx]).any((-1, -2))[..., None]                       # others keep their bits
    q[idx] = np.where(moved, new_q, q_in[idx])
    x_out = _np(root_positions).copy()
    x_out[idx] = x[idx]
    return _tensor(q, local_rotations), _tensor(x_out, root_positions)


def _replant(L, x, L0, x0, offsets, parents, planted, touched, constrained, whole: bool, keys=()) -> None:
    """Put planted limb ends (T, J) back where the motion L0, x0 had them on the ``touched`` (T,)
    frames; L and touched changed in place.

    A plant (a run of planted frames) in which the limb carries a constraint moves with it: the
    end goes where L0 had it plus the mean displacement the constraint gave it, so a foot put
    down somewhere else stays there instead of sliding to it; with ``whole``, over the whole
    plant, past the frames the correction reached, unless it holds a keyframe (``keys``), which
    must not change."""
    chains = limb_chains(parents)
    below = _ancestry(parents)                     # (J, J): [k, j] true when j is k or an ancestor of k
    for end in np.nonzero(planted.any(0))[0]:
        if end not in chains:
            continue
        hip, knee = chains[end]
        limb = below[:, hip]                       # the hip and everything under it
        held = (constrained & limb[None]).any(1)   # (T,) the limb carries a constraint there
        run = np.cumsum(np.diff(planted[:, end].astype(int), prepend=0) == 1) * planted[:, end]   # (T,) 0: not planted
        pinned = np.nonzero(planted[:, end] & held)[0]
        spread = np.setdiff1d(run[pinned], run[list(keys)]) if whole else []   # plants free to move whole
        reach = touched | (np.isin(run, spread) & (run > 0))
        frames = np.nonzero(planted[:, end] & ~held & reach)[0]
        if len(frames) == 0:
            continue
        touched[frames] = True
        G, P = _fk(L[frames], x[frames], offsets, parents)
        G0, P0 = _fk(L0[frames], x0[frames], offsets, parents)
        target = P0[:, end].copy()
        if len(pinned):
            moved = _fk(L[pinned], x[pinned], offsets, parents)[1][:, end] - _fk(L0[pinned], x0[pinned], offsets,
                                                                                  parents)[1][:, end]
            for r in np.unique(run[pinned]):
                target[run[frames] == r] += moved[run[pinned] == r].mean(0)
        rot_a, rot_b = _two_bone(P[:, hip], P[:, knee], P[:, end], target)
        parent_g = G[:, parents[hip]] if parents[hip] >= 0 else np.broadcast_to(_EYE, rot_a.shape)
        hip_g = rot_a @ G[:, hip]
        knee_g = rot_a @ rot_b @ G[:, knee]
        L[frames, hip] = _T(parent_g) @ hip_g
        L[frames, knee] = _T(G[:, hip]) @ rot_b @ G[:, knee]
        L[frames, end] = _T(knee_g) @ G0[:, end]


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
