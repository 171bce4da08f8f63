"""Rotation representations and conversions between them.

Glossary of conventions, shared by every function here:

quaternion
    A tensor (..., 4) laid out as (w, x, y, z) with the real part first,
    multiplied with the Hamilton product (ij = k). Functions that consume a
    quaternion normalise it first unless stated otherwise; q and -q are the
    same rotation, and "canonical" means w >= 0.
rotation matrix
    A tensor (..., 3, 3) acting on column vectors, p' = R @ p. A quaternion q
    and the matrix ``quaternion_to_matrix(q)`` represent the same rotation, so
    ``quaternion_apply(q, p) == R @ p``.
6D representation
    The first two columns of R (Zhou et al. 2019, "On the Continuity of
    Rotation Representations in Neural Networks"), laid out as
    (R00, R10, R20, R01, R11, R21), i.e.
    ``torch.cat([R[..., :, 0], R[..., :, 1]], -1)``. It is mapped back to a
    matrix by Gram-Schmidt: b1 = normalize(a1), b2 = normalize(a2 - (b1.a2) b1),
    b3 = b1 x b2, and R has columns b1, b2, b3.
axis-angle
    A tensor (..., 3) holding axis * angle, with the angle in radians.
Euler angles
    BVH convention. An order string such as "ZXY" (case-insensitive, one of
    the six Tait-Bryan orders XYZ, XZY, YXZ, YZX, ZXY, ZYX) names the axes in
    the order the channels appear; angles (..., 3) are given in that same
    order, and R = R_axis0(a0) @ R_axis1(a1) @ R_axis2(a2), i.e. intrinsic
    rotations applied in the listed order. Radians throughout.

Every function is pure, accepts any leading batch shape (broadcasting where
it takes two inputs), keeps dtype and device, and has finite gradients,
including at the identity and at angle pi. A wrong trailing shape raises
ValueError.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "axis_angle_to_matrix",
    "axis_angle_to_quaternion",
    "euler_to_matrix",
    "euler_to_quaternion",
    "matrix_geodesic_distance",
    "matrix_to_axis_angle",
    "matrix_to_euler",
    "matrix_to_quaternion",
    "matrix_to_rotation_6d",
    "quaternion_apply",
    "quaternion_geodesic_distance",
    "quaternion_invert",
    "quaternion_multiply",
    "quaternion_normalize",
    "quaternion_slerp",
    "quaternion_standardize",
    "quaternion_to_axis_angle",
    "quaternion_to_euler",
    "quaternion_to_matrix",
    "quaternion_to_rotation_6d",
    "random_quaternion",
    "rotation_6d_to_matrix",
    "rotation_6d_to_quaternion",
]

_EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")

# Below this angle the Taylor series are exact to well under float32
# precision, while the closed forms would divide by a vanishing quantity.
_SMALL_ANGLE = 1e-3


def _check_shape(x: torch.Tensor, trailing: tuple[int, ...], name: str) -> None:
    if x.dim() < len(trailing) or tuple(x.shape[-len(trailing):]) != trailing:
        expected = ", ".join(["..."] + [str(n) for n in trailing])
        raise ValueError(f"{name}: expected shape ({expected}), got {tuple(x.shape)}")


def _parse_order(order: str) -> tuple[int, int, int]:
    key = order.upper() if isinstance(order, str) else order
    if key not in _EULER_ORDERS:
        raise ValueError(
            f"unsupported Euler order {order!r}; expected one of {', '.join(_EULER_ORDERS)}"
        )
    return tuple("XYZ".index(axis) for axis in key)


def _order_parity(axes: tuple[int, int, int]) -> float:
    # +1 for the cyclic orders (XYZ, YZX, ZXY), where e_i x e_j = +e_k.
    return 1.0 if (axes[1] - axes[0]) % 3 == 1 else -1.0


def quaternion_normalize(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Scale quaternions (..., 4) to unit length; a zero quaternion stays zero."""
    _check_shape(q, (4,), "quaternion_normalize")
    return F.normalize(q, dim=-1, eps=eps)


