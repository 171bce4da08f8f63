import json
import math
import os

import numpy as np
import pytest
import torch

from betweener.core.rotations import euler_to_matrix, matrix_geodesic_distance, quaternion_to_matrix
from betweener.core.skeleton import Skeleton
from betweener.rig.inference import Inbetweener
from betweener.rig.request import RequestError
from betweener.rig.session import Pose, Rig, continuous_euler


class Counting:
    """An Inbetweener that counts the windows it runs."""

    def __init__(self, inner: Inbetweener):
        self.inner, self.skeleton, self.fps, self.calls = inner, inner.skeleton, inner.fps, 0
        self.neutral_pose = inner.neutral_pose

    def run(self, r):
        self.calls += 1
        return self.inner.run(r)


def _edits(rig: Rig):
    """A sequence of edits of every kind."""
    sk = rig.skeleton
    foot = sk.joints[sk.feet[0]]
    mid = rig.pose(0)
    yield lambda: rig.set_constraint(10, sk.joints[-1], "position", [0.3, 1.1, 0.5])
    yield lambda: rig.set_radius(10, sk.joints[-1], "position", 3)
    yield lambda: rig.set_falloff(10, sk.joints[-1], "position", "linear")
    yield lambda: rig.set_constraint(12, sk.joints[5], "rotation", [0.98, 0.0, 0.17, 0.0])
    yield lambda: rig.set_constraint(0, foot, "contact", True)
    yield lambda: rig.set_keyframe(15, Pose(mid.rotations, (0.0, 0.9, 0.4)))
    yield lambda: rig.remove_constraint(12, sk.joints[5], "rotation")
    yield lambda: rig.set_frames(40)
    yield lambda: rig.remove_keyframe(15)


def test_undo_and_redo_restore_every_state_exactly(model):
    rig = Rig.new(model)
    states = [rig.to_project()]
    for edit in _edits(rig):
        edit()
        states.append(rig.to_project())
    assert len({json.dumps(s) for s in states}) == len(states)  # every edit changed something
    for want in reversed(states[:-1]):
        assert rig.undo() is not None
        assert rig.to_project() == want
    assert rig.undo() is None
    for want in states[1:]:
        assert rig.redo() is not None
        assert rig.to_project() == want
    assert rig.redo() is None
    # a new edit after an undo drops the redo stack
    rig.undo()
    rig.set_constraint(3, rig.skeleton.joints[2], "position", [0.0, 1.0, 0.0])
    assert rig.redo() is None


def test_a_whole_drag_is_one_undo_step(model):
    rig = Rig.new(model)
    joint = rig.skeleton.joints[3]
    rig.set_constraint(5, joint, "position", [0.0, 1.0, 0.0])
    before = rig.to_project()
    for i in range(20):
        rig.set_constraint(8, joint, "position", [0.01 * i, 1.0, 0.2], drag="drag-1")
        rig.set_constraint(5, joint, "position", [0.0, 1.0, 0.01 * i], drag="drag-1")
    assert rig.constraints()[1]["position"] == [0.19, 1.0, 0.2]
    rig.undo()
    assert rig.to_project() == before
    rig.redo()
    assert rig.constraints()[1]["position"] == [0.19, 1.0, 0.2]
    assert rig.constraints()[0]["position"] == [0.0, 1.0, 0.19]
    # a different drag id starts a new step
    rig.set_constraint(8, joint, "position", [1.0, 1.0, 1.0], drag="drag-2")
    rig.undo()
    assert rig.constraints()[1]["position"] == [0.19, 1.0, 0.2]


