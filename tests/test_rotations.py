"""Tests for betweener.rotations, in float64 unless a test says otherwise."""

import math

import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from betweener.core import rotations as rot

F64 = torch.float64
ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
TOL = 1e-10

fast = settings(max_examples=60, deadline=None)

unit_floats = st.floats(-1.0, 1.0, allow_nan=False)
angles_st = st.floats(-math.pi, math.pi, allow_nan=False)


@st.composite
def quaternions(draw):
    q = torch.tensor(draw(st.lists(unit_floats, min_size=4, max_size=4)), dtype=F64)
    norm = q.norm()
    assume(norm > 0.1)
    return q / norm


@st.composite
def matrices(draw):
    return rot.quaternion_to_matrix(draw(quaternions()))


def euler_angles():
    return st.lists(angles_st, min_size=3, max_size=3).map(lambda a: torch.tensor(a, dtype=F64))


def close(a, b, tol=TOL):
    return torch.allclose(a, b, atol=tol, rtol=0)


def same_rotation(q1, q2, tol=TOL):
    return close(q1, q2, tol) or close(q1, -q2, tol)


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=F64)


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=F64)


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=F64)


ELEMENTARY = {"X": rx, "Y": ry, "Z": rz}
IDENTITY_Q = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64)


def half_turns():
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=F64)
    return [torch.eye(3, dtype=F64)[n] for n in range(3)] + [axis / axis.norm()]


# --- round trips -------------------------------------------------------------


@fast
@given(quaternions())
def test_quaternion_matrix_round_trip(q):
    back = rot.matrix_to_quaternion(rot.quaternion_to_matrix(q))
    assert same_rotation(back, q)
    assert back[0] >= 0


@fast
@given(matrices())
def test_matrix_is_a_rotation(R):
    assert close(R @ R.T, torch.eye(3, dtype=F64))
    assert abs(torch.linalg.det(R) - 1) < TOL


@fast
@given(matrices())
def test_matrix_6d_round_trip(R):
    assert close(rot.rotation_6d_to_matrix(rot.matrix_to_rotation_6d(R)), R)


def test_6d_layout_is_first_two_columns():
    R = rot.quaternion_to_matrix(rot.random_quaternion(dtype=F64))
    d6 = rot.matrix_to_rotation_6d(R)
    assert torch.equal(d6, torch.stack([R[0, 0], R[1, 0], R[2, 0], R[0, 1], R[1, 1], R[2, 1]]))


@fast
@given(quaternions())
def test_quaternion_6d_round_trip(q):
    assert same_rotation(rot.rotation_6d_to_quaternion(rot.quaternion_to_rotation_6d(q)), q)


@fast
@given(quaternions())
def test_quaternion_axis_angle_round_trip(q):
    v = rot.quaternion_to_axis_angle(q)
    assert v.norm() <= math.pi + TOL
    assert same_rotation(rot.axis_angle_to_quaternion(v), q)


@fast
@given(st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3))
def test_axis_angle_quaternion_round_trip(values):
    v = torch.tensor(values, dtype=F64)
    assume(v.norm() < math.pi - 1e-6)
    assert close(rot.quaternion_to_axis_angle(rot.axis_angle_to_quaternion(v)), v)


def test_axis_angle_small_angles():
    for scale in [0.0, 1e-12, 1e-6, 9.9e-4, 1.1e-3]:
        v = torch.tensor([0.6, -0.8, 0.0], dtype=F64) * scale
        q = rot.axis_angle_to_quaternion(v)
        angle = v.norm().item()
        expected = torch.tensor(
            [math.cos(angle / 2), *(0.5 * v * (math.sin(angle / 2) / (angle / 2) if angle else 1))],
            dtype=F64,
        )
        assert torch.allclose(q, expected, atol=1e-15, rtol=0)
        assert torch.allclose(rot.quaternion_to_axis_angle(q), v, atol=1e-15, rtol=0)
    assert close(rot.axis_angle_to_matrix(torch.zeros(3, dtype=F64)), torch.eye(3, dtype=F64))


@fast
@given(matrices())
def test_matrix_axis_angle_round_trip(R):
    assert close(rot.axis_angle_to_matrix(rot.matrix_to_axis_angle(R)), R)


@pytest.mark.parametrize("order", ORDERS)
@fast
@given(angles=euler_angles())
def test_euler_matrix_round_trip(order, angles):
    R = rot.euler_to_matrix(angles, order)
    assert close(rot.euler_to_matrix(rot.matrix_to_euler(R, order), order), R)


