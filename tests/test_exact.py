"""The exact-constraint post-pass (exact.py) and options.exact of the request path."""

import json

import numpy as np
import pytest
import torch

from betweener.core import exact
from betweener.core.kinematics import forward_kinematics
from betweener.core.mapping import head_of
from betweener.core.rotations import (
    axis_angle_to_matrix,
    matrix_geodesic_distance,
    matrix_to_quaternion,
    quaternion_to_matrix,
)
from betweener.evaluation.metrics import mean_jerk
from betweener.formats.motion import Motion, load_motion
from betweener.models.registry import DEFAULT_CHECKPOINT
from betweener.rig.inference import request_from_motion
from betweener.rig.request import parse_request

D = torch.float64


def _rand(n, *shape, gen):
    return torch.randn(n, *shape, generator=gen, dtype=D)


# ---- a real motion -----------------------------------------------------------

T = 40
POSITIONS = [(8, "Hand_L"), (10, "Foot_R"), (12, "Head"), (14, "Hips"), (16, "Hand_R"), (20, "Foot_L"),
             (20, "Hand_L")]
ROTATIONS = [(12, "Head"), (16, "Hand_R"), (10, "Foot_R")]
RADIUS = 6


@pytest.fixture(scope="module")
def walk_motion(walk):
    return load_motion(walk).with_contacts()


@pytest.fixture(scope="module")
def generated(model, walk_motion):
    """A tiny model's answer to a 40-frame request: (local quats (T, J, 4), root (T, 3)); the
    paper's design in one pass, feet free, so these tests see the post-pass alone at work."""
    from betweener.models.skel_betweener import LEGACY, ModelConfig, SkelBetweener
    from betweener.rig.inference import Inbetweener

    sk = model.skeleton
    torch.manual_seed(0)
    net = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8, **LEGACY), sk.parents, sk.feet)
    torch.nn.init.normal_(net.decoder.net[-1].weight, std=0.05)
    r = parse_request(request_from_motion(walk_motion, 30, T, positions=POSITIONS), sk)
    m = Inbetweener(net, sk, lock_feet=False).run(r)
    return torch.tensor(m.local_rotations), torch.tensor(m.root_positions)


def _moved_targets(sk, q, root, seed=0, positions=POSITIONS, rotations=ROTATIONS):
    """Position targets moved 5-25 cm off the motion, rotation targets turned by up to 0.5 rad."""
    gen = torch.Generator().manual_seed(seed)
    offsets = torch.tensor(sk.offsets)
    grot, gpos = forward_kinematics(quaternion_to_matrix(q), root, offsets, sk.parents)
    j = sk.num_joints
    pt, pm = gpos.clone(), torch.zeros(T, j, dtype=torch.bool)
    rt, rm = grot.clone(), torch.zeros(T, j, dtype=torch.bool)
    for f, name in positions:
        d = _rand(1, 3, gen=gen)[0]
        length = 0.05 + 0.2 * torch.rand(1, generator=gen, dtype=D)
        pt[f, sk.index(name)] += d / d.norm() * length
        pm[f, sk.index(name)] = True
    for f, name in rotations:
        axis = _rand(1, 3, gen=gen)[0]
        angle = 0.5 * torch.rand(1, generator=gen, dtype=D)
        rt[f, sk.index(name)] = axis_angle_to_matrix(axis / axis.norm() * angle) @ rt[f, sk.index(name)]
        rm[f, sk.index(name)] = True
    return offsets, gpos, pt, pm, rt, rm


def test_moved_constraints_are_met_exactly_and_nothing_else_moves(model, generated):
    sk = model.skeleton
    q, root = generated
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root)
    pos_err, rot_err = exact.constraint_errors(q, root, offsets, sk.parents, pt, pm, rt, rm)
    assert pos_err.min() > 0.04 and rot_err.max() > 0.05                  # the motion misses them to begin with
    q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, rt, rm, keyframes=[0, T - 1],
                                       radius=RADIUS)
    pos_err, rot_err = exact.constraint_errors(q2, root2, offsets, sk.parents, pt, pm, rt, rm)
    assert pos_err.max() < 1e-3 and rot_err.max() < 0.01
    assert pos_err.max() < 1e-6 and rot_err.max() < 1e-6                   # in fact to rounding
    # keyframes, and every frame at least RADIUS from every constrained frame, are bit for bit the input
    frames = sorted({f for f, _ in POSITIONS + ROTATIONS})
    far = [t for t in range(T) if all(abs(t - f) >= RADIUS for f in frames)]
    assert 0 in far and T - 1 in far and len(far) > 10
    assert torch.equal(q2[far], q[far]) and torch.equal(root2[far], root[far])
    near = [t for t in range(T) if t not in far]
    assert not torch.equal(q2[near], q[near])
    # unit quaternions on the input's side of the sphere
    torch.testing.assert_close(q2.norm(dim=-1), torch.ones(T, sk.num_joints, dtype=D), atol=1e-12, rtol=0)
    assert ((q2 * q).sum(-1) > 0).all()