@pytest.mark.parametrize("call, field", [
    (lambda r: r.set_constraint(3, "NoSuchJoint", "position", [0, 1, 0]), "joint"),
    (lambda r: r.set_constraint(30, r.skeleton.joints[1], "position", [0, 1, 0]), "frame"),
    (lambda r: r.set_constraint(-1, r.skeleton.joints[1], "position", [0, 1, 0]), "frame"),
    (lambda r: r.set_constraint(3, r.skeleton.joints[1], "position", [0, math.nan, 0]), "finite"),
    (lambda r: r.set_constraint(3, r.skeleton.joints[1], "rotation", [0, 0, 0, 0]), "zero"),
    (lambda r: r.set_constraint(3, r.skeleton.joints[1], "position", [0, 1]), "3 numbers"),
    (lambda r: r.set_constraint(3, r.skeleton.joints[0], "contact", True), "not a foot"),
    (lambda r: r.set_constraint(0, r.skeleton.joints[1], "position", [0, 1, 0]), "keyframe"),
    (lambda r: r.set_constraint(3, r.skeleton.joints[1], "velocity", [0, 1, 0]), "kind"),
    (lambda r: r.remove_keyframe(0), "cannot be removed"),
    (lambda r: r.remove_keyframe(7), "not a keyframe"),
    (lambda r: r.set_keyframe(4, {"root_position": [0, 1, 0], "rotations": {}}), "missing joints"),
    (lambda r: r.set_frames(1), "frames"),
    (lambda r: r.keyframe_from_take("nope", 0, 4), "unknown take"),
])
def test_bad_edits_are_refused_and_change_nothing(model, call, field):
    rig = Rig.new(model)
    rig.set_constraint(3, rig.skeleton.joints[2], "position", [0.0, 1.0, 0.0])
    before, steps = rig.to_project(), len(rig.history.undos)
    with pytest.raises(RequestError, match=field):
        call(rig)
    assert rig.to_project() == before and len(rig.history.undos) == steps


def test_keyframes_are_exact_and_only_touched_windows_regenerate(model):
    counting = Counting(model)
    rig = Rig.new(counting, frames=120, distance=4.0)
    mid = rig.pose(0)
    for f in (30, 60, 90):
        rig.set_keyframe(f, Pose(mid.rotations, (0.0, 0.9, f / 30.0)))
    m = rig.regenerate()
    assert m.num_frames == 120 and counting.calls == 4
    for f in (0, 30, 60, 90, 119):
        assert np.array_equal(m.local_rotations[f], np.asarray(rig.pose(f).rotations))
        assert np.array_equal(m.root_positions[f], np.asarray(rig.pose(f).root_position))
    hand = rig.skeleton.joints[-1]
    rig.set_constraint(45, hand, "position", [0.5, 1.2, 1.5], drag="d")
    m2 = rig.regenerate()
    assert counting.calls == 5  # only the window 30..60
    assert np.array_equal(m2.local_rotations[:31], m.local_rotations[:31])
    assert np.array_equal(m2.local_rotations[60:], m.local_rotations[60:])
    assert not np.array_equal(m2.local_rotations[31:60], m.local_rotations[31:60])
    rig.undo()
    np.testing.assert_array_equal(rig.regenerate().local_rotations, m.local_rotations)
    assert counting.calls == 5  # undo reuses the cached window


def test_regenerate_agrees_with_the_stateless_request(model):
    rig = Rig.new(model, frames=20)
    rig.set_constraint(9, rig.skeleton.joints[-1], "position", [0.3, 1.2, 0.5])
    rig.set_constraint(4, rig.skeleton.joints[4], "rotation", [0.9, 0.1, 0.3, 0.0])
    request = rig.window_request(0, 19)
    assert request["frames"] == 20 and len(request["constraints"]) == 2
    np.testing.assert_array_equal(np.asarray(model(request)["rotations"]), rig.regenerate().local_rotations)


def test_project_round_trip(model, tmp_path):
    rig = Rig.new(model, frames=36)
    for edit in _edits(rig):
        edit()
    path = tmp_path / "shot.json"
    rig.save(path)
    assert json.loads(path.read_text())["format"] == "betweener.project/1"
    back = Rig.load(model, path)
    assert back.to_project() == rig.to_project()
    np.testing.assert_array_equal(back.regenerate().local_rotations, rig.regenerate().local_rotations)
    assert back.undo() is None  # a loaded project starts a fresh history


def test_a_crash_between_write_and_rename_leaves_the_old_project(model, tmp_path, monkeypatch):
    rig = Rig.new(model)
    path = tmp_path / "shot.json"
    rig.save(path)
    old = path.read_bytes()
    rig.set_constraint(4, rig.skeleton.joints[3], "position", [0.0, 1.0, 0.0])

    def crash(src, dst):
        raise OSError("power cut")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="power cut"):
        rig.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == old
    assert [p.name for p in tmp_path.iterdir()] == ["shot.json"]  # no temporary file left behind
    assert Rig.load(model, path).to_project() == Rig.new(model).to_project()