@pytest.mark.parametrize("order", ORDERS)
@fast
@given(R=matrices())
def test_matrix_euler_round_trip(order, R):
    angles = rot.matrix_to_euler(R, order)
    assert angles[1].abs() <= math.pi / 2 + TOL
    assert close(rot.euler_to_matrix(angles, order), R)


@pytest.mark.parametrize("order", ORDERS)
@fast
@given(q=quaternions())
def test_quaternion_euler_round_trip(order, q):
    assert same_rotation(rot.euler_to_quaternion(rot.quaternion_to_euler(q, order), order), q)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("offset", [0.0, 1e-9, 1e-6])
def test_euler_gimbal_lock(order, offset):
    angles = torch.tensor(
        [[0.7, math.pi / 2 - offset, -0.4], [-2.0, -math.pi / 2 + offset, 1.1]],
        dtype=F64,
        requires_grad=True,
    )
    R = rot.euler_to_matrix(angles, order)
    back = rot.matrix_to_euler(R, order)
    assert not back.isnan().any()
    assert close(rot.euler_to_matrix(back, order), R)
    back.sum().backward()
    assert angles.grad.isfinite().all()


# --- angle pi ----------------------------------------------------------------


@pytest.mark.parametrize("n", range(4))
def test_half_turn_matrix_to_quaternion(n):
    axis = half_turns()[n]
    R = 2 * torch.outer(axis, axis) - torch.eye(3, dtype=F64)
    q = rot.matrix_to_quaternion(R)
    assert same_rotation(q, torch.cat([torch.zeros(1, dtype=F64), axis]))
    assert close(rot.quaternion_to_matrix(q), R)


@pytest.mark.parametrize("n", range(4))
def test_half_turn_quaternion_to_axis_angle(n):
    axis = half_turns()[n]
    for sign in (1.0, -1.0):
        q = (sign * torch.cat([torch.zeros(1, dtype=F64), axis])).requires_grad_()
        v = rot.quaternion_to_axis_angle(q)
        assert abs(v.norm() - math.pi) < TOL
        assert close(v, math.pi * axis) or close(v, -math.pi * axis)
        v.sum().backward()
        assert q.grad.isfinite().all()
    R = 2 * torch.outer(axis, axis) - torch.eye(3, dtype=F64)
    assert close(rot.axis_angle_to_matrix(rot.matrix_to_axis_angle(R)), R)


# --- 6D ----------------------------------------------------------------------


@fast
@given(st.lists(st.floats(-10.0, 10.0, allow_nan=False), min_size=6, max_size=6))
def test_6d_gram_schmidt_is_orthonormal(values):
    d6 = torch.tensor(values, dtype=F64)
    a1, a2 = d6[:3], d6[3:]
    assume(torch.linalg.cross(a1, a2, dim=-1).norm() > 1e-3 * a1.norm() * a2.norm() + 1e-6)
    R = rot.rotation_6d_to_matrix(d6)
    assert close(R.T @ R, torch.eye(3, dtype=F64))
    assert abs(torch.linalg.det(R) - 1) < TOL
    assert close(R[:, 0], a1 / a1.norm())
    # The second column lies in the plane of a1 and a2, on a2's side of a1.
    assert R[:, 1] @ a2 > 0
    assert abs(R[:, 1] @ torch.linalg.cross(a1, a2, dim=-1)) < 1e-8 * (1 + a1.norm() * a2.norm())


# --- Euler conventions -------------------------------------------------------


@pytest.mark.parametrize("order", ORDERS + ["zxy", "Xyz"])
def test_euler_matches_elementary_product(order):
    a = [0.3, -1.2, 2.5]
    expected = (
        ELEMENTARY[order[0].upper()](a[0])
        @ ELEMENTARY[order[1].upper()](a[1])
        @ ELEMENTARY[order[2].upper()](a[2])
    )
    angles = torch.tensor(a, dtype=F64)
    assert close(rot.euler_to_matrix(angles, order), expected)
    assert close(rot.quaternion_to_matrix(rot.euler_to_quaternion(angles, order)), expected)


