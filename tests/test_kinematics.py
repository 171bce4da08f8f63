import numpy as np
import pytest
import torch

from betweener.core.kinematics import forward_kinematics, global_to_local, local_to_global
from betweener.core.rotations import quaternion_to_matrix, random_quaternion
from betweener.formats.bvh import read_bvh
from betweener.formats.motion import Motion


def _elementary(axis: str, deg: np.ndarray) -> np.ndarray:
    """(T,) degrees -> (T, 3, 3) rotation about one axis (column vectors)."""
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == "X":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "Y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(m), (0, 1), (-2, -1))


def independent_fk(path) -> dict[str, np.ndarray]:
    """Global joint positions (T, 3) in meters per joint name, straight from the
    channels: translation = position channels (else OFFSET), rotation = the
    product of the rotation channels in file order."""
    b = read_bvh(path)
    t = b.num_frames
    glob_r, glob_p, out = [], [], {}
    col = 0
    for j, name in enumerate(b.names):
        trans = np.broadcast_to(b.offsets[j], (t, 3)).copy()
        rot = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()
        for ch in b.channels[j]:
            v = b.motion[:, col]
            col += 1
            if ch.endswith("position"):
                trans[:, "XYZ".index(ch[0])] = v
            else:
                rot = rot @ _elementary(ch[0], v)
        p = b.parents[j]
        if p < 0:
            gr, gp = rot, trans
        else:
            gr = glob_r[p] @ rot
            gp = glob_p[p] + np.einsum("tij,tj->ti", glob_r[p], trans)
        glob_r.append(gr)
        glob_p.append(gp)
        out[name] = gp
    return out


def test_fk_matches_independent_implementation_on_samples(samples):
    for path in samples:
        motion = Motion.from_bvh(read_bvh(path))
        _, gpos = motion.global_transforms()
        expected = independent_fk(path)
        assert motion.skeleton.joints[0] == "Hips"  # the static joint_Root is dropped
        for j, name in enumerate(motion.skeleton.joints):
            np.testing.assert_allclose(gpos[:, j], expected[name], atol=1e-5, err_msg=f"{path.name} {name}")