@pytest.mark.parametrize("project, field", [
    ({"format": "betweener.project/0"}, "format"),
    ({"frames": 30, "fps": 30, "skeleton": {"joints": ["A"], "parents": [-1]}}, "skeleton"),
    ({"frames": 30, "fps": -1}, "fps"),
    ({"frames": "30", "fps": 30}, "frames"),
])
def test_bad_projects_are_refused(model, project, field):
    good = Rig.new(model).to_project()
    with pytest.raises(RequestError, match=field):
        Rig.from_project(model, {**good, **project})
    broken = json.loads(json.dumps(good))
    broken["constraints"] = [{"frame": 99, "joint": "Hips", "position": [0, 1, 0]}]
    with pytest.raises(RequestError, match=r"invalid project.*constraints\[0\]\.frame"):
        Rig.from_project(model, broken)


def test_set_frames_moves_the_last_keyframe(model):
    rig = Rig.new(model, frames=30)
    last = rig.pose(29)
    rig.set_keyframe(20, rig.pose(0))
    rig.set_constraint(25, rig.skeleton.joints[2], "position", [0.0, 1.0, 0.0])
    rig.set_frames(21)
    assert rig.keyframe_frames() == [0, 20] and rig.pose(20) == last and rig.constraints() == []
    rig.set_frames(50)
    assert rig.keyframe_frames() == [0, 49] and rig.regenerate().num_frames == 50
    rig.undo()
    rig.undo()
    assert rig.keyframe_frames() == [0, 20, 29] and len(rig.constraints()) == 1


def test_bvh_take_frames_become_keyframes(model, tmp_path):
    rig = Rig.new(model, frames=20)
    rig.set_constraint(10, rig.skeleton.joints[-1], "position", [0.4, 1.3, 0.5])
    rig.export_bvh(tmp_path / "shot.bvh")
    made = rig.regenerate()
    other = Rig.new(model, frames=30)
    name = other.import_take((tmp_path / "shot.bvh").read_text(), "shot")
    assert name == "shot" and other.takes[name].num_frames == 20
    other.keyframe_from_take("shot", 10, 15)
    pose = other.pose(15)
    got = quaternion_to_matrix(torch.tensor(pose.rotations, dtype=torch.float64))
    want = quaternion_to_matrix(torch.from_numpy(made.local_rotations[10]))
    assert float(matrix_geodesic_distance(got, want).max()) < 1e-4  # BVH keeps 6 decimals of degrees
    np.testing.assert_allclose(pose.root_position, made.root_positions[10], atol=1e-5)
    with pytest.raises(RequestError, match="take_frame"):
        other.keyframe_from_take("shot", 20, 15)


def test_a_take_on_another_skeleton_is_refused(model, tmp_path):
    from betweener.formats.motion import Motion, save_motion

    sk = Skeleton.from_hierarchy(["Hips", "Spine"], [-1, 0], np.array([[0, 0, 0], [0, 0.1, 0]]))
    save_motion(Motion(sk, np.tile([1.0, 0, 0, 0], (3, 2, 1)), np.zeros((3, 3)), 30.0), tmp_path / "two.bvh")
    with pytest.raises(RequestError, match="skeleton"):
        Rig.new(model).import_take((tmp_path / "two.bvh").read_text(), "two")
    with pytest.raises(RequestError, match="take: broken:3"):
        Rig.new(model).import_take("HIERARCHY\nROOT Hips\n{ OFFSET 0 x 0", "broken")


def test_curves_are_the_generated_trajectory(model):
    rig = Rig.new(model, frames=24)
    hand = rig.skeleton.joints[-1]
    rig.set_constraint(7, hand, "position", [0.3, 1.2, 0.4])
    rig.set_constraint(9, hand, "rotation", [1.0, 0.0, 0.0, 0.0])
    m = rig.regenerate()
    c = rig.curves([hand], m)[hand]
    grot, gpos = m.global_transforms()
    j = rig.skeleton.index(hand)
    np.testing.assert_allclose(c["positions"], gpos[:, j])
    R = euler_to_matrix(torch.tensor(c["euler"], dtype=torch.float64), c["euler_order"])
    np.testing.assert_allclose(R.numpy(), quaternion_to_matrix(torch.from_numpy(grot[:, j])).numpy(), atol=1e-9)
    assert c["constrained"] == {"position": [7], "rotation": [9], "contact": []}
    assert c["keyframes"] == [0, 23]
    with pytest.raises(RequestError, match="joint"):
        rig.curves(["Tail"])


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX"])
def test_continuous_euler_has_no_jumps(order):
    # a joint spinning twice about an oblique axis passes every wrap-around and near gimbal lock
    t = torch.linspace(0, 4 * math.pi, 400, dtype=torch.float64)
    axis = torch.tensor([0.3, 0.8, 0.5], dtype=torch.float64)
    axis = axis / axis.norm()
    from betweener.core.rotations import axis_angle_to_matrix

    R = axis_angle_to_matrix(t[:, None] * axis)
    e = continuous_euler(R, order)
    torch.testing.assert_close(euler_to_matrix(torch.from_numpy(e), order), R)
    assert np.abs(np.diff(e, axis=0)).max() < 0.2  # 0.03 rad per step: no 2 pi (or pi) jumps