def test_column_vector_convention():
    R = rot.euler_to_matrix(torch.tensor([math.pi / 2, 0.0, 0.0], dtype=F64), "ZXY")
    x, y = torch.eye(3, dtype=F64)[0], torch.eye(3, dtype=F64)[1]
    assert close(R @ x, y)
    q = rot.axis_angle_to_quaternion(torch.tensor([0.0, 0.0, math.pi / 2], dtype=F64))
    assert close(rot.quaternion_apply(q, x), y)
    assert close(rot.quaternion_to_matrix(q), R)


@pytest.mark.parametrize("order", ["XYX", "ZZY", "ABC", "XY", ""])
def test_bad_euler_order(order):
    with pytest.raises(ValueError, match=repr(order)):
        rot.euler_to_matrix(torch.zeros(3), order)
    with pytest.raises(ValueError, match=repr(order)):
        rot.matrix_to_euler(torch.eye(3), order)
    with pytest.raises(ValueError, match=repr(order)):
        rot.euler_to_quaternion(torch.zeros(3), order)
    with pytest.raises(ValueError, match=repr(order)):
        rot.quaternion_to_euler(IDENTITY_Q, order)


# --- quaternion algebra ------------------------------------------------------


@fast
@given(quaternions(), quaternions())
def test_multiply_matches_matrix_product(a, b):
    Ra, Rb = rot.quaternion_to_matrix(a), rot.quaternion_to_matrix(b)
    assert close(rot.quaternion_to_matrix(rot.quaternion_multiply(a, b)), Ra @ Rb)


def test_multiply_basis():
    w, i, j, k = torch.eye(4, dtype=F64)
    assert torch.equal(rot.quaternion_multiply(i, j), k)
    assert torch.equal(rot.quaternion_multiply(j, i), -k)
    assert torch.equal(rot.quaternion_multiply(i, i), -w)


@fast
@given(quaternions(), st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=3, max_size=3))
def test_apply_matches_matrix(q, values):
    v = torch.tensor(values, dtype=F64)
    assert close(rot.quaternion_apply(q, v), rot.quaternion_to_matrix(q) @ v)
    assert close(rot.quaternion_apply(3.0 * q, v), rot.quaternion_to_matrix(q) @ v)


@fast
@given(quaternions(), st.floats(0.2, 5.0))
def test_invert_gives_identity(q, scale):
    q = q * scale
    inv = rot.quaternion_invert(q)
    assert close(rot.quaternion_multiply(q, inv), IDENTITY_Q)
    assert close(rot.quaternion_multiply(inv, q), IDENTITY_Q)


@fast
@given(quaternions())
def test_standardize_and_normalize(q):
    s = rot.quaternion_standardize(-q)
    assert s[0] >= 0
    assert same_rotation(s, q)
    assert close(rot.quaternion_normalize(7.0 * q), q)


def test_normalize_zero_is_finite():
    q = torch.zeros(4, dtype=F64, requires_grad=True)
    out = rot.quaternion_normalize(q)
    out.sum().backward()
    assert torch.equal(out, torch.zeros(4, dtype=F64))
    assert q.grad.isfinite().all()


def test_random_quaternion():
    gen = torch.Generator().manual_seed(0)
    q = rot.random_quaternion((1000, 2), generator=gen, dtype=F64)
    assert q.shape == (1000, 2, 4) and q.dtype == F64
    assert torch.allclose(q.norm(dim=-1), torch.ones(1000, 2, dtype=F64))
    # Uniform on S^3: every coordinate has mean 0 and mean square 1/4.
    flat = q.reshape(-1, 4)
    assert flat.mean(0).abs().max() < 0.05
    assert (flat.square().mean(0) - 0.25).abs().max() < 0.03
    again = rot.random_quaternion((1000, 2), generator=torch.Generator().manual_seed(0), dtype=F64)
    assert torch.equal(q, again)
    assert rot.random_quaternion(3).shape == (3, 4)


# --- slerp -------------------------------------------------------------------


@fast
@given(quaternions(), quaternions())
def test_slerp_end_points(q0, q1):
    assume(abs(q0 @ q1) > 1e-6)
    assert close(rot.quaternion_slerp(q0, q1, 0.0), q0)
    assert same_rotation(rot.quaternion_slerp(q0, q1, 1.0), q1)


@fast
@given(quaternions(), quaternions())
def test_slerp_midpoint_halves_angle(q0, q1):
    mid = rot.quaternion_slerp(q0, q1, 0.5)
    total = rot.quaternion_geodesic_distance(q0, q1)
    assert abs(rot.quaternion_geodesic_distance(q0, mid) - total / 2) < TOL
    assert abs(rot.quaternion_geodesic_distance(mid, q1) - total / 2) < TOL