def test_rotation_constraint_alone_turns_only_the_joint_itself(model, generated):
    sk = model.skeleton
    q, root = generated
    offsets, _, pt, _, rt, rm = _moved_targets(sk, q, root)
    only = torch.zeros_like(rm)
    head = sk.index("Head")
    only[12, head] = True
    q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, rotation_targets=rt, rotation_mask=only,
                                       keyframes=[0, T - 1], radius=RADIUS)
    _, rot_err = exact.constraint_errors(q2, root2, offsets, sk.parents, rotation_targets=rt, rotation_mask=only)
    assert rot_err.max() < 1e-9
    others = [j for j in range(sk.num_joints) if j != head]
    assert torch.equal(q2[:, others], q[:, others]) and torch.equal(root2, root)


def _speeds(sk, q, root):
    _, gpos = forward_kinematics(quaternion_to_matrix(q), root, torch.tensor(sk.offsets), sk.parents)
    return gpos, (gpos[1:] - gpos[:-1]).norm(dim=-1)          # (T, J, 3), (T - 1, J) m per frame


@pytest.mark.parametrize("radius, smooth", [(8, True), (1, False)])
def test_corrections_fade_in_and_out_without_a_pop(model, generated, radius, smooth):
    """Per-frame joint speeds grow by no more than the correction spread over the radius.

    A raised cosine over r frames moves a joint by at most c * pi / (2 r) per
    frame for a correction of size c; with radius 1 (no falloff to speak of)
    the same bound fails, which shows it can.
    """
    sk = model.skeleton
    q, root = generated
    # a hand moved at two nearby frames (the two corrections combine), a foot and the head farther on
    spread_out = [(8, "Hand_L"), (11, "Hand_L"), (18, "Foot_R"), (26, "Head")]
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root, seed=3, positions=spread_out)
    hand = sk.index("Hand_L")
    pt[11, hand] = before[11, hand] + (pt[8, hand] - before[8, hand])     # dragged the same way at both
    q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=radius)
    gpos0, v0 = _speeds(sk, q, root)
    gpos1, v1 = _speeds(sk, q2, root2)
    correction = (gpos1 - gpos0).norm(dim=-1).max()                         # the largest joint displacement
    assert correction > 0.1
    bound = v0.max() + 2.0 * correction * np.pi / (2 * 8)
    accel0 = (gpos0[2:] - 2 * gpos0[1:-1] + gpos0[:-2]).norm(dim=-1).max()
    accel1 = (gpos1[2:] - 2 * gpos1[1:-1] + gpos1[:-2]).norm(dim=-1).max()
    accel_bound = accel0 + 2.0 * correction * np.pi ** 2 / (2 * 8 ** 2)
    assert (bool(v1.max() <= bound) and bool(accel1 <= accel_bound)) == smooth


def _mean_jerk(sk, q, root):
    total, count = mean_jerk(_speeds(sk, q, root)[0][None])
    return total / count


def _hand_moved(sk, q, root, offset, frame=20):
    """The generated motion's Hand_L as a position target at ``frame``, moved by ``offset`` (m):
    the offsets, targets (T, J, 3) and mask (T, J)."""
    offsets, before, _, _, _, _ = _moved_targets(sk, q, root)
    hand = sk.index("Hand_L")
    pm = torch.zeros(T, sk.num_joints, dtype=torch.bool)
    pm[frame, hand] = True
    pt = before.clone()
    pt[frame, hand] += torch.tensor(offset, dtype=D)
    return offsets, pt, pm


def test_a_big_correction_spreads_wider_and_smoother(model, generated):
    """With spread 2, a hand moved 25 cm spreads its correction over up to twice the radius, with
    less jerk, and still meets its target; a correction under SPREAD_SIZE is as wide as before,
    bit for bit."""
    sk = model.skeleton
    q, root = generated
    f = 20
    for size, wider in ((0.25, True), (0.5 * exact.SPREAD_SIZE, False)):
        offsets, pt, pm = _hand_moved(sk, q, root, [size, 0.0, 0.0], f)
        narrow = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS)
        wide = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS,
                                      spread=2.0)
        if not wider:
            assert all(torch.equal(a, b) for a, b in zip(narrow, wide))
            continue
        pos_err, _ = exact.constraint_errors(*wide, offsets, sk.parents, pt, pm)
        assert pos_err.max() < 1e-6
        moved = [t for t in range(T) if not torch.equal(wide[0][t], q[t])]
        assert min(moved) < f - RADIUS and f - min(moved) < 2 * RADIUS and max(moved) - f < 2 * RADIUS
        assert _mean_jerk(sk, *wide) < 0.8 * _mean_jerk(sk, *narrow)
    with pytest.raises(ValueError, match="spread"):
        exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], spread=0.5)