def test_continuous_euler_is_the_nearest_triple_frame_by_frame():
    # the batched form (branch, then turns) against its definition: each frame's triple the one
    # nearest to the frame before (request.nearest_euler), curve by curve
    from betweener.core.rotations import axis_angle_to_matrix, matrix_to_euler
    from betweener.rig.request import nearest_euler

    g = torch.Generator().manual_seed(3)
    R = axis_angle_to_matrix(torch.cumsum(0.6 * torch.randn(80, 4, 3, generator=g, dtype=torch.float64), 0))
    e = continuous_euler(R, "ZXY")
    assert e.shape == (80, 4, 3)
    for n in range(4):
        angles = matrix_to_euler(R[:, n].contiguous(), "ZXY").numpy()
        want = [angles[0]]
        for t in range(1, 80):
            want.append(nearest_euler(angles[t], want[-1]))
        np.testing.assert_allclose(e[:, n], np.array(want), atol=1e-12, rtol=0)
    half = math.pi / 2  # both triples of (0, pi/2, 0) are pi from this reference: the first wins
    assert nearest_euler(np.array([0.0, half, 0.0]), np.full(3, half)).tolist() == [0.0, half, 0.0]


def test_a_new_shot_starts_from_the_models_neutral_pose(model):
    pose = {"rotations": [[0.0, 1.0, 0.0, 0.0]] + [[1.0, 0.0, 0.0, 0.0]] * (model.skeleton.num_joints - 1),
            "root_position": [0.0, 0.9, 0.0]}
    rig = Rig.new(Inbetweener(model.model, model.skeleton, neutral_pose=pose), frames=20, distance=2.0)
    first, last = rig.pose(0), rig.pose(19)
    assert first.rotations[0] == (0.0, 1.0, 0.0, 0.0) and first.root_position == (0.0, 0.9, 0.0)
    assert last.rotations == first.rotations and last.root_position == (0.0, 0.9, 2.0)


def test_the_rig_meets_a_dragged_constraint_exactly_by_default(model):
    rig = Rig.new(model, frames=30)
    before = np.array(rig.curves(["Hand_L"])["Hand_L"]["positions"])
    target = (before[12] + [0.0, 0.15, 0.1]).tolist()
    rig.set_constraint(12, "Hand_L", "position", target)
    after = np.array(rig.curves(["Hand_L"])["Hand_L"]["positions"])
    assert np.linalg.norm(after[12] - target) < 1e-3
    rig.exact = False  # the network alone (a tiny untrained one here) stays far from it
    assert np.linalg.norm(np.array(rig.curves(["Hand_L"])["Hand_L"]["positions"])[12] - target) > 0.01


def test_an_area_of_influence_is_kept_by_drags_and_dropped_with_its_constraint(model):
    rig = Rig.new(model, frames=30)
    before = np.array(rig.regenerate().global_transforms()[1])
    target = (before[12, rig.skeleton.index("Hand_L")] + [0.0, 0.15, 0.1]).tolist()
    rig.set_constraint(12, "Hand_L", "position", target)
    rig.set_radius(12, "Hand_L", "position", 3)
    rig.set_constraint(12, "Hand_L", "position", [target[0], target[1] + 0.01, target[2]], drag="d")
    assert rig.constraints() == [{"frame": 12, "joint": "Hand_L", "position": [target[0], target[1] + 0.01, target[2]],
                                  "radius": 3}]
    after = np.array(rig.regenerate().global_transforms()[1])
    moved = np.linalg.norm(after - before, axis=-1).max(-1)                    # (T,)
    far = np.abs(np.arange(30) - 12) > 3
    assert moved[far].max() <= 1e-3 and moved[12] > 0.05
    rig.remove_constraint(12, "Hand_L", "position")
    assert rig.shot.radii == {}
    rig.undo()
    assert rig.constraints()[0]["radius"] == 3
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(RequestError, match="radius"):
            rig.set_radius(12, "Hand_L", "position", bad)
    with pytest.raises(RequestError, match="no position constraint"):
        rig.set_radius(13, "Hand_L", "position", 2)
    rig.set_radius(12, "Hand_L", "position", None)
    assert "radius" not in rig.constraints()[0]


