"""Issue 19, "Your own character": skeletons made elsewhere, mapped and retargeted both ways.

Fixtures (tests/data, sources and licences in docs/characters.md): a Mixamo-named T-pose
(Y up, cm) and Rigify's human metarig (an A-pose, Z up, written in inches), both written by
Blender's own BVH exporter (scripts/character_fixtures.py); the two test BVHs of the PyPI
package bvhtools (MIT): one Mixamo-style with bones along x in its zero pose (rest: its first
frame), one Rigify-style in meters without hands or toes.
"""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from betweener.core.mapping import MappingError, find_roles, name_part
from betweener.formats.bvh import read_bvh
from betweener.formats.character import (
    AXES,
    mapping_dict,
    read_character,
    read_mapping,
    write_character_bvh,
    write_mapping,
)
from betweener.formats.motion import Motion, load_motion
from betweener.rig.character import (
    CharacterInbetweener,
    find_mapping,
    motion_to_character,
    motion_to_model,
    neutral_rotations,
    retarget_for,
)
from betweener.rig.request import RequestError

DATA = Path(__file__).resolve().parent / "data"
MIXAMO, RIGIFY = DATA / "mixamo_tpose.bvh", DATA / "rigify_metarig_zup_in.bvh"
BVHTOOLS, BVHTOOLS_NO_HANDS = DATA / "bvhtools_test.bvh", DATA / "bvhtools_test3.bvh"
GLTF = DATA / "mixamo_skinned.glb"
CHARACTERS = {"mixamo": (MIXAMO, {}), "rigify": (RIGIFY, {}), "bvhtools": (BVHTOOLS, {"rest": "first"}),
              "gltf": (GLTF, {})}
ENDS = ("Hand_L", "Hand_R", "Foot_L", "Foot_R", "Head")


@pytest.fixture(scope="module")
def model_parts():
    from betweener.models.registry import DEFAULT_CHECKPOINT, load_model

    _, skeleton, state = load_model(DEFAULT_CHECKPOINT)
    return skeleton, neutral_rotations(state["neutral_pose"], skeleton)


@pytest.fixture(scope="module")
def inbetweener():
    from betweener.rig.inference import Inbetweener

    return Inbetweener.load(backend="torch")


def _retarget(path, kw, model_parts, allow_missing=False):
    skeleton, neutral = model_parts
    character = read_character(path, **kw)
    mapping = find_mapping(character, skeleton, neutral, allow_missing=allow_missing)
    feet = tuple(character.skeleton.index(mapping[skeleton.joints[f]]) for f in skeleton.feet)
    character = character.with_feet(feet)
    return character, mapping, retarget_for(character, skeleton, neutral, mapping)


@pytest.mark.parametrize("name, part, side", [
    ("mixamorig:LeftUpLeg", "upper_leg", "L"), ("mixamorig:LeftForeArm", "lower_arm", "L"),
    ("thigh.L", "upper_leg", "L"), ("thigh_l", "upper_leg", "L"), ("LeftUpLeg", "upper_leg", "L"),
    ("l_hip", "upper_leg", "L"), ("leftUpperLeg", "upper_leg", "L"), ("DEF-thigh.L", "upper_leg", "L"),
    ("J_Bip_R_LowerLeg", "lower_leg", "R"), ("rightHand", "hand", "R"), ("Bip01 R Calf", "lower_leg", "R"),
    ("upperarm_twist_01_l", None, "L"), ("mixamorig:LeftHandThumb1", None, "L"), ("LeftToe_End", None, "L"),
    ("ik_foot_l", None, "L"), ("ORG-thigh.L", None, "L"), ("clavicle_r", "shoulder", "R"), ("toe.L", "toes", "L"),
])
def test_names_say_part_and_side(name, part, side):
    assert name_part(name)[:2] == (part, side)