def quaternion_standardize(q: torch.Tensor) -> torch.Tensor:
    """Flip quaternions (..., 4) so that w >= 0; the rotation is unchanged."""
    _check_shape(q, (4,), "quaternion_standardize")
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of quaternions (..., 4), broadcasting.

    The product applies b first, then a: R(a * b) = R(a) @ R(b). Inputs are
    not normalised, so the norm of the result is |a| |b|.
    """
    _check_shape(a, (4,), "quaternion_multiply (a)")
    _check_shape(b, (4,), "quaternion_multiply (b)")
    aw, ax, ay, az = torch.unbind(a, -1)
    bw, bx, by, bz = torch.unbind(b, -1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quaternion_invert(q: torch.Tensor) -> torch.Tensor:
    """Inverse of quaternions (..., 4): the conjugate divided by the squared norm."""
    _check_shape(q, (4,), "quaternion_invert")
    conjugate = torch.cat([q[..., :1], -q[..., 1:]], dim=-1)
    norm_sq = (q * q).sum(-1, keepdim=True)
    return conjugate / norm_sq.clamp_min(torch.finfo(q.dtype).tiny)


def quaternion_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors v (..., 3) by quaternions q (..., 4), broadcasting.

    Equal to ``quaternion_to_matrix(q) @ v``; q is normalised first.
    """
    _check_shape(q, (4,), "quaternion_apply (q)")
    _check_shape(v, (3,), "quaternion_apply (v)")
    q = quaternion_normalize(q)
    w, u = q[..., :1], q[..., 1:]
    u, v = torch.broadcast_tensors(u, v)  # linalg.cross needs equal ranks
    # v' = v + 2w (u x v) + 2 u x (u x v), written with one shared cross product.
    t = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * t + torch.linalg.cross(u, t, dim=-1)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from quaternions (..., 4); q is normalised first."""
    _check_shape(q, (4,), "quaternion_to_matrix")
    w, x, y, z = torch.unbind(quaternion_normalize(q), -1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Canonical (w >= 0) unit quaternions (..., 4) from rotation matrices (..., 3, 3).

    Shepperd's method: each of 4w^2, 4x^2, 4y^2, 4z^2 is a signed sum of
    diagonal entries, and the quaternion is recovered by dividing the
    off-diagonal sums by the largest of the four components, which is at
    least 1/2 for a rotation, so no branch divides by a small number.
    """
    _check_shape(R, (3, 3), "matrix_to_quaternion")
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (
        row.unbind(-1) for row in R.unbind(-2)
    )
    four_sq = torch.stack(
        [
            1 + r00 + r11 + r22,
            1 + r00 - r11 - r22,
            1 - r00 + r11 - r22,
            1 - r00 - r11 + r22,
        ],
        dim=-1,
    )
    # Row k holds 4 * q_k * q, so dividing by 4 |q_k| = 2 sqrt(4 q_k^2) gives q.
    numerators = torch.stack(
        [
            torch.stack([four_sq[..., 0], r21 - r12, r02 - r20, r10 - r01], -1),
            torch.stack([r21 - r12, four_sq[..., 1], r10 + r01, r02 + r20], -1),
            torch.stack([r02 - r20, r10 + r01, four_sq[..., 2], r12 + r21], -1),
            torch.stack([r10 - r01, r20 + r02, r21 + r12, four_sq[..., 3]], -1),
        ],
        dim=-2,
    )
    # The clamp only touches branches that are never selected; it keeps their
    # values and gradients finite so that they cannot poison the chosen one.
    candidates = numerators / (2 * four_sq.clamp_min(0.1).sqrt())[..., None]
    best = four_sq.argmax(dim=-1)[..., None, None].expand(R.shape[:-2] + (1, 4))
    q = candidates.gather(-2, best).squeeze(-2)
    return quaternion_standardize(quaternion_normalize(q))