def test_apart_a_correction_widens_only_within_its_gap(model, generated):
    """With ``apart``, a big correction alone in the window widens as without it; beside another
    constrained frame fewer than ``radius`` frames away, neither widens: bit for bit the narrow pass."""
    sk = model.skeleton
    q, root = generated
    offsets, pt, pm = _hand_moved(sk, q, root, [0.25, 0.0, 0.0], 20)
    alone = [exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS,
                                    spread=2.0, apart=apart) for apart in (False, True)]
    assert all(torch.equal(a, b) for a, b in zip(*alone))
    hand = sk.index("Hand_R")
    pm[14, hand] = True
    pt[14, hand] += torch.tensor([0.0, 0.25, 0.0], dtype=D)
    narrow = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS)
    apart = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS,
                                   spread=2.0, apart=True)
    wide = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS,
                                  spread=2.0)
    assert all(torch.equal(a, b) for a, b in zip(narrow, apart))
    assert not torch.equal(narrow[0], wide[0])


def test_a_stiffer_joint_takes_less_of_the_correction(model, generated):
    """A hand moved 10 cm: with the spine and chest 10x stiffer they turn less and the arm more;
    the hand still meets its target; a stiffness of the wrong shape is refused."""
    sk = model.skeleton
    q, root = generated
    f = 20
    offsets, pt, pm = _hand_moved(sk, q, root, [0.0, 0.1, 0.0], f)
    trunk, arm = [sk.index("Spine"), sk.index("Chest")], [sk.index("UpperArm_L"), sk.index("LowerArm_L")]
    stiff = np.ones(sk.num_joints)
    stiff[trunk] = 10.0

    def turned(qs, joints):  # the largest change of these joints' local rotations at the frame (rad)
        return float(matrix_geodesic_distance(quaternion_to_matrix(qs[f, joints]), quaternion_to_matrix(q[f, joints])).max())

    plain = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS)
    stiffer = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS,
                                     stiffness=stiff)
    pos_err, _ = exact.constraint_errors(*stiffer, offsets, sk.parents, pt, pm)
    assert pos_err.max() < 1e-6
    assert turned(stiffer[0], trunk) < 0.5 * turned(plain[0], trunk)
    assert turned(stiffer[0], arm) > turned(plain[0], arm)
    with pytest.raises(ValueError, match="stiffness"):
        exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], stiffness=[1.0, 2.0])


def test_a_stiffer_root_turns_less_and_the_reach_pass_is_soft_on_the_trunk_below_the_head(model, generated):
    """A hand moved 10 cm: the root's turn takes less of it at root_turn 30 than at 1, the hand
    meets its target either way, and a root_turn that is not positive is refused. The pass that
    keeps the network's reach (reach_options) has REACH_TRUNK_STIFFNESS on the spine, chest and
    neck of the model's skeleton, whose head mapping.head_of finds; no head, no stiffness."""
    sk = model.skeleton
    q, root = generated
    f = 20
    offsets, pt, pm = _hand_moved(sk, q, root, [0.0, 0.1, 0.0], f)

    def root_turned(qs):  # the root's change of orientation at the frame (rad)
        return float(matrix_geodesic_distance(quaternion_to_matrix(qs[f, 0]), quaternion_to_matrix(q[f, 0])))

    supple, stiff = (exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=RADIUS,
                                            root_turn=turn) for turn in (1.0, 30.0))
    for out in (supple, stiff):
        assert exact.constraint_errors(*out, offsets, sk.parents, pt, pm)[0].max() < 1e-6
    assert root_turned(stiff[0]) < 0.5 * root_turned(supple[0])
    with pytest.raises(ValueError, match="root_turn"):
        exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], root_turn=0.0)

    head = head_of(sk.joints, sk.parents, sk.offsets)
    assert head == sk.index("Head")
    options = exact.reach_options(sk.parents, head)
    trunk = [sk.index(n) for n in ("Spine", "Chest", "Neck")]
    assert (options["stiffness"][trunk] == exact.REACH_TRUNK_STIFFNESS).all()
    assert (np.delete(options["stiffness"], trunk) == 1.0).all()
    assert options["radius"] == exact.REACH_RADIUS and options["root_turn"] == exact.REACH_ROOT_TURN
    assert exact.reach_options(sk.parents, None)["stiffness"] is None
    assert head_of(("a", "b", "c"), (-1, 0, 1), np.eye(3)) is None
    met = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], **options)
    assert exact.constraint_errors(*met, offsets, sk.parents, pt, pm)[0].max() < 1e-6