EXPECTED = {
    "mixamo": {"Hips": "mixamorig:Hips", "Spine": "mixamorig:Spine", "Chest": "mixamorig:Spine2",
               "Neck": "mixamorig:Neck", "Head": "mixamorig:Head", "Shoulder_L": "mixamorig:LeftShoulder",
               "UpperArm_L": "mixamorig:LeftArm", "LowerArm_L": "mixamorig:LeftForeArm", "Hand_L": "mixamorig:LeftHand",
               "UpperLeg_R": "mixamorig:RightUpLeg", "LowerLeg_R": "mixamorig:RightLeg",
               "Foot_R": "mixamorig:RightFoot", "Toes_R": "mixamorig:RightToeBase"},
    "rigify": {"Hips": "spine", "Spine": "spine.001", "Chest": "spine.003", "Neck": "spine.004", "Head": "spine.006",
               "Shoulder_R": "shoulder.R", "UpperArm_R": "upper_arm.R", "LowerArm_R": "forearm.R",
               "Hand_R": "hand.R", "UpperLeg_L": "thigh.L", "LowerLeg_L": "shin.L", "Foot_L": "foot.L",
               "Toes_L": "toe.L"},
    "bvhtools": {"Hips": "Hips", "Chest": "Spine2", "Head": "Head", "Hand_R": "RightHand", "Toes_L": "LeftToe"},
}
EXPECTED["gltf"] = EXPECTED["mixamo"]


@pytest.mark.parametrize("which", sorted(CHARACTERS))
def test_mapping_from_names(which, model_parts):
    path, kw = CHARACTERS[which]
    mapping = find_mapping(read_character(path, **kw), *model_parts)
    assert all(mapping[m] == bone for m, bone in EXPECTED[which].items())
    assert None not in mapping.values()


@pytest.mark.parametrize("which", ["mixamo", "bvhtools"])
def test_mapping_from_the_hierarchy_alone(which):
    """Bones renamed b0, b1, ...: the shape finds the same bones as the names."""
    path, kw = CHARACTERS[which]
    character = read_character(path, **kw)
    g, p = character.rest_transforms()
    ends = {j: g[j] @ e for j, e in character.end_sites.items()}
    sk = character.skeleton
    named, _ = find_roles(sk.joints, sk.parents, p, ends)
    shaped, up = find_roles([f"b{j}" for j in range(sk.num_joints)], sk.parents, p, ends)
    assert shaped == named and up.tolist() == [0.0, 1.0, 0.0]


def test_the_models_own_skeleton_maps_onto_itself(model_parts, walk):
    skeleton, neutral = model_parts
    character = read_character(walk, rest="first")
    assert find_mapping(character, skeleton, neutral) == {m: m for m in skeleton.joints}


def test_missing_bones_are_named_and_can_be_left_out(model_parts, tmp_path):
    """bvhtools' test3 has no hands and no toes: the error names them; a mapping with nulls drives it."""
    skeleton, neutral = model_parts
    character = read_character(BVHTOOLS_NO_HANDS)
    with pytest.raises(MappingError, match=r"Hand_L .*Hand_R .*Toes_L .*Toes_R"):
        find_mapping(character, skeleton, neutral)
    mapping = find_mapping(character, skeleton, neutral, allow_missing=True)
    assert mapping["Hand_L"] is None and mapping["LowerArm_L"] == "forearm.L" and mapping["Head"] == "face"
    path = write_mapping(tmp_path / "map.json", mapping, skeleton.joints, str(BVHTOOLS_NO_HANDS))
    assert read_mapping(path, character, skeleton.joints) == mapping
    bad = json.loads(path.read_text())
    bad["joints"]["Hand_L"], bad["joints"]["Tail"] = "no_such_bone", None
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"joints.Tail: not a joint of the model.*joints.Hand_L: 'no_such_bone'"):
        read_mapping(path, character, skeleton.joints)