@fast
@given(quaternions(), quaternions())
def test_slerp_constant_speed(q0, q1):
    t = torch.linspace(0, 1, 11, dtype=F64)
    path = rot.quaternion_slerp(q0, q1, t)
    assert path.shape == (11, 4)
    assert torch.allclose(path.norm(dim=-1), torch.ones(11, dtype=F64))
    total = rot.quaternion_geodesic_distance(q0, q1)
    from_start = rot.quaternion_geodesic_distance(q0, path)
    steps = rot.quaternion_geodesic_distance(path[:-1], path[1:])
    assert close(from_start, t * total, 1e-9)
    assert close(steps, torch.full_like(steps, total / 10), 1e-9)


@fast
@given(quaternions(), quaternions(), st.floats(0.0, 1.0))
def test_slerp_takes_short_arc(q0, q1, t):
    assume(abs(q0 @ q1) > 1e-6)
    direct = rot.quaternion_slerp(q0, q1, t)
    flipped = rot.quaternion_slerp(q0, -q1, t)
    assert close(rot.quaternion_to_matrix(direct), rot.quaternion_to_matrix(flipped))
    total = rot.quaternion_geodesic_distance(q0, q1)
    assert total <= math.pi + TOL
    assert rot.quaternion_geodesic_distance(q0, direct) <= total + TOL


def test_slerp_near_parallel():
    q0 = rot.axis_angle_to_quaternion(torch.tensor([0.2, 0.1, -0.3], dtype=F64))
    for delta in [0.0, 1e-12, 1e-7, 1e-5, 1e-3]:
        dq = rot.axis_angle_to_quaternion(torch.tensor([delta, 0.0, 0.0], dtype=F64))
        q1 = rot.quaternion_multiply(q0, dq)
        t = torch.tensor([0.0, 0.25, 0.5, 1.0], dtype=F64)
        path = rot.quaternion_slerp(q0, q1, t)
        for n in range(4):
            step = rot.axis_angle_to_quaternion(torch.tensor([t[n] * delta, 0.0, 0.0], dtype=F64))
            assert torch.allclose(path[n], rot.quaternion_multiply(q0, step), atol=1e-15, rtol=0)


def test_slerp_t_shapes_and_broadcasting():
    gen = torch.Generator().manual_seed(1)
    q0 = rot.random_quaternion((2, 1), generator=gen, dtype=F64)
    q1 = rot.random_quaternion((3,), generator=gen, dtype=F64)
    t = torch.rand(2, 3, generator=gen, dtype=F64)
    out = rot.quaternion_slerp(q0, q1, t)
    assert out.shape == (2, 3, 4)
    assert torch.equal(out, rot.quaternion_slerp(q0, q1, t[..., None]))
    for a in range(2):
        for b in range(3):
            assert close(out[a, b], rot.quaternion_slerp(q0[a, 0], q1[b], t[a, b]))
    assert rot.quaternion_slerp(q0[0, 0], q1[0], torch.rand(5, 1, dtype=F64)).shape == (5, 4)


# --- geodesic distance -------------------------------------------------------


@fast
@given(quaternions(), quaternions())
def test_geodesic_quaternion_and_matrix_agree(a, b):
    d = rot.quaternion_geodesic_distance(a, b)
    assume(1e-4 < d < math.pi - 1e-4)
    dm = rot.matrix_geodesic_distance(rot.quaternion_to_matrix(a), rot.quaternion_to_matrix(b))
    assert abs(d - dm) < 1e-6


@fast
@given(quaternions(), quaternions())
def test_geodesic_symmetric_and_sign_invariant(a, b):
    d = rot.quaternion_geodesic_distance(a, b)
    assert 0 <= d <= math.pi
    assert abs(d - rot.quaternion_geodesic_distance(b, a)) < TOL
    assert abs(d - rot.quaternion_geodesic_distance(-a, b)) < TOL
    assert abs(d - rot.quaternion_geodesic_distance(a, -b)) < TOL
    assert rot.quaternion_geodesic_distance(a, -a) < TOL
    Ra, Rb = rot.quaternion_to_matrix(a), rot.quaternion_to_matrix(b)
    assert abs(rot.matrix_geodesic_distance(Ra, Rb) - rot.matrix_geodesic_distance(Rb, Ra)) < TOL