def test_a_falloff_is_one_undo_step_saved_with_the_project_and_dropped_with_its_constraint(model, tmp_path):
    rig = Rig.new(model, frames=30)
    rig.set_constraint(12, "Hand_L", "position", [0.3, 1.2, 0.5])
    rig.set_radius(12, "Hand_L", "position", 3)
    steps = len(rig.history.undos)
    rig.set_falloff(12, "Hand_L", "position", "constant")
    assert len(rig.history.undos) == steps + 1
    assert rig.constraints() == [{"frame": 12, "joint": "Hand_L", "position": [0.3, 1.2, 0.5], "radius": 3,
                                  "falloff": "constant"}]
    assert rig.window_request(0, 29)["constraints"][0]["falloff"] == "constant"   # the request the rig runs
    rig.save(tmp_path / "shot.json")
    assert json.loads((tmp_path / "shot.json").read_text())["constraints"][0]["falloff"] == "constant"
    assert Rig.load(model, tmp_path / "shot.json").constraints() == rig.constraints()
    assert rig.undo() == "set falloff"
    assert rig.constraints() == [{"frame": 12, "joint": "Hand_L", "position": [0.3, 1.2, 0.5], "radius": 3}]
    for bad in ("cubic", None, 1):
        with pytest.raises(RequestError, match="falloff: Input should be 'smooth', 'linear' or 'constant'"):
            rig.set_falloff(12, "Hand_L", "position", bad)
    with pytest.raises(RequestError, match="no position constraint"):
        rig.set_falloff(13, "Hand_L", "position", "linear")
    assert len(rig.history.undos) == steps
    rig.set_falloff(12, "Hand_L", "position", "linear")
    rig.set_radius(12, "Hand_L", "position", None)       # kept without a radius, where it changes nothing
    assert rig.constraints()[0]["falloff"] == "linear"
    rig.set_falloff(12, "Hand_L", "position", "smooth")  # the default, which the JSON leaves out
    assert "falloff" not in rig.constraints()[0]
    rig.undo()
    rig.remove_constraint(12, "Hand_L", "position")
    assert rig.shot.falloffs == {}
    rig.undo()
    assert rig.constraints()[0]["falloff"] == "linear"


def test_a_rotations_channels_are_one_undo_step_saved_with_the_project_and_reach_the_request(model, tmp_path):
    """set_constraint's channels/space are stored with the rotation (one step with it, a drag's
    edits merged), saved and loaded with the project, sent in the rig's requests; a rotation set
    again without them pins the whole rotation again."""
    rig = Rig.new(model, frames=30)
    q = [0.98, 0.0, 0.17, 0.0]
    steps = len(rig.history.undos)
    for angle in (0.17, 0.2):
        rig.set_constraint(12, "Hand_L", "rotation", [0.98, 0.0, angle, 0.0], drag="g1", channels=[2], space="local")
    assert len(rig.history.undos) == steps + 1
    pinned = {"frame": 12, "joint": "Hand_L", "rotation": [0.98, 0.0, 0.2, 0.0], "channels": [2], "space": "local"}
    assert rig.constraints() == [pinned]
    assert rig.window_request(0, 29)["constraints"] == [pinned]
    rig.save(tmp_path / "shot.json")
    assert json.loads((tmp_path / "shot.json").read_text())["constraints"] == [pinned]
    assert Rig.load(model, tmp_path / "shot.json").constraints() == [pinned]
    rig.set_constraint(12, "Hand_L", "rotation", q)
    assert rig.constraints() == [{"frame": 12, "joint": "Hand_L", "rotation": q}]
    assert rig.undo() == "set rotation constraint" and rig.constraints() == [pinned]
    assert rig.undo() == "set rotation constraint" and rig.constraints() == []
    assert rig.redo() and rig.constraints() == [pinned]
    with pytest.raises(RequestError, match="channels: each channel at most once"):
        rig.set_constraint(12, "Hand_L", "rotation", q, channels=[0, 0])
    with pytest.raises(RequestError, match="channels: channels are only given with a rotation"):
        rig.set_constraint(12, "Hand_L", "position", [0.3, 1.2, 0.5], channels=[0])
    assert rig.constraints() == [pinned]
    rig.remove_constraint(12, "Hand_L", "rotation")
    assert rig.shot.channels == {}