def test_units_and_up_axes_are_found_and_can_be_given(walk):
    rigify, mixamo = read_character(RIGIFY), read_character(MIXAMO)
    assert (rigify.up, rigify.unit, mixamo.up, mixamo.unit) == ("z", 0.0254, "y", 0.01)
    assert read_character(BVHTOOLS_NO_HANDS).unit == 1.0
    given = read_character(RIGIFY, unit="in", up="z")
    assert np.array_equal(given.skeleton.offsets, rigify.skeleton.offsets)
    _, p = rigify.rest_transforms()
    assert 1.9 < p[:, 1].max() - p[:, 1].min() < 2.1 and p[:, 1].min() > -0.01   # a 2 m metarig, standing on y = 0
    with pytest.raises(ValueError, match="--rest first"):
        read_character(walk)     # Bandai-Namco's zero pose lies along x: not a standing pose


def test_rigify_bvh_holds_the_metarig_blender_builds():
    """The exported BVH against the armature's own bone table: every head in place (Z up, meters)."""
    table = json.loads((DATA / "rigify_metarig.json").read_text())["bones"]
    character = read_character(RIGIFY)
    _, p = character.rest_transforms()
    heads = {b["name"]: np.array(b["head"]) for b in table}
    file_axes = p @ AXES["z"]                      # Y-up world -> the file's Z-up axes (C^T p)
    assert len(table) == character.skeleton.num_joints
    for j, name in enumerate(character.skeleton.joints):
        assert np.abs(file_axes[j] - heads[name]).max() < 1e-4, name


@pytest.mark.parametrize("which", sorted(CHARACTERS) + ["bvhtools-no-hands"])
def test_model_to_character_and_back(which, model_parts, samples):
    """Every sample take onto the character and back: hands, feet and head where they were."""
    path, kw = CHARACTERS.get(which, (BVHTOOLS_NO_HANDS, {}))
    character, _, rt = _retarget(path, kw, model_parts, allow_missing=which.endswith("no-hands"))
    skeleton = model_parts[0]
    ends = [skeleton.index(n) for n in ENDS]
    worst = 0.0
    for take in samples:
        motion = load_motion(take)
        back = motion_to_model(motion_to_character(motion, character, rt), skeleton, rt)
        worst = max(worst, np.abs(back.global_transforms()[1][:, ends] - motion.global_transforms()[1][:, ends]).max())
    assert worst < 0.01


@pytest.mark.parametrize("which", ["mixamo", "rigify"])
def test_bones_point_where_the_models_do(which, model_parts, walk):
    """A mapped bone turns with its model joint from the rest-pose difference: T-pose or A-pose, each
    limb bone of the character points along the model's."""
    character, mapping, rt = _retarget(*CHARACTERS[which], model_parts)
    skeleton = model_parts[0]
    motion = load_motion(walk)
    on_it = motion_to_character(motion, character, rt)
    p_m, p_c = motion.global_transforms()[1], on_it.global_transforms()[1]
    for a, b in (("UpperArm_L", "LowerArm_L"), ("LowerArm_R", "Hand_R"), ("UpperLeg_L", "LowerLeg_L"),
                 ("LowerLeg_R", "Foot_R"), ("Foot_L", "Toes_L"), ("Neck", "Head")):
        u = p_m[:, skeleton.index(b)] - p_m[:, skeleton.index(a)]
        v = p_c[:, character.skeleton.index(mapping[b])] - p_c[:, character.skeleton.index(mapping[a])]
        cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        assert cos.min() > 1 - 1e-9, (a, b)