@pytest.mark.parametrize("n", range(4))
def test_geodesic_half_turn(n):
    q = rot.axis_angle_to_quaternion(math.pi * half_turns()[n])
    assert abs(rot.quaternion_geodesic_distance(IDENTITY_Q, q) - math.pi) < TOL
    R = rot.quaternion_to_matrix(q)
    assert abs(rot.matrix_geodesic_distance(torch.eye(3, dtype=F64), R) - math.pi) < 1e-5


def test_matrix_geodesic_equal_matrices_is_near_zero():
    R = rot.quaternion_to_matrix(rot.random_quaternion(5, dtype=F64))
    assert (rot.matrix_geodesic_distance(R, R) < 1e-5).all()
    R32 = R.float()
    assert (rot.matrix_geodesic_distance(R32, R32) < 1e-3).all()


# --- gradients ---------------------------------------------------------------


def test_gradcheck_quaternion_to_matrix():
    q = torch.randn(3, 4, dtype=F64, generator=torch.Generator().manual_seed(2)).requires_grad_()
    assert torch.autograd.gradcheck(rot.quaternion_to_matrix, (q,))


def test_gradcheck_rotation_6d_to_matrix():
    d6 = torch.randn(3, 6, dtype=F64, generator=torch.Generator().manual_seed(3)).requires_grad_()
    assert torch.autograd.gradcheck(rot.rotation_6d_to_matrix, (d6,))


def test_gradcheck_slerp():
    gen = torch.Generator().manual_seed(4)
    q0 = torch.randn(3, 4, dtype=F64, generator=gen).requires_grad_()
    q1 = torch.randn(3, 4, dtype=F64, generator=gen).requires_grad_()
    t = torch.rand(3, dtype=F64, generator=gen).requires_grad_()
    assert torch.autograd.gradcheck(rot.quaternion_slerp, (q0, q1, t))


def test_gradcheck_conversions():
    gen = torch.Generator().manual_seed(5)
    R = rot.quaternion_to_matrix(rot.random_quaternion(3, generator=gen, dtype=F64))
    v = torch.randn(3, 3, dtype=F64, generator=gen)
    q = rot.random_quaternion(3, generator=gen, dtype=F64)
    assert torch.autograd.gradcheck(rot.matrix_to_quaternion, (R.requires_grad_(),))
    assert torch.autograd.gradcheck(rot.axis_angle_to_quaternion, (v.requires_grad_(),))
    assert torch.autograd.gradcheck(rot.quaternion_to_axis_angle, (q.requires_grad_(),))
    assert torch.autograd.gradcheck(lambda m: rot.matrix_to_euler(m, "ZXY"), (R,))
    assert torch.autograd.gradcheck(rot.quaternion_geodesic_distance, (q, q.detach().flip(0)))


def _grads(fn, *inputs):
    inputs = [x.detach().clone().requires_grad_() for x in inputs]
    fn(*inputs).sum().backward()
    return [x.grad for x in inputs]


SINGULAR_CASES = {
    "matrix_geodesic_same": (rot.matrix_geodesic_distance, torch.eye(3), torch.eye(3)),
    "quaternion_geodesic_same": (rot.quaternion_geodesic_distance, IDENTITY_Q, IDENTITY_Q),
    "quaternion_geodesic_opposite": (rot.quaternion_geodesic_distance, IDENTITY_Q, -IDENTITY_Q),
    "axis_angle_of_identity": (rot.quaternion_to_axis_angle, IDENTITY_Q),
    "axis_angle_of_zero": (rot.axis_angle_to_quaternion, torch.zeros(3)),
    "axis_angle_matrix_identity": (rot.matrix_to_axis_angle, torch.eye(3)),
    "matrix_to_quaternion_identity": (rot.matrix_to_quaternion, torch.eye(3)),
    "matrix_to_quaternion_half_turn": (rot.matrix_to_quaternion, torch.diag(torch.tensor([1.0, -1, -1]))),
    "matrix_to_euler_identity": (lambda m: rot.matrix_to_euler(m, "XYZ"), torch.eye(3)),
    "slerp_same": (lambda a, b: rot.quaternion_slerp(a, b, 0.3), IDENTITY_Q, IDENTITY_Q),
    "slerp_opposite": (lambda a, b: rot.quaternion_slerp(a, b, 0.3), IDENTITY_Q, -IDENTITY_Q),
    "6d_identity": (rot.rotation_6d_to_matrix, torch.tensor([1.0, 0, 0, 0, 1, 0])),
}