@pytest.mark.parametrize("constraint, message", [
    ({"frame": 5, "joint": "Head", "rotation": [0, 0, 0, 0]}, "rotation: quaternion must not be zero"),
    ({"frame": 5, "joint": "Head", "position": [0, 1]}, "position: expected 3 numbers [x, y, z], got 2"),
    ({"frame": 5, "joint": "Head", "position": [0, math.inf, 0]}, "position: must be finite numbers"),
    ({"frame": 99, "joint": "Head", "position": [0, 1, 0]}, "frame: 99 is outside 0..29"),
    ({"frame": 5, "joint": "Tail", "position": [0, 1, 0]}, "joint: unknown joint 'Tail'"),
    ({"frame": 5, "joint": "Head", "contact": True}, "contact: 'Head' is not a foot"),
])
def test_requests_projects_and_edits_share_one_validator(model, constraint, message):
    rig = Rig.new(model)
    request, project = rig.window_request(0, 29), rig.to_project()
    request["constraints"] = project["constraints"] = [constraint]
    kind = next(k for k in ("position", "rotation", "contact") if k in constraint)
    calls = [(lambda: model(request), "constraints[0]."),
             (lambda: Rig.from_project(model, project), "constraints[0]."),
             (lambda: rig.add_constraints([constraint]), "constraints[0]."),
             (lambda: rig.set_constraint(constraint["frame"], constraint["joint"], kind, constraint[kind]), "")]
    for call, where in calls:
        with pytest.raises(RequestError) as e:
            call()
        assert where + message in str(e.value)
    assert rig.constraints() == [] and not rig.can_undo


def test_adding_constraints_is_one_step_validated_first_and_may_free_keyframes(model):
    rig = Rig.new(model, frames=30)
    rig.set_keyframe(15, rig.pose(0))
    before = rig.to_project()
    constraints = [{"frame": 5, "joint": "Head", "position": [0.0, 1.6, 0.2]},
                   {"frame": 15, "joint": "Hand_L", "position": [0.3, 1.1, 0.5], "contact": None, "radius": 3}]
    with pytest.raises(RequestError, match=r"constraints\[1\]\.frame: frame 15 is a keyframe"):
        rig.add_constraints(constraints)
    assert rig.to_project() == before  # nothing half-applied
    rig.add_constraints(constraints, free_keyframes=True)
    assert rig.keyframe_frames() == [0, 29]
    assert rig.constraints() == [{"frame": 5, "joint": "Head", "position": [0.0, 1.6, 0.2]},
                                 {"frame": 15, "joint": "Hand_L", "position": [0.3, 1.1, 0.5], "radius": 3}]
    rig.undo()
    assert rig.to_project() == before
    with pytest.raises(RequestError, match=r"constraints\[0\]\.frame: frame 29 is a keyframe"):
        rig.add_constraints([{**constraints[0], "frame": 29}], free_keyframes=True)  # the ends stay keyframes
    with pytest.raises(RequestError, match=r"constraints\[0\]\.colour"):
        rig.add_constraints([{**constraints[0], "colour": "red"}])


def test_moving_keyframes_retimes_them_in_one_step(model):
    rig = Rig.new(model, frames=30)
    hand, foot = rig.skeleton.joints[-1], rig.skeleton.joints[rig.skeleton.feet[0]]
    key = Pose(rig.pose(0).rotations, (0.0, 0.9, 0.4))
    rig.set_keyframe(10, key)
    rig.set_keyframe(20, Pose(rig.pose(0).rotations, (0.0, 0.8, 0.7)))
    rig.set_constraint(14, hand, "position", [0.3, 1.1, 0.5])
    rig.set_constraint(14, foot, "contact", True)
    before = rig.to_project()
    rig.move_keyframe(10, 14)
    assert rig.keyframe_frames() == [0, 14, 20, 29] and rig.pose(14) == key
    # the hand's position constraint gave way to the key's whole pose; the contact and all else stay
    assert (14, hand, "position") not in rig.shot.constraints and rig.shot.constraints[(14, foot, "contact")] is True
    motion = rig.regenerate()
    np.testing.assert_allclose(motion.root_positions[14], key.root_position)
    assert rig.undo() == "move keyframes" and rig.to_project() == before
    # several together, crossing each other: all at once, one undo step
    rig.move_keyframes([(10, 20), (20, 5)])
    assert rig.keyframe_frames() == [0, 5, 20, 29] and rig.pose(20) == key
    rig.undo()
    assert rig.to_project() == before