def test_character_bvh_is_written_in_its_own_unit_axes_and_layout(model_parts, walk, tmp_path):
    character, _, rt = _retarget(RIGIFY, {}, model_parts)
    motion = motion_to_character(load_motion(walk), character, rt)
    path = write_character_bvh(character, tmp_path / "out.bvh", motion.local_rotations, motion.root_positions,
                               motion.fps)
    original, written = read_bvh(RIGIFY, unit="in"), read_bvh(path, unit="in")
    assert written.names == original.names and np.abs(written.offsets - original.offsets).max() < 1e-6
    assert [c[-3:] for c in written.channels] == [c[-3:] for c in original.channels]
    back = read_character(path, unit="in", up="z")                # its frames read as the character again
    again = Motion.from_bvh(read_bvh(path, unit="in"))
    turned = np.einsum("ij,tj->ti", AXES["z"], again.root_positions)
    assert np.abs(turned - motion.root_positions).max() < 1e-6 and back.skeleton.joints == character.skeleton.joints
    joints = again.global_transforms()[1] @ AXES["z"].T                 # every joint, back in the Y-up world
    assert np.abs(joints - motion.global_transforms()[1]).max() < 1e-4


def _window_requests(take: Motion, on_it: Motion, mapping: dict, start: int, frames: int = 30):
    """The same window as a request on the model and on the character: keyframes, and position
    constraints on both hands and both feet on three frames, exact."""
    from betweener.rig.inference import request_from_motion

    at = [(f, n) for f in (8, 15, 22) for n in ("Hand_L", "Hand_R", "Foot_L", "Foot_R")]
    model = request_from_motion(take, start, frames, positions=at)
    character = request_from_motion(on_it, start, frames, positions=[(f, mapping[n]) for f, n in at])
    for r in (model, character):
        r["options"] = {"exact": True}
    return model, character


@pytest.mark.parametrize("which", sorted(CHARACTERS))
def test_inbetween_on_a_character(which, inbetweener, samples):
    """On sample takes retargeted onto the character: keyframes bit for bit, every hand and foot
    constraint met within 1 mm on its own bones, and motion L2P (over the hip-height ratio, on the
    mapped bones) within 10% of the same request on the model's skeleton."""
    path, kw = CHARACTERS[which]
    rig = CharacterInbetweener(inbetweener, read_character(path, **kw))
    sk, rt, mapping = rig.skeleton, rig.retarget, rig.mapping
    mapped = [sk.index(mapping[m]) for m in inbetweener.skeleton.joints]
    errors, ours, theirs = [], [], []
    for take_path in [p for p in samples if any(w in p.name for w in ("walk_normal", "run_active", "wave-both"))]:
        take = load_motion(take_path).with_contacts()
        on_it = motion_to_character(take, rig.character, rt)
        for start in sorted({5, take.num_frames - 35}):
            model_request, request = _window_requests(take, on_it, mapping, start)
            out = rig(request)
            rotations, positions = np.array(out["rotations"]), np.array(out["positions"])
            for key in request["keyframes"]:
                sent = np.array([key["rotations"][n] for n in sk.joints])
                assert np.array_equal(rotations[key["frame"]], sent)
                assert np.array_equal(np.array(out["root_positions"][key["frame"]]), np.array(key["root_position"]))
            errors += [np.linalg.norm(positions[c["frame"], sk.index(c["joint"])] - c["position"])
                       for c in request["constraints"]]
            truth = on_it.global_transforms()[1][start + 1:start + 29]
            ours.append(np.linalg.norm(positions[1:-1][:, mapped] - truth[:, mapped], axis=-1).mean() / rt.scale)
            model_out = np.array(inbetweener(model_request)["positions"])
            theirs.append(np.linalg.norm(model_out[1:-1] - take.global_transforms()[1][start + 1:start + 29],
                                         axis=-1).mean())
    assert max(errors) < 1e-3
    assert np.mean(ours) < 1.10 * np.mean(theirs), (np.mean(ours), np.mean(theirs))