def test_damping_meets_a_lone_reach(model, generated):
    """Damped (REACH_DAMPING), a hand moved 10 cm is still met; a damping below DAMPING is refused."""
    sk = model.skeleton
    q, root = generated
    offsets, pt, pm = _hand_moved(sk, q, root, [0.0, 0.1, 0.0], 20)
    lone = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1],
                                  damping=exact.REACH_DAMPING)
    assert exact.constraint_errors(*lone, offsets, sk.parents, pt, pm)[0].max() < 1e-4
    with pytest.raises(ValueError, match="damping"):
        exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], damping=0.0)


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no bundled model")
def test_the_damped_reach_pass_is_continuous_in_its_motion(sample_cache, monkeypatch):
    """The returned motion's post-pass on sample windows with OOD constraints, its input motion's
    rotations moved by 1e-6: damped (reach_options), no joint moves 0.1 mm. Undamped, one window
    (both feet planted throughout, the neck and a shoulder pulled different ways 3 frames apart) is
    met only by ever larger cut steps that wander, and moves by centimetres (the control that shows
    these windows can tell). The constraints' seed is one where both hold for the bundled model
    (a later release without such a window needs another seed here): seed 4 held for steps 31,000
    to 53,250, but step 58,750's undamped pass moved only 2.4 mm there; with seed 5 it moves 4.6 cm
    (step 36,750's: 7 mm) and the damped pass 0.05 mm. It is not every window: with seed 6 the
    damped pass moved 8 mm (steps 31,000 and 58,750) and 3.6 cm (step 36,750) under the same nudge."""
    from betweener.data.cache import MotionCache
    from betweener.evaluation.evaluate import fixed_windows, product_motion
    from betweener.evaluation.protocols import protocol, sample_eval_constraints
    from betweener.rig import inference

    calls = []

    def recorded(*args, **kwargs):
        calls.append((args, kwargs))
        return exact.meet_constraints(*args, **kwargs)

    monkeypatch.setattr(inference, "meet_constraints", recorded)
    rig = inference.Inbetweener.load(backend="torch")
    (w,) = fixed_windows(MotionCache(sample_cache, "train"), 12, seed=3, batch=12)
    masks, tp, tr = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations), protocol("ood"),
                                            torch.Generator().manual_seed(5))
    product_motion(rig, w, masks, tp, tr, exact=False)
    assert len(calls) == 12 and all(k["damping"] == exact.REACH_DAMPING for _, k in calls)
    gen = torch.Generator().manual_seed(0)

    def moved(damping):  # (calls,) m: the most a joint moves
        out = []
        for (q, *rest), kwargs in calls:
            nudged = q + 1e-6 * torch.randn(q.shape, generator=gen, dtype=q.dtype)
            runs = [exact.meet_constraints(x / x.norm(dim=-1, keepdim=True), *rest, **dict(kwargs, damping=damping))
                    for x in (q, nudged)]
            a, b = (forward_kinematics(quaternion_to_matrix(lq), r, rest[1], rest[2])[1] for lq, r in runs)
            out.append(float((a - b).norm(dim=-1).max()))
        return np.array(out)

    assert moved(exact.REACH_DAMPING).max() < 1e-4
    assert moved(exact.DAMPING).max() > 1e-2


# ---- the request path --------------------------------------------------------

def _moved_request(motion, sk):
    req = request_from_motion(motion, 30, 30, positions=[(8, "Hand_L"), (14, "Foot_R"), (20, "Head")],
                              rotations=[(14, "Foot_R"), (11, "Hand_R")])
    gen = torch.Generator().manual_seed(5)
    for con in req["constraints"]:
        if "position" in con:
            d = _rand(1, 3, gen=gen)[0]
            con["position"] = (torch.tensor(con["position"], dtype=D) + d / d.norm() * 0.15).tolist()
        else:
            turn = axis_angle_to_matrix(torch.tensor([0.0, 0.4, 0.2], dtype=D))
            rot = turn @ quaternion_to_matrix(torch.tensor(con["rotation"], dtype=D))
            con["rotation"] = matrix_to_quaternion(rot).tolist()
    return req


def _request_errors(out, req, sk):
    pos, rot = np.asarray(out["positions"]), np.asarray(out["rotations"])
    grot, _ = forward_kinematics(quaternion_to_matrix(torch.tensor(rot)), torch.tensor(out["root_positions"]),
                                 torch.tensor(sk.offsets), sk.parents)
    pe = [np.linalg.norm(pos[c["frame"], sk.index(c["joint"])] - c["position"])
          for c in req["constraints"] if "position" in c]
    re = [float(matrix_geodesic_distance(grot[c["frame"], sk.index(c["joint"])],
                                         quaternion_to_matrix(torch.tensor(c["rotation"], dtype=D))))
          for c in req["constraints"] if "rotation" in c]
    return max(pe), max(re)


def test_exact_option_through_the_request_path(model, walk_motion):
    sk = model.skeleton
    req = _moved_request(walk_motion, sk)
    plain = model(req)
    assert model(dict(req, options={"exact": False})) == plain               # the default is unchanged
    assert min(_request_errors(plain, req, sk)) > 1e-3                        # the network alone misses
    out = model(dict(req, options={"exact": True}))
    pos_err, rot_err = _request_errors(out, req, sk)
    assert pos_err < 1e-3 and rot_err < 0.01
    rot, plain_rot = np.asarray(out["rotations"]), np.asarray(plain["rotations"])
    for f in (0, 29):   # keyframes exactly as sent
        key = req["keyframes"][0 if f == 0 else 1]
        assert np.array_equal(rot[f], [key["rotations"][n] for n in sk.joints])
        assert np.array_equal(np.asarray(out["root_positions"])[f], key["root_position"])
    assert not np.array_equal(rot[1:-1], plain_rot[1:-1])                    # the post-pass changed the motion
    back = Motion.from_json_dict(json.loads(json.dumps(out)), sk)            # a valid betweener.motion/1
    np.testing.assert_allclose(back.global_transforms()[1], np.asarray(out["positions"]), atol=1e-9)