@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize("case", list(SINGULAR_CASES))
def test_gradients_finite_at_singular_points(case, dtype):
    fn, *inputs = SINGULAR_CASES[case]
    for grad in _grads(fn, *(x.to(dtype) for x in inputs)):
        assert grad is not None and grad.isfinite().all()


def test_axis_angle_gradient_at_zero_is_exact():
    (grad,) = _grads(lambda v: rot.axis_angle_to_quaternion(v)[1], torch.zeros(3, dtype=F64))
    assert torch.allclose(grad, torch.tensor([0.5, 0.0, 0.0], dtype=F64))
    (grad,) = _grads(lambda q: rot.quaternion_to_axis_angle(q)[0], IDENTITY_Q)
    assert torch.allclose(grad, torch.tensor([0.0, 2.0, 0.0, 0.0], dtype=F64))


# --- shapes, dtypes, errors --------------------------------------------------

BATCH = (2, 3, 5)


def _batch_calls():
    gen = torch.Generator().manual_seed(6)
    q = rot.random_quaternion(BATCH, generator=gen, dtype=F64)
    q2 = rot.random_quaternion(BATCH, generator=gen, dtype=F64)
    R = rot.quaternion_to_matrix(q)
    v = torch.randn(BATCH + (3,), generator=gen, dtype=F64)
    t = torch.rand(BATCH, generator=gen, dtype=F64)
    return {
        "quaternion_to_matrix": (lambda: rot.quaternion_to_matrix(q), (3, 3)),
        "matrix_to_quaternion": (lambda: rot.matrix_to_quaternion(R), (4,)),
        "matrix_to_rotation_6d": (lambda: rot.matrix_to_rotation_6d(R), (6,)),
        "rotation_6d_to_matrix": (lambda: rot.rotation_6d_to_matrix(R[..., :2].mT.flatten(-2)), (3, 3)),
        "quaternion_to_rotation_6d": (lambda: rot.quaternion_to_rotation_6d(q), (6,)),
        "rotation_6d_to_quaternion": (lambda: rot.rotation_6d_to_quaternion(R[..., :2].mT.flatten(-2)), (4,)),
        "axis_angle_to_quaternion": (lambda: rot.axis_angle_to_quaternion(v), (4,)),
        "quaternion_to_axis_angle": (lambda: rot.quaternion_to_axis_angle(q), (3,)),
        "axis_angle_to_matrix": (lambda: rot.axis_angle_to_matrix(v), (3, 3)),
        "matrix_to_axis_angle": (lambda: rot.matrix_to_axis_angle(R), (3,)),
        "euler_to_matrix": (lambda: rot.euler_to_matrix(v, "zxy"), (3, 3)),
        "matrix_to_euler": (lambda: rot.matrix_to_euler(R, "YZX"), (3,)),
        "euler_to_quaternion": (lambda: rot.euler_to_quaternion(v, "XZY"), (4,)),
        "quaternion_to_euler": (lambda: rot.quaternion_to_euler(q, "ZYX"), (3,)),
        "quaternion_multiply": (lambda: rot.quaternion_multiply(q, q2), (4,)),
        "quaternion_invert": (lambda: rot.quaternion_invert(q), (4,)),
        "quaternion_normalize": (lambda: rot.quaternion_normalize(q), (4,)),
        "quaternion_standardize": (lambda: rot.quaternion_standardize(q), (4,)),
        "quaternion_apply": (lambda: rot.quaternion_apply(q, v), (3,)),
        "quaternion_slerp": (lambda: rot.quaternion_slerp(q, q2, t), (4,)),
        "quaternion_geodesic_distance": (lambda: rot.quaternion_geodesic_distance(q, q2), ()),
        "matrix_geodesic_distance": (lambda: rot.matrix_geodesic_distance(R, R), ()),
    }


def test_every_public_function_is_covered():
    assert set(_batch_calls()) | {"random_quaternion"} == set(rot.__all__)


@pytest.mark.parametrize("name", list(_batch_calls()))
def test_batch_shapes(name):
    call, trailing = _batch_calls()[name]
    out = call()
    assert out.shape == BATCH + trailing
    assert out.dtype == F64