def test_constraints_on_bones_the_model_lacks(inbetweener, walk):
    """A finger's position: refused without options.exact (the network cannot see it), met with it."""
    rig = CharacterInbetweener(inbetweener, read_character(MIXAMO))
    take = load_motion(walk).with_contacts()
    on_it = motion_to_character(take, rig.character, rig.retarget)
    from betweener.rig.inference import request_from_motion

    request = request_from_motion(on_it, 20, 20, positions=[(10, "mixamorig:LeftHandIndex4")])
    with pytest.raises(RequestError, match="LeftHandIndex4: not mapped"):
        rig(request)
    request["options"] = {"exact": True}
    target = np.array(request["constraints"][0]["position"]) + [0.0, 0.05, 0.05]
    request["constraints"][0]["position"] = target.tolist()
    out = rig(request)
    finger = np.array(out["positions"])[10, rig.skeleton.index("mixamorig:LeftHandIndex4")]
    assert np.linalg.norm(finger - target) < 1e-3


def test_cli_maps_and_inbetweens_a_character(tmp_path, walk, model_parts):
    from betweener.cli import main
    from betweener.rig.inference import request_from_motion

    map_path, req_path, out_path, bvh_path = (tmp_path / n for n in ("map.json", "req.json", "out.json", "out.bvh"))
    assert main(["character", "map", str(RIGIFY), "-o", str(map_path)]) == 0
    assert json.loads(map_path.read_text())["joints"]["Head"] == "spine.006"
    assert main(["character", "map", str(BVHTOOLS_NO_HANDS)]) == 1        # no hands: named, and nothing written
    character, _, rt = _retarget(RIGIFY, {}, model_parts)
    on_it = motion_to_character(load_motion(walk), character, rt)
    req_path.write_text(json.dumps(request_from_motion(on_it, 0, 24)))
    assert main(["inbetween", str(req_path), "-o", str(out_path), "--character", str(RIGIFY), "--map", str(map_path),
                 "--backend", "torch", "--bvh", str(bvh_path)]) == 0
    out = json.loads(out_path.read_text())
    assert out["joints"] == list(character.skeleton.joints) and len(out["positions"]) == 24
    written = read_bvh(bvh_path, unit="in")
    assert written.names == read_bvh(RIGIFY).names and written.num_frames == 24


@pytest.fixture(scope="module")
def rigged(inbetweener):
    """Characters as a rig and the server answer with them (betweener edit --character)."""
    return {which: CharacterInbetweener(inbetweener, read_character(path, **kw))
            for which, (path, kw) in CHARACTERS.items() if which in ("mixamo", "rigify")}