def test_contradictory_targets_cost_only_their_least_error_and_hold_back_no_other(model, generated):
    """A hand and its elbow moved apart beyond the forearm's length: together they miss by the
    least any pose can (the excess, split between them); a head alone in its frame is still met."""
    sk = model.skeleton
    q, root = generated
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root, positions=[(20, "Head")], rotations=[])
    hand, elbow = sk.index("Hand_L"), sk.index("LowerArm_L")
    pt[12, hand] = before[12, hand] + torch.tensor([0.15, 0.0, 0.0], dtype=D)
    pt[12, elbow] = before[12, elbow] - torch.tensor([0.15, 0.0, 0.0], dtype=D)
    pm[12, [hand, elbow]] = True
    forearm = float(offsets[hand].norm())
    excess = float((pt[12, hand] - pt[12, elbow]).norm()) - forearm
    assert excess > 0.1
    q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, rt, rm, keyframes=[0, T - 1],
                                       radius=RADIUS)
    _, after = forward_kinematics(quaternion_to_matrix(q2), root2, offsets, sk.parents)
    errors = (after[12, [hand, elbow]] - pt[12, [hand, elbow]]).norm(dim=-1)
    assert abs(float(errors.sum()) - excess) < 1e-6 and abs(float(errors[0] - errors[1])) < 1e-6
    assert float((after[20, sk.index("Head")] - pt[20, sk.index("Head")]).norm()) < 1e-6


def test_nearby_constraints_share_one_smooth_correction(model, generated):
    """Constraints on consecutive frames, each moved its own way: the joint's path through them has
    far less jerk than when each frame is corrected alone (radius 1, no sharing)."""
    sk = model.skeleton
    q, root = generated
    frames = list(range(14, 24, 2))
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root, seed=7,
                                                     positions=[(f, "Hand_R") for f in frames], rotations=[])
    hand = sk.index("Hand_R")

    def jerk(radius):
        q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, T - 1], radius=radius)
        _, gpos = forward_kinematics(quaternion_to_matrix(q2), root2, offsets, sk.parents)
        assert float((gpos[frames, hand] - pt[frames, hand]).norm(dim=-1).max()) < 1e-6
        p = gpos[:, hand]
        return float((p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3]).norm(dim=-1).sum())

    assert jerk(RADIUS) < 0.5 * jerk(1)


def test_meet_constraints_refuses_a_constraint_on_a_keyframe(model, generated):
    sk = model.skeleton
    q, root = generated
    pm = torch.zeros(T, sk.num_joints, dtype=torch.bool)
    pm[0, 8] = True
    with pytest.raises(ValueError, match="keyframe"):
        exact.meet_constraints(q, root, torch.tensor(sk.offsets), sk.parents, torch.zeros(T, sk.num_joints, 3), pm,
                               keyframes=[0, T - 1])


def test_a_planted_foot_moved_by_a_constraint_moves_its_whole_plant(model, generated):
    sk = model.skeleton
    q, root = generated
    foot = sk.index("Foot_L")
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root, positions=[(18, "Foot_L")], rotations=[])
    pt[18, foot] = before[18, foot] + torch.tensor([0.03, 0.0, 0.02], dtype=D)   # along the ground, in reach
    shift = pt[18, foot] - before[18, foot]
    planted = torch.zeros(T, sk.num_joints, dtype=torch.bool)
    planted[12:25, foot] = True                                                    # one plant, frames 12-24

    def went(plants):
        q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, rt, rm, keyframes=[0, T - 1],
                                           radius=RADIUS, planted=plants)
        _, after = forward_kinematics(quaternion_to_matrix(q2), root2, offsets, sk.parents)
        torch.testing.assert_close(after[18, foot], pt[18, foot], atol=1e-6, rtol=0)   # met
        return (after[12:25, foot] - before[12:25, foot] - shift).norm(dim=-1)      # (13,) off the moved plant

    alone = went(None)
    assert float(alone[0]) > 0.9 * float(shift.norm())           # unplanted: the plant's ends stay behind
    along = went(planted)
    assert float(along.max()) < 0.1 * float(shift.norm()), along  # planted: the whole plant goes along