def test_batch_matches_elementwise():
    gen = torch.Generator().manual_seed(8)
    q = rot.random_quaternion(BATCH, generator=gen, dtype=F64)
    q2 = rot.random_quaternion(BATCH, generator=gen, dtype=F64)
    t = torch.rand(BATCH, generator=gen, dtype=F64)
    R = rot.quaternion_to_matrix(q)
    euler = rot.matrix_to_euler(R, "YZX")
    path = rot.quaternion_slerp(q, q2, t)
    for n in [(0, 0, 0), (1, 2, 4), (0, 1, 3)]:
        assert close(R[n], rot.quaternion_to_matrix(q[n]), 1e-15)
        assert close(euler[n], rot.matrix_to_euler(R[n], "YZX"), 1e-15)
        assert close(path[n], rot.quaternion_slerp(q[n], q2[n], t[n]), 1e-15)


def test_leading_shape_quaternion_round_trip():
    q = rot.random_quaternion((2, 3, 5), dtype=F64)
    back = rot.matrix_to_quaternion(rot.quaternion_to_matrix(q))
    assert close(back, rot.quaternion_standardize(q))


def test_broadcasting_pairs():
    gen = torch.Generator().manual_seed(7)
    a = rot.random_quaternion((2, 1), generator=gen, dtype=F64)
    b = rot.random_quaternion((1, 3), generator=gen, dtype=F64)
    ab = rot.quaternion_multiply(a, b)
    assert ab.shape == (2, 3, 4)
    assert close(ab[1, 2], rot.quaternion_multiply(a[1, 0], b[0, 2]))
    assert rot.quaternion_geodesic_distance(a, b).shape == (2, 3)
    Ra, Rb = rot.quaternion_to_matrix(a), rot.quaternion_to_matrix(b)
    assert rot.matrix_geodesic_distance(Ra, Rb).shape == (2, 3)
    v = torch.randn(4, 1, 1, 3, generator=gen, dtype=F64)
    assert rot.quaternion_apply(a, v).shape == (4, 2, 1, 3)
    assert rot.quaternion_slerp(a, b, 0.5).shape == (2, 3, 4)


def test_float32_is_kept():
    q = rot.random_quaternion((4,), dtype=torch.float32)
    for out in [
        rot.quaternion_to_matrix(q),
        rot.matrix_to_quaternion(rot.quaternion_to_matrix(q)),
        rot.quaternion_to_axis_angle(q),
        rot.matrix_to_euler(rot.quaternion_to_matrix(q), "ZXY"),
        rot.quaternion_slerp(q, q.flip(0), 0.5),
        rot.quaternion_geodesic_distance(q, q.flip(0)),
    ]:
        assert out.dtype == torch.float32
    R = rot.quaternion_to_matrix(q)
    assert torch.allclose(rot.quaternion_to_matrix(rot.matrix_to_quaternion(R)), R, atol=1e-6)


BAD_SHAPES = [
    (rot.quaternion_to_matrix, (torch.zeros(3),)),
    (rot.quaternion_to_matrix, (torch.zeros(()),)),
    (rot.matrix_to_quaternion, (torch.zeros(3, 4),)),
    (rot.matrix_to_quaternion, (torch.zeros(9),)),
    (rot.matrix_to_rotation_6d, (torch.zeros(2, 3),)),
    (rot.rotation_6d_to_matrix, (torch.zeros(2, 5),)),
    (rot.axis_angle_to_quaternion, (torch.zeros(4),)),
    (rot.quaternion_to_axis_angle, (torch.zeros(3),)),
    (lambda x: rot.euler_to_matrix(x, "XYZ"), (torch.zeros(2),)),
    (lambda x: rot.matrix_to_euler(x, "XYZ"), (torch.zeros(3, 2),)),
    (rot.quaternion_multiply, (torch.zeros(4), torch.zeros(3))),
    (rot.quaternion_apply, (torch.zeros(4), torch.zeros(4))),
    (rot.quaternion_slerp, (torch.zeros(3), torch.zeros(4), 0.5)),
    (rot.quaternion_geodesic_distance, (torch.zeros(4), torch.zeros(5))),
    (rot.matrix_geodesic_distance, (torch.eye(3), torch.zeros(3, 4))),
    (rot.quaternion_invert, (torch.zeros(2),)),
    (rot.quaternion_standardize, (torch.zeros(2),)),
    (rot.quaternion_normalize, (torch.zeros(2),)),
]


@pytest.mark.parametrize(("fn", "args"), BAD_SHAPES)
def test_bad_trailing_shape(fn, args):
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., .*\), got"):
        fn(*args)