@pytest.mark.parametrize("which", ["mixamo", "rigify"])
def test_a_rig_animates_a_character(which, rigged, inbetweener):
    """Issue 19: a Rig (the editor's and the server's) on a character: a new shot starts from the
    model's neutral pose on it, a hand drag is met on its own bones, a channel constraint pins
    its channel only, and its BVH comes back in the file's own layout, unit and axes."""
    import torch

    from betweener.core.rotations import euler_to_matrix, matrix_to_euler, matrix_to_quaternion, quaternion_to_matrix
    from betweener.formats.character import read_character_take
    from betweener.rig.request import EULER_ORDER
    from betweener.rig.session import Rig

    def euler(motion, frame, joint):  # the joint's world orientation as the graph's Euler angles
        return matrix_to_euler(quaternion_to_matrix(torch.from_numpy(motion.global_transforms()[0][frame, joint])),
                               EULER_ORDER).numpy()

    ci = rigged[which]
    rig = Rig.new(ci, 30)
    first = rig.regenerate()
    _, p = first.global_transforms()
    feet = list(ci.skeleton.feet)
    hips = ci.skeleton.index(ci.mapping["Hips"])
    model_hips = float(inbetweener.neutral_pose["root_position"][1])
    assert p[0, feet, 1].min() < 0.15, "the neutral pose stands on the floor"
    assert p[0, hips, 1] == pytest.approx(ci.retarget.scale * model_hips, rel=1e-6)
    hand = ci.mapping["Hand_L"]
    j = ci.skeleton.index(hand)
    target = (p[14, j] + np.array([0.15, 0.2, 0.1])).tolist()
    rig.set_constraint(14, hand, "position", target)
    m = rig.regenerate()
    assert np.linalg.norm(m.global_transforms()[1][14, j] - target) < 1e-3
    # one Euler channel of the hand's world orientation at frame 20; the others are the motion's
    free = euler(m, 20, j)
    sent = free + np.array([0.4, 0.3, -0.4])
    q = matrix_to_quaternion(euler_to_matrix(torch.from_numpy(sent), EULER_ORDER)).tolist()
    rig.set_constraint(20, hand, "rotation", q, channels=[1])
    got = euler(rig.regenerate(), 20, j)
    assert abs(got[1] - sent[1]) < 1e-6
    np.testing.assert_allclose(got[[0, 2]], free[[0, 2]], atol=1e-6)
    m = rig.regenerate()
    text = rig.bvh_text()
    source = CHARACTERS[which][0].read_text()
    assert text.split("{")[0].split() == source.split("{")[0].split(), "the file's own root"
    back = read_character_take(ci.character, text, "shot")
    np.testing.assert_allclose(back.root_positions, m.root_positions, atol=1e-5)
    np.testing.assert_allclose(np.abs((back.local_rotations * m.local_rotations).sum(-1)), 1.0, atol=1e-9)
    assert rig.import_take(text, "shot") == "shot"
    with pytest.raises(RequestError, match="is not the character's"):
        rig.import_take(inbetweener.bvh_text(Rig.new(inbetweener, 5).regenerate()), "model")


def test_the_server_serves_a_character(rigged, tmp_path):
    """Issue 19: the server on a character (betweener serve/edit --character): /api/info is its
    skeleton (what the editor draws), sessions name its bones, export.bvh is its own file."""
    from fastapi.testclient import TestClient

    from betweener.server.app import create_app

    ci = rigged["rigify"]
    app = create_app(ci, tmp_path / "projects", token="t", allow_hosts=["testserver"])
    with TestClient(app, headers={"Authorization": "Bearer t"}) as client:
        info = client.get("/api/info").json()
        assert info["joints"] == list(ci.skeleton.joints) and info["parents"] == list(ci.skeleton.parents)
        assert info["character"]["up"] == "z" and info["feet"] == [ci.skeleton.joints[f] for f in ci.skeleton.feet]
        sid = client.post("/api/sessions", json={"frames": 30}).json()["id"]
        r = client.put(f"/api/sessions/{sid}/constraints", json={"frame": 12, "joint": "hand.L",
                                                                 "position": [0.4, 1.3, 0.5]})
        assert r.status_code == 200, r.text
        motion = client.get(f"/api/sessions/{sid}/motion").json()
        assert motion["joints"] == list(ci.skeleton.joints)
        j = ci.skeleton.index("hand.L")
        assert np.linalg.norm(np.array(motion["positions"][12][j]) - [0.4, 1.3, 0.5]) < 1e-3
        text = client.get(f"/api/sessions/{sid}/export.bvh").text
        assert text.split("{")[0].split() == ["HIERARCHY", "ROOT", "spine"]


