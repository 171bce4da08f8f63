import copy
import math

import numpy as np
import pytest
import torch

from betweener.core.rotations import matrix_geodesic_distance, quaternion_to_matrix, random_quaternion
from betweener.core.skeleton import Skeleton
from betweener.evaluation.protocols import PROTOCOLS, protocol, sample_eval_constraints
from betweener.models.masks import keyframe_masks, sample_training_masks
from betweener.rig.request import RequestError, parse_request

SK = Skeleton.from_hierarchy(["Hips", "Spine", "Head", "UpperLeg_L", "Foot_L", "UpperLeg_R", "Foot_R"],
                             [-1, 0, 1, 0, 3, 0, 5], np.ones((7, 3)))


def test_skeleton_finds_feet_and_mirror():
    assert SK.feet == (4, 6)
    assert SK.mirror == (0, 1, 2, 5, 6, 3, 4)


def test_training_masks_statistics():
    g = torch.Generator().manual_seed(0)
    b, t, j = 4000, 20, 7
    m = sample_training_masks(b, t, j, SK.feet, p_max=0.1, generator=g)
    assert m.position[:, [0, -1]].all() and m.rotation[:, [0, -1]].all() and m.contact[:, [0, -1]].all()
    interior = m.constrained()
    # p ~ U[0, 0.1] -> about 5% of the interior entries on average
    assert 0.045 < interior.position[:, 1:-1].float().mean() < 0.055
    assert 0.045 < interior.rotation[:, 1:-1].float().mean() < 0.055
    # contacts only on feet
    not_feet = [i for i in range(j) if i not in SK.feet]
    assert not interior.contact[..., not_feet].any()
    assert interior.contact[..., list(SK.feet)].any()
    # positions and rotations are drawn independently
    both = (interior.position & interior.rotation).float().mean()
    assert both < 0.01
    # p varies per window
    per_window = interior.position.float().mean(dim=(1, 2))
    assert per_window.std() > 0.01


def test_a_share_of_training_windows_gets_the_keyframes_alone():
    b, t, j = 4000, 20, 21
    plain = sample_training_masks(b, t, j, SK.feet, generator=torch.Generator().manual_seed(0))
    off = sample_training_masks(b, t, j, SK.feet, generator=torch.Generator().manual_seed(0), keyframes_only=0.0)
    assert torch.equal(plain.position, off.position)  # 0 draws nothing more: old runs resume on the same stream
    m = sample_training_masks(b, t, j, SK.feet, generator=torch.Generator().manual_seed(0), keyframes_only=0.3)
    interior = m.constrained()
    bare = ~(interior.position | interior.rotation | interior.contact).any(dim=(1, 2))
    assert 0.28 < bare.float().mean() < 0.34
    # under p ~ U(0, 10%) alone about 1% of 20-frame windows are bare
    plain_bare = ~(plain.constrained().position | plain.constrained().rotation).any(dim=(1, 2))
    assert plain_bare.float().mean() < 0.03
    assert m.position[:, [0, -1]].all()


def test_eval_protocols():
    g = torch.Generator().manual_seed(1)
    b, t, j = 500, 30, 7
    pos = torch.randn(b, t, j, 3, dtype=torch.float64)
    rot = quaternion_to_matrix(random_quaternion((b, t, j), dtype=torch.float64))
    masks, tp, tr = sample_eval_constraints(pos, rot, protocol("in-distribution"), g)
    assert 0.045 < masks.constrained().position[:, 1:-1].float().mean() < 0.055
    assert torch.equal(tp, pos) and torch.equal(tr, rot)
    masks, tp, tr = sample_eval_constraints(pos, rot, protocol("ood"), g)
    c = masks.constrained()
    assert 0.008 < c.position[:, 1:-1].float().mean() < 0.012
    moved = (tp - pos).norm(dim=-1)
    assert float(moved[c.position].max()) <= 0.28 + 1e-12
    assert 0.12 < float(moved[c.position].mean()) < 0.16  # uniform length in [0, 0.28]
    assert float(moved[~c.position].max()) == 0.0
    turned = matrix_geodesic_distance(tr, rot)
    assert float(turned[c.rotation].max()) <= 0.5 + 1e-6
    assert float(turned[~c.rotation].max()) < 1e-5
    assert set(PROTOCOLS) >= {"ratio-0", "ratio-10", "ratio-15", "ratio-20"}
    masks, _, _ = sample_eval_constraints(pos, rot, protocol("ratio-0"), g)
    assert not masks.constrained().position.any()
    with pytest.raises(ValueError, match="unknown protocol"):
        protocol("nope")


