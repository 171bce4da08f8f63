"""The NumPy twin of ``kinematics.py`` and of the rotation conversions in ``rotations.py``.

For float64 code that runs outside torch on small arrays (tens of frames, ~20
joints), where NumPy's per-call overhead is several times below torch's: the
exact post-pass (``exact.py``) works here. The conventions are those of
``rotations.py``: quaternions (..., 4) as (w, x, y, z), canonical when
w >= 0; rotation matrices (..., 3, 3) acting on column vectors,
p' = R @ p; axis-angle (..., 3) as axis * angle in radians. ``parents`` is
in topological order (``parents[i] < i``, -1 for the root), arrays of joints
are (..., J, C).

Every function takes float arrays of any leading shape (NumPy broadcasting
where it takes two), returns new float64 arrays (``transpose`` a view, the
cached hierarchy tables read-only ones), and never modifies its inputs;
tests/test_kinematics.py checks each against its torch version in float64.
Unlike the torch versions they check no shapes and carry no gradients.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = [
    "EYE",
    "ancestry",
    "axis_angle_to_matrix",
    "depth_levels",
    "dot",
    "forward_kinematics",
    "global_to_local",
    "local_to_global",
    "matrix_apply",
    "matrix_to_axis_angle",
    "matrix_to_quaternion",
    "norm",
    "quaternion_to_matrix",
    "skew",
    "transpose",
]

EYE = np.eye(3)          # (3, 3), read-only
EYE.flags.writeable = False


# ---- vectors and matrices ----------------------------------------------------

def transpose(m: np.ndarray) -> np.ndarray:
    """Matrices (..., N, M) -> their transposes (..., M, N), a view; the inverse of a rotation."""
    return np.swapaxes(m, -1, -2)


def matrix_apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Matrices (..., 3, 3) times column vectors (..., 3) -> (..., 3), broadcasting."""
    return (m @ v[..., None])[..., 0]


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products of vectors (..., N), (..., N) -> (...)."""
    return (a * b).sum(-1)


def norm(v: np.ndarray) -> np.ndarray:
    """Euclidean lengths of vectors (..., N) -> (...)."""
    return np.sqrt((v * v).sum(-1))


def skew(v: np.ndarray) -> np.ndarray:
    """Vectors (..., 3) -> cross-product matrices (..., 3, 3): ``skew(v) @ u == cross(v, u)``."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


# ---- rotation conversions (rotations.py) ---------------------------------------