@pytest.mark.parametrize("moves, message", [
    ([(0, 5)], "moves[0].frame: the first and last keyframes"),
    ([(29, 25)], "moves[0].frame: the first and last keyframes"),
    ([(10, 0)], "moves[0].to: 0 is outside 1..28"),
    ([(10, 29)], "moves[0].to: 29 is outside 1..28"),
    ([(10, 40)], "moves[0].to: 40 is outside"),
    ([(10, 20)], "moves[0].to: frame 20 already holds a keyframe"),
    ([(11, 12)], "moves[0].frame: 11 is not a keyframe"),
    ([(10, 12), (20, 12)], "moves[1].to: two keys cannot move onto frame 12"),
    ([(10, 12), (10, 13)], "moves: a keyframe is moved twice"),
    ([], "moves: at least one move"),
])
def test_bad_keyframe_moves_are_refused_and_change_nothing(model, moves, message):
    rig = Rig.new(model, frames=30)
    for f in (10, 20):
        rig.set_keyframe(f, rig.pose(0))
    before, steps = rig.to_project(), len(rig.history.undos)
    with pytest.raises(RequestError) as e:
        rig.move_keyframes(moves)
    assert message in str(e.value)
    assert rig.to_project() == before and len(rig.history.undos) == steps


def test_imported_takes_are_saved_beside_the_project_and_come_back(model, tmp_path):
    from betweener.rig.session import takes_folder

    Rig.new(model, frames=25).export_bvh(tmp_path / "take.bvh")
    rig = Rig.new(model, frames=30)
    for name in ("walk", "run"):
        rig.import_take((tmp_path / "take.bvh").read_text(), name)
    path = tmp_path / "shot.json"
    rig.save(path)
    project = json.loads(path.read_text())
    assert [t["name"] for t in project["takes"]] == ["walk", "run"]
    assert len(path.read_bytes()) < 100_000  # the takes are files of their own, not in the project
    assert sorted(p.name for p in takes_folder(path).iterdir()) == [project["takes"][0]["file"]]  # same content
    back = Rig.load(model, path)
    assert list(back.takes) == ["walk", "run"]
    for name in back.takes:
        np.testing.assert_allclose(back.takes[name].local_rotations, rig.takes[name].local_rotations, atol=1e-12)
        np.testing.assert_array_equal(back.takes[name].root_positions, rig.takes[name].root_positions)
    back.keyframe_from_take("run", 12, 10)  # usable as before
    # a save without the takes leaves no take file behind
    Rig.new(model, frames=30).save(path)
    assert "takes" not in json.loads(path.read_text()) and not list(takes_folder(path).iterdir())
    rig.save(path)
    (takes_folder(path) / project["takes"][0]["file"]).unlink()
    with pytest.raises(RequestError, match=r"takes\[0\]: 'walk'"):
        Rig.load(model, path)


def test_stop_editing_keeps_the_edited_motion(editing_model, model, tmp_path):
    Rig.new(model, frames=40).export_bvh(tmp_path / "take.bvh")
    rig = Rig.new(editing_model, frames=30)
    rig.import_take((tmp_path / "take.bvh").read_text(), "walk")
    rig.edit_take("walk")
    rig.set_constraint(12, "Hand_L", "position", [0.3, 1.2, 0.4])
    rig.set_constraint(5, "Foot_L", "contact", True)
    edited = rig.regenerate()
    rig.stop_editing()
    assert rig.editing is None and rig.keyframe_frames() == list(range(40))
    assert list(rig.shot.constraints) == [(5, "Foot_L", "contact")]  # the keys meet the rest
    kept = rig.regenerate()
    np.testing.assert_allclose(kept.local_rotations, edited.local_rotations, atol=1e-12)
    np.testing.assert_allclose(kept.root_positions, edited.root_positions, atol=1e-12)
    rig.set_frames(50)  # an ordinary shot again
    rig.undo()
    assert rig.undo() == "stop editing" and rig.editing == "walk"
    assert (12, "Hand_L", "position") in rig.shot.constraints