def _random_chain(j=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    parents = [-1] + [int(torch.randint(0, i, (1,), generator=g)) for i in range(1, j)]
    offsets = torch.randn(j, 3, generator=g, dtype=torch.float64)
    return parents, offsets


def test_fk_single_bone_by_hand():
    # root at (1, 0, 0) turned 90 degrees about Z; the child sits 1 m along the root's x axis
    parents = [-1, 0]
    offsets = torch.tensor([[0.0, 0, 0], [1.0, 0, 0]], dtype=torch.float64)
    rz = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    lrot = torch.stack([rz, torch.eye(3, dtype=torch.float64)])
    grot, gpos = forward_kinematics(lrot, torch.tensor([1.0, 0, 0], dtype=torch.float64), offsets, parents)
    torch.testing.assert_close(gpos[1], torch.tensor([1.0, 1.0, 0], dtype=torch.float64))
    torch.testing.assert_close(grot[1], rz)


def test_global_to_local_inverts_local_to_global():
    parents, offsets = _random_chain()
    lrot = quaternion_to_matrix(random_quaternion((4, 5, len(parents)), dtype=torch.float64))
    grot = local_to_global(lrot, parents)
    torch.testing.assert_close(global_to_local(grot, parents), lrot)
    grot_fk, _ = forward_kinematics(lrot, torch.zeros(4, 5, 3, dtype=torch.float64), offsets, parents)
    torch.testing.assert_close(grot_fk, grot)


def test_fk_keeps_bone_lengths_and_batches():
    parents, offsets = _random_chain()
    lrot = quaternion_to_matrix(random_quaternion((2, 3, len(parents)), dtype=torch.float64))
    root = torch.randn(2, 3, 3, dtype=torch.float64)
    _, gpos = forward_kinematics(lrot, root, offsets, parents)
    assert gpos.shape == (2, 3, len(parents), 3)
    for j, p in enumerate(parents[1:], start=1):
        torch.testing.assert_close((gpos[..., j, :] - gpos[..., p, :]).norm(dim=-1),
                                   offsets[j].norm().expand(2, 3))


def test_fk_gradients_flow_to_rotations():
    parents, offsets = _random_chain()
    lrot = quaternion_to_matrix(random_quaternion((len(parents),), dtype=torch.float64)).requires_grad_()
    _, gpos = forward_kinematics(lrot, torch.zeros(3, dtype=torch.float64), offsets, parents)
    gpos.sum().backward()
    assert torch.isfinite(lrot.grad).all() and lrot.grad.abs().sum() > 0


def test_fk_rejects_wrong_shapes():
    with pytest.raises(ValueError, match="expected"):
        forward_kinematics(torch.zeros(5, 3, 3), torch.zeros(3), torch.zeros(4, 3), [-1, 0, 1, 2])


def test_global_positions_equal_fk_positions():
    from betweener.core.kinematics import global_positions

    parents = [-1, 0, 1, 2, 1, 4, 0, 6]
    g = torch.Generator().manual_seed(5)
    local = quaternion_to_matrix(random_quaternion((4, 6, 8), generator=g, dtype=torch.float64))
    root = torch.randn(4, 6, 3, generator=g, dtype=torch.float64)
    offsets = torch.randn(8, 3, generator=g, dtype=torch.float64)
    grot, gpos = forward_kinematics(local, root, offsets, parents)
    torch.testing.assert_close(global_positions(grot, root, offsets, parents), gpos)


# ---- the NumPy twin (kinematics_np.py) against the torch versions, float64 ------------------

def _rotations_and_vectors(seed=0):
    """Random quaternions (64, 4), not normalised, and axis-angle vectors (64, 3): angles over
    (0, pi), some tiny (the series branch), some near pi (the quaternion branch), and 0."""
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(64, 4, generator=g, dtype=torch.float64) * 3
    axis = torch.nn.functional.normalize(torch.randn(64, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = torch.rand(64, 1, generator=g, dtype=torch.float64) * (np.pi - 1e-3)
    angle[:6, 0] = torch.tensor([0.0, 1e-12, 1e-8, 1e-5, 2e-4, 1e-3], dtype=torch.float64)
    angle[6:10, 0] = torch.tensor([2.7, 3.0, 3.1, np.pi - 1e-6], dtype=torch.float64)
    return q, axis * angle


def test_numpy_rotation_conversions_match_the_torch_ones():
    """To rounding (1e-12; they differ by a few 1e-16), in both branches of matrix_to_axis_angle:
    the trace's (every angle below ~2.69 rad) and the quaternion's (some angle near pi)."""
    from betweener.core import kinematics_np as knp
    from betweener.core.rotations import (
        axis_angle_to_matrix,
        matrix_to_axis_angle,
        matrix_to_quaternion,
        quaternion_standardize,
    )

    def close(a, b):
        np.testing.assert_allclose(a, b.numpy() if isinstance(b, torch.Tensor) else b, atol=1e-12, rtol=0)

    q, v = _rotations_and_vectors()
    R, Rv = quaternion_to_matrix(q), axis_angle_to_matrix(v)
    close(knp.quaternion_to_matrix(q.numpy()), R)
    close(knp.matrix_to_quaternion(R.numpy()), matrix_to_quaternion(R))
    close(knp.axis_angle_to_matrix(v.numpy()), Rv)
    close(knp.matrix_to_axis_angle(Rv.numpy()[:6]), matrix_to_axis_angle(Rv[:6]))      # near 0: the trace
    close(knp.matrix_to_axis_angle(Rv.numpy()[10:]), matrix_to_axis_angle(Rv[10:]))    # below 2.69 rad: the trace
    close(knp.matrix_to_axis_angle(Rv.numpy()), matrix_to_axis_angle(Rv))              # near pi: the quaternion
    # round trips: quaternion -> matrix -> canonical unit quaternion, axis-angle -> matrix -> axis-angle
    close(knp.matrix_to_quaternion(knp.quaternion_to_matrix(q.numpy())),
          quaternion_standardize(torch.nn.functional.normalize(q, dim=-1)))
    close(knp.matrix_to_axis_angle(knp.axis_angle_to_matrix(v.numpy())), v)
    close(knp.matrix_to_axis_angle(knp.axis_angle_to_matrix(v.numpy()[10:])), v[10:])
    assert knp.matrix_to_quaternion(R.numpy()).shape == (64, 4) and knp.quaternion_to_matrix(q.numpy()).shape == (64, 3, 3)


def test_numpy_vector_helpers():
    from betweener.core import kinematics_np as knp

    g = np.random.default_rng(0)
    u, v, m = g.normal(size=(5, 3)), g.normal(size=(5, 3)), g.normal(size=(5, 3, 3))
    np.testing.assert_allclose(knp.skew(v) @ u[..., None], np.cross(v, u)[..., None], atol=1e-15)
    np.testing.assert_allclose(knp.matrix_apply(m, u), np.einsum("nij,nj->ni", m, u), atol=1e-15)
    np.testing.assert_allclose(knp.dot(u, v), np.einsum("ni,ni->n", u, v), atol=1e-15)
    np.testing.assert_allclose(knp.norm(u), np.linalg.norm(u, axis=-1), atol=1e-15)
    np.testing.assert_array_equal(knp.transpose(m), m.transpose(0, 2, 1))
    np.testing.assert_array_equal(knp.ancestry((-1, 0, 1, 0)), [[1, 0, 0, 0], [1, 1, 0, 0], [1, 1, 1, 0], [1, 0, 0, 1]])
    levels = knp.depth_levels((-1, 0, 1, 0, 3, 4))
    assert [(list(js), list(ps)) for js, ps in levels] == [([1, 3], [0, 0]), ([2, 4], [1, 3]), ([5], [4])]


def test_numpy_kinematics_match_the_torch_ones():
    from betweener.core import kinematics_np as knp

    parents, offsets = _random_chain(j=9, seed=3)
    g = torch.Generator().manual_seed(3)
    local = quaternion_to_matrix(random_quaternion((4, 5, len(parents)), generator=g, dtype=torch.float64))
    root = torch.randn(4, 5, 3, generator=g, dtype=torch.float64)
    grot, gpos = forward_kinematics(local, root, offsets, parents)
    before = local.numpy().copy()
    G, P = knp.forward_kinematics(local.numpy(), root.numpy(), offsets.numpy(), tuple(parents))
    np.testing.assert_allclose(G, grot.numpy(), atol=1e-13, rtol=0)
    np.testing.assert_allclose(P, gpos.numpy(), atol=1e-13, rtol=0)
    np.testing.assert_allclose(knp.local_to_global(local.numpy(), tuple(parents)), local_to_global(local, parents).numpy(),
                               atol=1e-13, rtol=0)
    np.testing.assert_allclose(knp.global_to_local(grot.numpy(), tuple(parents)), global_to_local(grot, parents).numpy(),
                               atol=1e-13, rtol=0)
    # round trip, and the inputs untouched
    np.testing.assert_allclose(knp.global_to_local(knp.local_to_global(local.numpy(), tuple(parents)), tuple(parents)),
                               local.numpy(), atol=1e-13, rtol=0)
    np.testing.assert_array_equal(local.numpy(), before)