def test_sessions_on_a_character_sent_by_the_client_and_its_projects(inbetweener, tmp_path):
    """Issue 19: the editor loads a character: POST /api/sessions with ``character`` (its BVH's text
    and how to read it) opens a shot on it; /info and /character give its skeleton and file; a
    project saved from it holds the character (and an edited mapping) and reopens on it, also on
    a server of another skeleton; a character that cannot be read or mapped is refused in words."""
    from fastapi.testclient import TestClient

    from betweener.server.app import create_app

    app = create_app(inbetweener, tmp_path / "projects", token="t", allow_hosts=["testserver"])
    rigify = RIGIFY.read_text()
    found = CharacterInbetweener(inbetweener, read_character(RIGIFY)).mapping
    mapping = mapping_dict({**found, "Chest": "spine.002"}, inbetweener.skeleton.joints, "rigify")
    with TestClient(app, headers={"Authorization": "Bearer t"}) as client:
        r = client.post("/api/sessions", json={"frames": 20, "character": {"source": "rigify.bvh", "bvh": rigify,
                                                                           "mapping": mapping}})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert r.json()["project"]["character"]["up"] == "z" and "bvh" not in r.json()["project"]["character"]
        info = client.get(f"/api/sessions/{sid}/info").json()
        assert info["joints"][:2] == ["spine", "spine.001"] and info["character"]["mapping"]["Chest"] == "spine.002"
        assert client.get("/api/info").json()["joints"][0] == "Hips", "the server's own skeleton is unchanged"
        assert client.get(f"/api/sessions/{sid}/character").json()["character"]["bvh"] == rigify
        client.put(f"/api/sessions/{sid}/constraints", json={"frame": 9, "joint": "hand.R", "position": [-0.4, 1.2, 0.4]})
        before = client.get(f"/api/sessions/{sid}/motion").json()
        assert client.put("/api/projects/hero", json={"session": sid}).status_code == 200
        saved = json.loads((tmp_path / "projects" / "hero.json").read_text())
        assert saved["character"]["bvh"] == rigify and saved["character"]["mapping"]["joints"]["Chest"] == "spine.002"
        reopened = client.post("/api/sessions", json={"project": "hero"}).json()["id"]
        after = client.get(f"/api/sessions/{reopened}/motion").json()
        np.testing.assert_allclose(after["positions"], before["positions"], atol=1e-9)
        assert client.get(f"/api/sessions/{reopened}/info").json()["character"]["mapping"]["Chest"] == "spine.002"
        r = client.post("/api/sessions", json={"character": {"bvh": "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n"
                                                                    "CHANNELS 3 Xrotation Yrotation Zrotation\n}\n"
                                                                    "MOTION\nFrames: 1\nFrame Time: 0.033\n0 0 0\n"}})
        assert r.status_code == 422 and r.json()["detail"].startswith("character: "), r.text
    # the project opens on its character on a server of another skeleton (started on a character)
    other = create_app(CharacterInbetweener(inbetweener, read_character(MIXAMO)), tmp_path / "projects", token="t",
                       allow_hosts=["testserver"])
    with TestClient(other, headers={"Authorization": "Bearer t"}) as client:
        sid = client.post("/api/sessions", json={"project": "hero"}).json()["id"]
        assert client.get(f"/api/sessions/{sid}/motion").json()["joints"][0] == "spine"