def test_a_keyed_plant_slides_its_foot_once_through_its_moved_constraints(model, generated):
    # a plant over the whole window holds both keyframes' feet; two constraints move its foot along
    # the ground, one way at frame 14, the other at 26: the foot slides once from each anchor to the
    # next (the least path any exact motion has), where holding it put and going to each constraint
    # and back slid it twice as far
    sk = model.skeleton
    q, root = generated
    foot = sk.index("Foot_L")
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root, positions=[(14, "Foot_L"), (26, "Foot_L")],
                                                     rotations=[])
    pt[14, foot] = before[14, foot] + torch.tensor([0.05, 0.0, 0.02], dtype=D)
    pt[26, foot] = before[26, foot] + torch.tensor([-0.03, 0.0, -0.02], dtype=D)
    planted = torch.zeros(T, sk.num_joints, dtype=torch.bool)
    planted[:, foot] = True
    q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, rt, rm, keyframes=[0, T - 1],
                                       radius=RADIUS, planted=planted)
    _, after = forward_kinematics(quaternion_to_matrix(q2), root2, offsets, sk.parents)
    torch.testing.assert_close(after[[14, 26], foot], pt[[14, 26], foot], atol=1e-6, rtol=0)   # met
    slid = (after[:, foot] - before[:, foot])[:, [0, 2]]                          # (T, 2) off the input's foot
    path = float((slid[1:] - slid[:-1]).norm(dim=-1).sum())
    anchors = torch.stack([torch.zeros(2, dtype=D), slid[14], slid[26], torch.zeros(2, dtype=D)])
    least = float((anchors[1:] - anchors[:-1]).norm(dim=-1).sum())
    assert path < 1.1 * least, (path, least)


def test_a_planted_foot_turns_toward_its_toes_constraint_and_slides_less(model, generated):
    # the toe's target is its own place turned 25 degrees about the foot: one toe bone from the
    # foot, so the plant does not shift, and the foot slides only on the frames where its limb is
    # free to meet the toe (shifted as far as the toe, the plant slid twice as far: 1.05x the toe's)
    sk = model.skeleton
    q, root = generated
    foot, toe = sk.index("Foot_L"), sk.index("Toes_L")
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root, positions=[(20, "Toes_L")], rotations=[])
    bone = before[20, toe] - before[20, foot]
    axis = torch.linalg.cross(bone, torch.tensor([0.0, 1.0, 0.0], dtype=D))
    pt[20, toe] = before[20, foot] + axis_angle_to_matrix(0.44 * axis / axis.norm()) @ bone
    planted = torch.zeros(T, sk.num_joints, dtype=torch.bool)
    planted[:, foot] = True
    q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, rt, rm, keyframes=[0, T - 1],
                                       radius=RADIUS, planted=planted)
    _, after = forward_kinematics(quaternion_to_matrix(q2), root2, offsets, sk.parents)
    torch.testing.assert_close(after[20, toe], pt[20, toe], atol=1e-6, rtol=0)   # met
    toe_moved = float((pt[20, toe] - before[20, toe]).norm())
    assert toe_moved > 0.02
    assert float((after[:, foot] - before[:, foot]).norm(dim=-1).max()) < 0.75 * toe_moved


def test_planted_feet_stay_where_they_were_while_the_rest_is_corrected(model, generated):
    sk = model.skeleton
    q, root = generated
    # the hips and a hand are moved (the hips carry both legs along), the left foot is planted throughout
    offsets, before, pt, pm, rt, rm = _moved_targets(sk, q, root, positions=[(14, "Hips"), (16, "Hand_R")],
                                                     rotations=[])
    planted = torch.zeros(T, sk.num_joints, dtype=torch.bool)
    foot = sk.index("Foot_L")
    planted[:, foot] = True
    free_q, free_root = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, rt, rm, keyframes=[0, T - 1],
                                               radius=RADIUS)
    q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, rt, rm, keyframes=[0, T - 1],
                                       radius=RADIUS, planted=planted)
    grot0, _ = forward_kinematics(quaternion_to_matrix(q), root, offsets, sk.parents)
    _, slid = forward_kinematics(quaternion_to_matrix(free_q), free_root, offsets, sk.parents)
    grot2, kept = forward_kinematics(quaternion_to_matrix(q2), root2, offsets, sk.parents)
    slide = float((slid[:, foot] - before[:, foot]).norm(dim=-1).max())
    assert slide > 0.02                                                            # without: the foot moves
    # with: it gives way a little (its rows are soft, PLANT_SOFTNESS) and keeps its turn
    assert float((kept[:, foot] - before[:, foot]).norm(dim=-1).max()) < 0.2 * slide
    torch.testing.assert_close(grot2[:, foot], grot0[:, foot], atol=1e-9, rtol=0)  # ... and keeps its turn
    pos_err, _ = exact.constraint_errors(q2, root2, offsets, sk.parents, pt, pm, rt, rm)
    assert pos_err.max() < 1e-6                                                    # the constraints still hold


# ---- bounded work: banded kernel, block-tridiagonal system -----------------------------------