def axis_angle_to_matrix(v: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (..., 3) -> rotation matrices (..., 3, 3) (Rodrigues; Taylor series near 0)."""
    t2 = (v * v).sum(-1)[..., None, None]
    t = np.sqrt(t2)
    small = t < 1e-4
    safe = np.where(small, 1.0, t)
    a = np.where(small, 1 - t2 / 6, np.sin(safe) / safe)
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(safe)) / (safe * safe))
    k = skew(v)
    return EYE + a * k + b * (k @ k)


def _shepperd_rows() -> np.ndarray:
    """(10, 16): the rows of matrix_to_quaternion's candidates, linear in a matrix's 9 entries and 1."""
    m = {name: i for i, name in enumerate(("00", "01", "02", "10", "11", "12", "20", "21", "22", "1"))}
    rows = [["1 +00 +11 +22", "21 -12", "02 -20", "10 -01"],
            ["21 -12", "1 +00 -11 -22", "10 +01", "02 +20"],
            ["02 -20", "10 +01", "1 -00 +11 -22", "21 +12"],
            ["10 -01", "02 +20", "21 +12", "1 -00 -11 +22"]]
    out = np.zeros((10, 4, 4))
    for k, row in enumerate(rows):
        for i, terms in enumerate(row):
            for term in terms.split():
                out[m[term.lstrip("+-")], k, i] = -1.0 if term[0] == "-" else 1.0
    return out.reshape(10, 16)


_SHEPPERD = _shepperd_rows()


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> canonical (w >= 0) unit quaternions (..., 4) (Shepperd's method).

    Row k of the (..., 4, 4) candidates is 4 q_k q, each entry a sum of R's entries and 1
    (``_SHEPPERD``), so one matrix product makes all four; the row of the largest q_k^2 is the
    best conditioned."""
    flat = np.concatenate([R.reshape(R.shape[:-2] + (9,)), np.ones(R.shape[:-2] + (1,))], -1)
    cand = (flat @ _SHEPPERD).reshape(R.shape[:-2] + (4, 4))                      # (..., 4, 4): row k is 4 q_k q
    k = np.einsum("...ii->...i", cand).argmax(-1)
    q = np.take_along_axis(cand, k[..., None, None], -2)[..., 0, :]
    q = q / norm(q)[..., None]
    return np.where(q[..., :1] < 0, -q, q)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> axis-angle vectors (..., 3), angle in [0, pi].

    From the skew part and the trace (cheap, exact near 0); through the
    quaternion when some angle is near pi (where v and -v are both valid).
    """
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s2 = norm(v)                                    # 2 sin(angle)
    c2 = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1   # 2 cos(angle)
    if (c2 > -1.9).all():                           # every angle below ~2.69 rad
        angle = np.arctan2(s2, c2)
        scale = np.where(s2 < 1e-12, 0.5, angle / np.maximum(s2, 1e-300))
        return v * scale[..., None]
    q = matrix_to_quaternion(R)
    s = norm(q[..., 1:])
    angle = 2 * np.arctan2(s, q[..., 0])
    scale = np.where(s < 1e-12, 2 / np.maximum(q[..., 0], 1e-12), angle / np.maximum(s, 1e-300))
    return q[..., 1:] * scale[..., None]


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) (normalised first) -> rotation matrices (..., 3, 3)."""
    q = q / norm(q)[..., None]
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(q.shape[:-1] + (3, 3))


# ---- the skeleton's hierarchy ------------------------------------------------------

@functools.lru_cache(maxsize=16)
def depth_levels(parents: tuple[int, ...]) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Joints grouped by depth, root(s) excluded, shallowest first: ((joints (n,), their parents (n,)), ...),
    read-only.

    A level's joints depend only on the levels before it, so a walk down the
    hierarchy is one batched product per level, not one per joint."""
    depth: list[int] = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    out = []
    for d in range(1, max(depth, default=0) + 1):
        js = np.array([j for j in range(len(parents)) if depth[j] == d])
        ps = np.array([parents[j] for j in js])
        js.flags.writeable = ps.flags.writeable = False
        out.append((js, ps))
    return tuple(out)


@functools.lru_cache(maxsize=16)
def _non_roots(parents: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Every joint with a parent (n,) and its parent (n,), read-only."""
    js = np.array([j for j, p in enumerate(parents) if p >= 0], dtype=int)
    ps = np.array([parents[j] for j in js], dtype=int)
    js.flags.writeable = ps.flags.writeable = False
    return js, ps


@functools.lru_cache(maxsize=16)
def ancestry(parents: tuple[int, ...]) -> np.ndarray:
    """(J, J) bool, read-only: entry (j, a) is True when a is j or one of j's ancestors."""
    anc = np.zeros((len(parents), len(parents)), dtype=bool)
    for j, p in enumerate(parents):
        if p >= 0:
            anc[j] = anc[p]
        anc[j, j] = True
    anc.flags.writeable = False
    return anc


# ---- kinematics (kinematics.py) ------------------------------------------------------

def forward_kinematics(local_rotations: np.ndarray, root_positions: np.ndarray, offsets: np.ndarray,
                       parents: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (..., J, 3, 3), root positions (..., 3), offsets (J, 3) -> global
    orientations (..., J, 3, 3) and global positions (..., J, 3); ``parents`` a tuple."""
    G = np.array(local_rotations, dtype=np.float64)
    P = np.empty(G.shape[:-1])
    P[..., 0, :] = root_positions
    for js, ps in depth_levels(parents):
        gp = G[..., ps, :, :]
        G[..., js, :, :] = gp @ local_rotations[..., js, :, :]
        P[..., js, :] = P[..., ps, :] + matrix_apply(gp, offsets[js])
    return G, P


def local_to_global(local_rotations: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    """Local rotations (..., J, 3, 3) -> global orientations (..., J, 3, 3)."""
    G = np.array(local_rotations, dtype=np.float64)
    for js, ps in depth_levels(parents):
        G[..., js, :, :] = G[..., ps, :, :] @ local_rotations[..., js, :, :]
    return G


def global_to_local(global_rotations: np.ndarray, parents: tuple[int, ...]) -> np.ndarray:
    """Global orientations (..., J, 3, 3), orthonormal -> local rotations (..., J, 3, 3):
    ``R_parent^T @ R_j``, the root keeping its own."""
    L = np.array(global_rotations, dtype=np.float64)
    js, ps = _non_roots(parents)  # each joint reads global rotations only: one product, no walk down
    L[..., js, :, :] = transpose(global_rotations[..., ps, :, :]) @ global_rotations[..., js, :, :]
    return L