def matrix_to_rotation_6d(R: torch.Tensor) -> torch.Tensor:
    """6D representation (..., 6) from matrices (..., 3, 3): columns 0 and 1 concatenated."""
    _check_shape(R, (3, 3), "matrix_to_rotation_6d")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from 6D vectors (..., 6) by Gram-Schmidt.

    The input need not be orthonormal; the result is orthonormal with det +1
    whenever the two 3-vectors are linearly independent.
    """
    _check_shape(d6, (6,), "rotation_6d_to_matrix")
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = F.normalize(a1, dim=-1)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def quaternion_to_rotation_6d(q: torch.Tensor) -> torch.Tensor:
    """6D representation (..., 6) from quaternions (..., 4); q is normalised first.

    Equal to ``matrix_to_rotation_6d(quaternion_to_matrix(q))``, computing only
    the two columns it keeps.
    """
    _check_shape(q, (4,), "quaternion_to_rotation_6d")
    w, x, y, z = torch.unbind(quaternion_normalize(q), -1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
        2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x),
    ], dim=-1)


def rotation_6d_to_quaternion(d6: torch.Tensor) -> torch.Tensor:
    """Canonical unit quaternions (..., 4) from 6D vectors (..., 6)."""
    return matrix_to_quaternion(rotation_6d_to_matrix(d6))


def axis_angle_to_quaternion(v: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) from axis-angle vectors (..., 3) = axis * angle.

    Not standardised: angles above pi give w < 0, which keeps the map smooth.
    """
    _check_shape(v, (3,), "axis_angle_to_quaternion")
    angle_sq = (v * v).sum(-1, keepdim=True)
    small = angle_sq < _SMALL_ANGLE**2
    # sqrt has an infinite derivative at 0, so the closed form only ever sees
    # angles away from 0 and the series covers the rest.
    angle = torch.where(small, torch.ones_like(angle_sq), angle_sq).sqrt()
    half_sin_over_angle = torch.where(
        small,
        0.5 - angle_sq / 48 + angle_sq * angle_sq / 3840,
        torch.sin(angle / 2) / angle,
    )
    half_cos = torch.where(
        small,
        1 - angle_sq / 8 + angle_sq * angle_sq / 384,
        torch.cos(angle / 2),
    )
    return torch.cat([half_cos, v * half_sin_over_angle], dim=-1)


def quaternion_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors (..., 3) from quaternions (..., 4), angle in [0, pi].

    At exactly pi both v and -v are valid; either may be returned.
    """
    _check_shape(q, (4,), "quaternion_to_axis_angle")
    q = quaternion_standardize(quaternion_normalize(q))
    w, u = q[..., :1], q[..., 1:]
    sin_sq = (u * u).sum(-1, keepdim=True)
    small = sin_sq < _SMALL_ANGLE**2
    sin_half = torch.where(small, torch.ones_like(sin_sq), sin_sq).sqrt()
    # angle / sin(angle/2) = 2 atan(r) / r / w with r = sin/cos of the half
    # angle; the series of atan(r) / r avoids 0 / 0 at the identity.
    r_sq = sin_sq / (w * w).clamp_min(0.5)
    scale = torch.where(
        small,
        2 * (1 - r_sq / 3 + r_sq * r_sq / 5) / w.clamp_min(0.5),
        2 * torch.atan2(sin_half, w) / sin_half,
    )
    return u * scale


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from axis-angle vectors (..., 3)."""
    return quaternion_to_matrix(axis_angle_to_quaternion(v))


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors (..., 3), angle in [0, pi], from matrices (..., 3, 3)."""
    return quaternion_to_axis_angle(matrix_to_quaternion(R))


def _axis_rotation(axis: int, angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        entries = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == 1:
        entries = [c, zero, s, zero, one, zero, -s, zero, c]
    else:
        entries = [c, -s, zero, s, c, zero, zero, zero, one]
    return torch.stack(entries, dim=-1).reshape(angle.shape + (3, 3))


def _axis_quaternion(axis: int, angle: torch.Tensor) -> torch.Tensor:
    half = angle / 2
    parts = [torch.cos(half)] + [torch.zeros_like(half)] * 3
    parts[axis + 1] = torch.sin(half)
    return torch.stack(parts, dim=-1)


def euler_to_matrix(angles: torch.Tensor, order: str) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from BVH Euler angles (..., 3) in ``order``.

    ``angles[..., n]`` is the angle about axis ``order[n]`` and
    R = R_order[0] @ R_order[1] @ R_order[2].
    """
    axes = _parse_order(order)
    _check_shape(angles, (3,), "euler_to_matrix")
    i, j, k = (_axis_rotation(axis, a) for axis, a in zip(axes, angles.unbind(-1)))
    return i @ j @ k