def _dense_kernel(length, keys):
    """The kernel as a whole (T, T) matrix, as the post-pass once kept it: the inverse of
    D3' D3 + ALPHA I over the frames that are not keyframes, zero rows and columns at keyframes."""
    free = np.setdiff1d(np.arange(length), keys)
    d3 = np.diff(np.eye(length), 3, axis=0)
    q = d3.T @ d3 + exact.ALPHA * np.eye(length)
    k = np.zeros((length, length))
    k[np.ix_(free, free)] = np.linalg.inv(q[np.ix_(free, free)])
    return k


@pytest.mark.parametrize("length, keys, width", [(40, (0, 39), 5), (30, (0, 10, 11, 12, 29), 5),
                                                 (200, (0, 50, 199), 20), (12, (0, 11), 11), (5, (0,), 4),
                                                 (3, (), 2), (1, (), 0)])
def test_kernel_band_is_the_band_of_the_whole_kernel(length, keys, width):
    k = _dense_kernel(length, keys)
    expected = np.zeros((length, 2 * width + 1))
    for f in np.setdiff1d(np.arange(length), keys):
        for d in range(-width, width + 1):
            if 0 <= f + d < length:
                expected[f, width + d] = k[f + d, f] / k[f, f]
    band = exact._kernel_band(length, keys, width)
    np.testing.assert_allclose(band, expected, atol=1e-12, rtol=0)   # entries in [-1, 1]; they differ by ~1e-14
    assert not band.flags.writeable


def test_the_kernel_cache_is_bounded_by_bytes(monkeypatch):
    cache = exact._BytesCache(200_000)
    monkeypatch.setattr(exact, "_KERNELS", cache)
    first = exact._kernel_band(500, (0, 499), 5)                       # 500 x 11 floats: 44 kB
    assert exact._kernel_band(500, (0, 499), 5) is first
    for length in range(501, 510):
        exact._kernel_band(length, (0, length - 1), 5)
    assert cache.nbytes <= 200_000 and len(cache) == 4                 # the oldest went first
    again = exact._kernel_band(500, (0, 499), 5)
    assert again is not first and np.array_equal(again, first)
    big = exact._kernel_band(5000, (0, 4999), 5)                        # 440 kB: returned, not kept
    assert big.shape == (5000, 11) and cache.nbytes <= 200_000


def test_falloff_shapes_smooth_linear_and_constant():
    """Smooth is the raised cosine it always was, linear a triangle, constant 1 up to the radius;
    every shape is 0 at a keyframe stop, and each frame may have its own shape."""
    d = np.arange(21, dtype=np.float64) - 10
    smooth = exact.falloff([10], 21, 8).numpy()[0]
    assert np.array_equal(smooth, np.where(np.abs(d) < 8, 0.5 * (1 + np.cos(np.pi * d / 8)), 0.0))
    assert np.array_equal(exact.falloff([10], 21, 8, shape="smooth").numpy()[0], smooth)
    linear = exact.falloff([10], 21, 8, shape="linear").numpy()[0]
    assert linear[10] == 1 and linear[6] == linear[14] == 0.5 and linear[2] == linear[18] == 0
    np.testing.assert_allclose(linear, np.clip(1 - np.abs(d) / 8, 0, None), rtol=0, atol=1e-15)
    constant = exact.falloff([10], 21, 8, shape="constant").numpy()[0]
    assert (constant[3:18] == 1).all() and not constant[:3].any() and not constant[18:].any()
    both = exact.falloff([4, 10], 21, [3, 8], stops=[12], shape=["linear", "constant"]).numpy()
    np.testing.assert_allclose(both[0], np.clip(1 - np.abs(np.arange(21) - 4) / 3, 0, None), atol=1e-15)
    assert (both[1, 3:12] == 1).all() and not both[1, 12:].any() and not both[1, :3].any()   # stopped at 12
    with pytest.raises(ValueError, match="shape: unknown falloff 'cubic'"):
        exact.falloff([10], 21, 8, shape="cubic")


def test_room_is_each_frames_largest_span_left():
    g = np.random.default_rng(2)
    constrained = g.random(60) < 0.2
    span = np.where(g.random(60) < 0.3, np.inf, g.integers(1, 8, 60).astype(float))
    user = np.nonzero(constrained)[0]
    dense = (span[user, None] - np.abs(np.arange(60)[None, :] - user[:, None])).max(0)
    np.testing.assert_array_equal(exact._room(constrained, span), dense)