def _request():
    pose = {n: [1, 0, 0, 0] for n in SK.joints}
    return {
        "format": "betweener.request/1",
        "frames": 10,
        "keyframes": [{"frame": 0, "root_position": [0, 0.9, 0], "rotations": pose},
                      {"frame": 9, "root_position": [0, 0.9, 1], "rotations": copy.deepcopy(pose)}],
        "constraints": [{"frame": 4, "joint": "Head", "position": [0, 1.6, 0.5]},
                        {"frame": 5, "joint": "Spine", "rotation": [0, 0, 2, 0]},
                        {"frame": 6, "joint": "Foot_L", "contact": True}],
        "options": {"exact": False},
    }


def test_parse_valid_request():
    r = parse_request(_request(), SK)
    assert r.frames == 10 and r.keyframe_frames == [0, 9]
    assert r.keyframe_rotations.shape == (2, 7, 4)
    assert r.masks.position[0, 4, 2] and r.masks.position[0, 0].all() and r.masks.position[0, 9].all()
    assert int(r.masks.constrained().position.sum()) == 1
    torch.testing.assert_close(r.positions[0, 4, 2], torch.tensor([0, 1.6, 0.5], dtype=torch.float64))
    # rotations are normalised: (0, 0, 2, 0) is a half turn about Y
    torch.testing.assert_close(r.rotations[0, 5, 1], torch.diag(torch.tensor([-1.0, 1, -1], dtype=torch.float64)))
    assert r.masks.contact[0, 6, 4] and r.contacts[0, 6, 4] == 1.0
    assert r.exact is False


@pytest.mark.parametrize("mutate, message", [
    (lambda r: r.update(format="x"), "format"),
    (lambda r: r["constraints"][0].update(joint="Tail"), "constraints[0].joint: unknown joint 'Tail'"),
    (lambda r: r["constraints"][0].update(frame=10), "constraints[0].frame: 10 is outside 0..9"),
    (lambda r: r["constraints"][0].update(frame=9), "constraints[0].frame: frame 9 is a keyframe"),
    (lambda r: r["constraints"][1].update(frame=0), "constraints[1].frame: frame 0 is a keyframe"),
    (lambda r: r["keyframes"].pop(), "keyframes"),
    (lambda r: r["keyframes"][1].update(frame=8), "frame 9 must have a keyframe"),
    (lambda r: r["keyframes"][0]["rotations"].pop("Head"), "keyframes[0].rotations: missing joints Head"),
    (lambda r: r["keyframes"][0]["rotations"].update(Tail=[1, 0, 0, 0]), "unknown joints Tail"),
    (lambda r: r["keyframes"][1]["rotations"].update(Head=[0, 0, 0, 0]), "keyframes[1].rotations.Head"),
    (lambda r: r["keyframes"][0].update(root_position=[0, math.nan, 0]), "keyframes[0].root_position"),
    (lambda r: r["keyframes"][0].update(root_position=[0, 1]), "keyframes[0].root_position"),
    (lambda r: r["constraints"][0].update(position=[0, "1", 0]), "constraints[0].position[1]"),
    (lambda r: r["constraints"][1].update(rotation=[1, 0, 0]), "constraints[1].rotation"),
    (lambda r: r["constraints"][2].update(joint="Head"), "'Head' is not a foot"),
    (lambda r: r["constraints"].append({"frame": 3, "joint": "Head"}), "give at least one of"),
    (lambda r: r["constraints"].append({"frame": 4, "joint": "Head", "position": [0, 0, 0]}), "already given"),
    (lambda r: r.update(frames=1), "frames"),
    (lambda r: r.update(colour="red"), "colour"),
    (lambda r: r["options"].update(exact="yes"), "options.exact"),
])
def test_bad_requests_name_the_field(mutate, message):
    r = _request()
    mutate(r)
    with pytest.raises(RequestError) as e:
        parse_request(r, SK)
    assert message in str(e.value)


def test_contact_on_a_keyframe_is_allowed():
    r = _request()
    r["constraints"].append({"frame": 0, "joint": "Foot_R", "contact": False})
    a = parse_request(r, SK)
    assert a.given_contacts[0, 0, 6] and not a.given_contacts[0, 0, 4]
    assert a.contacts[0, 0, 6] == 0.0


def test_request_must_be_an_object():
    with pytest.raises(RequestError, match="JSON object"):
        parse_request([1, 2], SK)


def test_keyframe_masks_any_frames():
    m = keyframe_masks(2, 10, 3, keyframes=(0, 4, 9))
    assert m.keyframes[:, [0, 4, 9]].all() and int(m.keyframes.sum()) == 6