def matrix_to_euler(R: torch.Tensor, order: str) -> torch.Tensor:
    """BVH Euler angles (..., 3) in ``order`` from rotation matrices (..., 3, 3).

    The middle angle lies in [-pi/2, pi/2], the others in [-pi, pi]. At
    gimbal lock (middle angle +-pi/2) the last angle is set to 0.
    """
    i, j, k = _parse_order(order)
    _check_shape(R, (3, 3), "matrix_to_euler")
    parity = _order_parity((i, j, k))
    # Row i of R is e_i^T R_j(b) R_k(c): it holds sin(b) and cos(b) (cos c, sin c).
    cos_b_sq = R[..., i, i] ** 2 + R[..., i, j] ** 2
    locked = cos_b_sq < torch.finfo(R.dtype).eps ** 2
    # Substituting harmless values where locked keeps atan2 and sqrt away from
    # (0, 0), where their gradients are undefined.
    cos_b = torch.where(locked, torch.ones_like(cos_b_sq), cos_b_sq).sqrt()
    b = torch.atan2(parity * R[..., i, k], torch.where(locked, torch.zeros_like(cos_b), cos_b))
    c = torch.atan2(
        torch.where(locked, torch.zeros_like(cos_b), -parity * R[..., i, j]),
        torch.where(locked, torch.ones_like(cos_b), R[..., i, i]),
    )
    # a is read from column j of R @ R_k(c)^T = R_i(a) R_j(b), which is
    # R_i(a) e_j; unlike row i this stays well conditioned near gimbal lock,
    # so any c, however poorly determined, still reproduces R.
    cos_c, sin_c = torch.cos(c)[..., None], torch.sin(c)[..., None]
    column = cos_c * R[..., :, j] + parity * sin_c * R[..., :, i]
    a = torch.atan2(parity * column[..., k], column[..., j])
    return torch.stack([a, b, c], dim=-1)


def euler_to_quaternion(angles: torch.Tensor, order: str) -> torch.Tensor:
    """Unit quaternions (..., 4) from BVH Euler angles (..., 3) in ``order``.

    The product of the three axis quaternions, not standardised, so that it
    varies smoothly with the angles.
    """
    axes = _parse_order(order)
    _check_shape(angles, (3,), "euler_to_quaternion")
    i, j, k = (_axis_quaternion(axis, a) for axis, a in zip(axes, angles.unbind(-1)))
    return quaternion_multiply(quaternion_multiply(i, j), k)


def quaternion_to_euler(q: torch.Tensor, order: str) -> torch.Tensor:
    """BVH Euler angles (..., 3) in ``order`` from quaternions (..., 4)."""
    return matrix_to_euler(quaternion_to_matrix(q), order)


def _half_angle_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    # Half the angle between unit 4-vectors, via atan2 rather than acos(a.b):
    # accurate at every angle, and differentiable at 0.
    return torch.atan2(
        torch.linalg.vector_norm(a - b, dim=-1), torch.linalg.vector_norm(a + b, dim=-1)
    )