def test_the_block_solve_is_the_dense_solve(monkeypatch):
    """Many blocks (BLOCK_ROWS small): no row of block i reaches one of block i + 2, and block LU
    gives the dense system's solution."""
    monkeypatch.setattr(exact, "BLOCK_ROWS", 7)
    g = np.random.default_rng(1)
    length = 150
    frames = np.sort(g.choice(np.arange(1, length - 1), 50, replace=False))
    spans = np.where(g.random(50) < 0.5, 6.0, g.uniform(1, 6, 50))
    columns = exact._columns(frames, length, [0, length - 1], spans)
    row_frame = np.concatenate([np.repeat(np.arange(50), 3), np.repeat(np.sort(g.choice(50, 12)), 3)])
    system = exact._System(row_frame, columns)
    b, o = system.bounds, system.order
    assert len(b) - 1 > 5
    for i in range(len(b) - 3):
        assert not columns.at(row_frame[o[b[i]:b[i + 1]]], row_frame[o[b[i + 2]:b[i + 3]]]).any()
        assert not columns.at(row_frame[o[b[i + 2]:b[i + 3]]], row_frame[o[b[i]:b[i + 1]]]).any()
    jac = g.normal(size=(len(row_frame), 12))
    weighted = jac / g.uniform(1, 100, 12)
    diag = g.uniform(1e-3, 1e-1, len(row_frame))
    rhs = g.normal(size=len(row_frame))
    dense = (weighted @ jac.T) * columns.at(row_frame, row_frame) + np.diag(diag)
    expected = np.linalg.solve(dense, rhs)
    lam = system.solve(weighted, jac, diag, rhs)
    assert np.linalg.norm(lam - expected) < 1e-9 * np.linalg.norm(expected)


def test_many_blocks_give_the_motion_of_one(monkeypatch, model, generated):
    """The 40-frame request's 30 rows are one block; cut into blocks of a frame or two, the solve
    gives the same motion to rounding."""
    sk = model.skeleton
    q, root = generated
    offsets, _, pt, pm, rt, rm = _moved_targets(sk, q, root)
    args = (q, root, offsets, sk.parents, pt, pm, rt, rm)
    one = exact.meet_constraints(*args, keyframes=[0, T - 1], radius=RADIUS)
    monkeypatch.setattr(exact, "BLOCK_ROWS", 3)
    many = exact.meet_constraints(*args, keyframes=[0, T - 1], radius=RADIUS)
    torch.testing.assert_close(many[0], one[0], atol=1e-10, rtol=0)
    torch.testing.assert_close(many[1], one[1], atol=1e-10, rtol=0)


def test_a_long_window_with_many_constraints_takes_little_memory(walk_motion):
    """3,000 frames, a hand held 3.6 cm off over 400 frames and the head moved every 250 frames:
    every constraint met, far frames untouched, in tens of MB (the whole (T, T) kernel alone was
    72 MB; the dense system of the 1,230 rows another 12 MB, several times over)."""
    import tracemalloc

    sk = walk_motion.skeleton
    t = 3000
    reps = -(-t // walk_motion.num_frames)
    q = torch.tensor(np.concatenate([walk_motion.local_rotations] * reps)[:t])
    root = torch.tensor(np.concatenate([walk_motion.root_positions] * reps)[:t])
    offsets = torch.tensor(sk.offsets)
    _, gpos = forward_kinematics(quaternion_to_matrix(q), root, offsets, sk.parents)
    pm, pt = torch.zeros(t, sk.num_joints, dtype=torch.bool), gpos.clone()
    hand, head = sk.index("Hand_R"), sk.index("Head")
    pm[1000:1400, hand] = True
    pt[1000:1400, hand] += torch.tensor([0.0, 0.03, 0.02], dtype=D)
    heads = [f for f in range(100, t, 250) if not 990 < f < 1410]
    pm[heads, head] = True
    pt[heads, head] += torch.tensor([0.05, 0.0, 0.0], dtype=D)
    tracemalloc.start()
    try:
        q2, root2 = exact.meet_constraints(q, root, offsets, sk.parents, pt, pm, keyframes=[0, t - 1])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 48 * 2 ** 20, peak / 2 ** 20
    pos_err, _ = exact.constraint_errors(q2, root2, offsets, sk.parents, pt, pm)
    assert pos_err.max() < 1e-6
    near = torch.zeros(t, dtype=torch.bool)
    for f in pm.any(-1).nonzero()[:, 0].tolist():
        near[max(0, f - RADIUS + 1):f + RADIUS] = True
    assert torch.equal(q2[~near], q[~near]) and torch.equal(root2[~near], root[~near])


def test_kept_reach_meets_a_near_constraint_keeps_a_far_reach_and_is_continuous_between():
    """Without options.exact the post-pass meets a constraint the motion came within NEAR of, keeps
    the motion's reach from 2 NEAR away, and moves continuously in between (a drag does not jump)."""
    target = torch.zeros(3, dtype=torch.float64)
    along = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    distances = torch.linspace(0.0, 4 * exact.NEAR, 401, dtype=torch.float64)
    reached = distances[:, None] * along                                          # (N, 3)
    kept = exact.kept_reach(reached, target.expand_as(reached))
    assert torch.equal(kept[distances <= exact.NEAR], target.expand(int((distances <= exact.NEAR).sum()), 3))
    assert torch.equal(kept[distances >= 2 * exact.NEAR], reached[distances >= 2 * exact.NEAR])
    assert (kept[1:] - kept[:-1]).norm(dim=-1).max() <= 3 * (distances[1] - distances[0]) + 1e-12  # at most 3x the drag