def test_a_gltf_skin_is_a_character(inbetweener, tmp_path):
    """Issue 19: a GLB's skin read as a character (formats/gltf.py): Blender's glTF export of the
    Mixamo skeleton (bones in cm under an armature node turned and scaled 0.01, rolled bone
    frames) has the BVH fixture's bones and rest joint positions; its local rotations are its
    nodes' own; files without a usable skin are refused in words, also by the server."""
    import struct

    from fastapi.testclient import TestClient

    from betweener.formats.gltf import gltf_json, skin_bvh
    from betweener.server.app import create_app

    glb, bvh = read_character(GLTF), read_character(MIXAMO)
    assert glb.skeleton.joints == bvh.skeleton.joints and glb.up == "y" and glb.unit == 1.0
    order = [bvh.skeleton.joints.index(n) for n in glb.skeleton.joints]
    np.testing.assert_allclose(glb.rest_transforms()[1], bvh.rest_transforms()[1][order], atol=1e-5)
    data = GLTF.read_bytes()
    nodes = gltf_json(data)["nodes"]
    _, order_nodes = skin_bvh(data)
    spine = glb.skeleton.index("mixamorig:Spine")
    x, y, z, w = nodes[order_nodes[spine]]["rotation"]
    assert np.abs(np.abs(np.dot(glb.rest_rotations[spine], [w, x, y, z])) - 1) < 1e-6, "the node's own rotation"
    d = gltf_json(data)
    no_skin = json.dumps({**{k: v for k, v in d.items() if k != "skins"}}).encode()
    with pytest.raises(ValueError, match="no skin 0 .it has 0.: a character needs a skinned mesh"):
        skin_bvh(no_skin)
    with pytest.raises(ValueError, match="not glTF"):
        gltf_json(b"[1, 2]")
    with pytest.raises(ValueError, match="not a glTF 2.0 binary"):
        gltf_json(struct.pack("<III", 0x46546C67, 1, 20) + struct.pack("<II", 0, 0x4E4F534A))
    app = create_app(inbetweener, tmp_path / "projects", token="t", allow_hosts=["testserver"])
    with TestClient(app, headers={"Authorization": "Bearer t"}) as client:
        r = client.post("/api/characters/gltf?name=hero", content=data)
        assert r.status_code == 200, r.text
        assert r.json()["nodes"] == order_nodes and r.json()["character"]["rest"] == "first"
        digest = r.json()["character"]["gltf"]
        assert digest == hashlib.sha256(data).hexdigest(), "the file is kept by its SHA-256"
        assert client.get(f"/api/characters/gltf/{digest}").content == data
        assert client.get(f"/api/characters/gltf/{digest}/nodes").json() == {"nodes": r.json()["nodes"]}
        assert client.get(f"/api/characters/gltf/{'0' * 64}/nodes").status_code == 404
        session = client.post("/api/sessions", json={"frames": 20, "character": r.json()["character"]})
        assert session.status_code == 201, session.text
        sid = session.json()["id"]
        assert client.get(f"/api/sessions/{sid}/info").json()["joints"] == list(glb.skeleton.joints)
        assert client.get(f"/api/sessions/{sid}/info").json()["character"]["gltf"] == digest
        # a project on it keeps the file's name: reopened, the editor fetches its mesh by it
        assert client.put("/api/projects/hero-shot", json={"session": sid}).status_code == 200
        reopened = client.post("/api/sessions", json={"project": "hero-shot"})
        assert reopened.status_code == 201, reopened.text
        assert client.get(f"/api/sessions/{reopened.json()['id']}/info").json()["character"]["gltf"] == digest
        assert client.get(f"/api/characters/gltf/{'0' * 64}").status_code == 404
        assert client.get("/api/characters/gltf/..%2Fhero-shot.json").status_code in (400, 404)
        assert client.get("/api/characters/gltf/ABC").status_code == 400
        r = client.post("/api/characters/gltf?name=hero", content=no_skin)
        assert r.status_code == 422 and "a character needs a skinned mesh" in r.json()["detail"]


@pytest.mark.parametrize("which", sorted(CHARACTERS))
def test_the_trunk_is_stiffer_in_the_characters_post_pass(which, inbetweener):
    """The bones between the hips and the upper arms (spine bones, clavicles) carry TRUNK_STIFFNESS
    in the character's exact post-pass; the hips, arms, legs and head carry 1."""
    from betweener.rig.character import TRUNK_STIFFNESS

    path, kw = CHARACTERS[which]
    rig = CharacterInbetweener(inbetweener, read_character(path, **kw))
    sk, m = rig.skeleton, rig.mapping
    stiff = {sk.joints[j] for j in np.flatnonzero(rig.stiffness == TRUNK_STIFFNESS)}
    assert {m["Spine"], m["Chest"], m["Shoulder_L"], m["Shoulder_R"]} <= stiff
    assert not stiff & {m[n] for n in ("Hips", "UpperArm_L", "Hand_R", "Head", "Neck", "UpperLeg_L", "Foot_R")}
    assert set(np.unique(rig.stiffness)) == {1.0, TRUNK_STIFFNESS}