def quaternion_slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation between quaternions (..., 4), broadcasting.

    Inputs must be unit quaternions; unlike most functions here they are not
    normalised, as slerp runs over every node of every training window. q1 is
    negated when q0 . q1 < 0 so that the path is the shortest arc between the
    rotations. ``t`` has shape (...) or
    (..., 1); a trailing size-1 axis is read as the latter when t has at least
    as many dimensions as the broadcast quaternions. t = 0 gives q0 and t = 1
    gives q1 (or -q1 when it was flipped). Nearly parallel inputs fall back to
    normalised lerp, which agrees with slerp there to rounding error.
    """
    _check_shape(q0, (4,), "quaternion_slerp (q0)")
    _check_shape(q1, (4,), "quaternion_slerp (q1)")
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    ndim = max(q0.dim(), q1.dim())
    if t.dim() == 0 or t.shape[-1] != 1 or t.dim() < ndim:
        t = t[..., None]
    # Everything below works on the (..., 1) dot product and blend weights, so
    # the only passes over whole quaternions are the dot and the final blend.
    dot = (q0 * q1).sum(-1, keepdim=True)
    sign = 1 - 2 * (dot < 0).to(q0.dtype)  # shortest arc: flip q1 onto q0's hemisphere
    dot = (dot * sign).clamp(max=1.0)
    # the angle between unit 4-vectors, half of it from |q0 - q1| / 2 by asin:
    # well conditioned for dot in [0, 1], unlike acos near 1 (where nlerp takes over anyway)
    theta = 2 * torch.asin(((1 - dot) / 2).clamp_min(torch.finfo(q0.dtype).tiny).sqrt())
    # nlerp deviates from slerp by O(theta^3), so below eps^(1/3) it is exact
    # to working precision while slerp would divide by sin(theta) ~ 0.
    parallel = theta < torch.finfo(q0.dtype).eps ** (1 / 3)
    theta = torch.where(parallel, torch.ones_like(theta), theta)
    sin_theta = torch.sin(theta)
    # |(1 - t) q0 + t q1| for the nlerp branch, from the dot product alone
    lerp_norm = ((1 - t) ** 2 + t ** 2 + 2 * t * (1 - t) * dot).clamp_min(torch.finfo(q0.dtype).tiny).sqrt()
    a = torch.where(parallel, (1 - t) / lerp_norm, torch.sin((1 - t) * theta) / sin_theta)
    b = torch.where(parallel, t / lerp_norm, torch.sin(t * theta) / sin_theta)
    return a * q0 + (b * sign) * q1


def quaternion_geodesic_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Rotation angle (...) in [0, pi] between quaternions a and b (..., 4), broadcasting.

    Sign-invariant: q and -q are at distance 0. Inputs are normalised first.
    """
    _check_shape(a, (4,), "quaternion_geodesic_distance (a)")
    _check_shape(b, (4,), "quaternion_geodesic_distance (b)")
    a, b = quaternion_normalize(a), quaternion_normalize(b)
    b = torch.where((a * b).sum(-1, keepdim=True) < 0, -b, b)
    # The angle between the 4-vectors is half the rotation angle.
    return 4 * _half_angle_between(a, b)


def matrix_geodesic_distance(R1: torch.Tensor, R2: torch.Tensor) -> torch.Tensor:
    """Rotation angle (...) in [0, pi] between matrices R1 and R2 (..., 3, 3), broadcasting.

    arccos((tr(R1^T R2) - 1) / 2), with the argument clamped to
    [-1 + eps, 1 - eps] so that the gradient stays finite at 0 and pi; eps
    is 1e-12 in float64 and the machine epsilon of lower precisions
    (about 1e-7 in float32). The clamp makes equal matrices read about 1.4e-6
    rad apart in float64 and 5e-4 rad in float32; use
    ``quaternion_geodesic_distance`` where that matters.
    """
    _check_shape(R1, (3, 3), "matrix_geodesic_distance (R1)")
    _check_shape(R2, (3, 3), "matrix_geodesic_distance (R2)")
    eps = 1e-12 if R1.dtype == torch.float64 else torch.finfo(R1.dtype).eps
    cos = ((R1 * R2).sum((-2, -1)) - 1) / 2
    return torch.acos(cos.clamp(-1 + eps, 1 - eps))


def random_quaternion(
    shape: int | tuple[int, ...] | torch.Size = (),
    generator: torch.Generator | None = None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Unit quaternions (*shape, 4) drawn uniformly over rotations.

    A normalised standard-normal 4-vector is uniform on the 3-sphere, which
    is the Haar measure on rotations. Both signs occur; use
    ``quaternion_standardize`` for canonical ones.
    """
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    if device is None and generator is not None:
        device = generator.device
    q = torch.randn(shape + (4,), generator=generator, dtype=dtype, device=device)
    return quaternion_normalize(q)
