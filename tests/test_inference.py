import json
from pathlib import Path

import numpy as np
import pytest
import torch

from betweener.cli import main
from betweener.formats.motion import Motion, load_motion
from betweener.models.registry import load_checkpoint, load_model, save_checkpoint
from betweener.models.skel_betweener import ModelConfig, SkelBetweener
from betweener.rig.inference import Inbetweener, request_from_motion
from betweener.rig.request import parse_request
from betweener.training.train import TrainConfig


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, walk):
    """A small model with a non-zero decoder, so the output differs from the guess."""
    sk = load_motion(walk).skeleton
    torch.manual_seed(0)
    model = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8), sk.parents, sk.feet)
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.05)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, model, sk, TrainConfig())
    return path


@pytest.fixture(scope="module")
def motion(walk):
    return load_motion(walk).with_contacts()


def test_inbetween_returns_the_requested_keyframes_exactly(tmp_path, checkpoint, motion):
    req = request_from_motion(motion, 40, 30, positions=[(12, "Hand_L")], rotations=[(15, "Head")],
                              contacts=[(9, "Foot_L")])
    src, dst, bvh = tmp_path / "r.json", tmp_path / "m.json", tmp_path / "m.bvh"
    src.write_text(json.dumps(req))
    assert main(["inbetween", str(src), "-o", str(dst), "--bvh", str(bvh), "--checkpoint", str(checkpoint)]) == 0
    out = json.loads(dst.read_text())
    assert out["format"] == "betweener.motion/1" and out["joints"] == list(motion.skeleton.joints)
    rot, root = np.asarray(out["rotations"]), np.asarray(out["root_positions"])
    assert rot.shape == (30, 21, 4) and np.asarray(out["positions"]).shape == (30, 21, 3)
    for f in (0, 29):
        assert np.array_equal(rot[f], motion.local_rotations[40 + f])
        assert np.array_equal(root[f], motion.root_positions[40 + f])
    # positions are the FK of the result, so bone lengths are exact
    back = Motion.from_json_dict(out, motion.skeleton)
    np.testing.assert_allclose(back.global_transforms()[1], np.asarray(out["positions"]), atol=1e-9)
    assert load_motion(bvh).num_frames == 30
    # the motion lives in the request's world frame: it ends near the requested end
    assert np.linalg.norm(np.asarray(out["positions"])[28, 0] - root[29]) < 0.2


def test_world_frame_does_not_change_the_answer(checkpoint, motion):
    """Turning and moving the whole request turns and moves the answer the same way."""
    rig = Inbetweener.load(checkpoint)
    req = request_from_motion(motion, 10, 20, positions=[(8, "Hand_R")])
    a = np.asarray(rig(req)["positions"])
    c, s = np.cos(0.7), np.sin(0.7)
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    q = [np.cos(0.35), 0, np.sin(0.35), 0]
    from betweener.core.rotations import quaternion_multiply

    moved = json.loads(json.dumps(req))
    for k in moved["keyframes"]:
        k["root_position"] = (turn @ np.asarray(k["root_position"]) + [1.0, 0, -2.0]).tolist()
        hips = torch.tensor(k["rotations"]["Hips"], dtype=torch.float64)
        k["rotations"]["Hips"] = quaternion_multiply(torch.tensor(q, dtype=torch.float64), hips).tolist()
    for con in moved["constraints"]:
        con["position"] = (turn @ np.asarray(con["position"]) + [1.0, 0, -2.0]).tolist()
    b = np.asarray(rig(moved)["positions"])
    np.testing.assert_allclose(b, a @ turn.T + [1.0, 0, -2.0], atol=2e-4)


def test_batch_jsonl_and_errors(tmp_path, checkpoint, motion, capsys):
    reqs = [request_from_motion(motion, s, 12) for s in (0, 30, 60)]
    src, dst = tmp_path / "r.jsonl", tmp_path / "m.jsonl"
    src.write_text("\n".join(json.dumps(r) for r in reqs) + "\n")
    assert main(["inbetween", str(src), "-o", str(dst), "--checkpoint", str(checkpoint)]) == 0
    lines = dst.read_text().splitlines()
    assert len(lines) == 3 and all(json.loads(ln)["format"] == "betweener.motion/1" for ln in lines)
    bad = json.loads(json.dumps(reqs[1]))
    bad["constraints"] = [{"frame": 3, "joint": "Tail", "position": [0, 1, 0]}]
    src.write_text(json.dumps(reqs[0]) + "\n" + json.dumps(bad) + "\n")
    dst.unlink()
    assert main(["inbetween", str(src), "-o", str(dst), "--checkpoint", str(checkpoint)]) == 1
    err = capsys.readouterr().err
    assert "r.jsonl:2" in err and "constraints[0].joint: unknown joint 'Tail'" in err
    assert not dst.exists()  # nothing half-written
    exact = dict(reqs[0], options={"exact": True})
    (tmp_path / "e.json").write_text(json.dumps(exact))
    assert main(["inbetween", str(tmp_path / "e.json"), "-o", str(tmp_path / "e.out.json"),
                 "--checkpoint", str(checkpoint)]) == 0


def test_info_json(checkpoint, capsys):
    assert main(["info", "--json", "--checkpoint", str(checkpoint)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert set(info) >= {"joints", "parents", "offsets", "fps", "config"}
    assert len(info["joints"]) == 21 and info["parents"][0] == -1 and info["fps"] == 30
    assert np.asarray(info["offsets"]).shape == (21, 3)
    assert info["config"]["width"] == 32


@pytest.mark.parametrize("exact", [False, True])
def test_area_of_influence_leaves_farther_frames_alone(checkpoint, motion, exact):
    """A constraint with radius r changes no frame farther than r from its own (<= 1 mm), while
    the same constraint without a radius changes the whole window; one elsewhere still acts."""
    rig = Inbetweener.load(checkpoint)
    base = request_from_motion(motion, 20, 30, positions=[(22, "Hand_R")])
    base["options"] = {"exact": exact}
    before = np.asarray(rig(base)["positions"])
    pushed = json.loads(json.dumps(base))
    target = np.asarray(before[12, motion.skeleton.index("Hand_L")]) + [0.15, 0.1, 0.0]
    pushed["constraints"].append({"frame": 12, "joint": "Hand_L", "position": target.tolist(), "radius": 4})
    after = np.asarray(rig(pushed)["positions"])
    moved = np.linalg.norm(after - before, axis=-1).max(-1)                    # (T,) per frame, m
    far = np.abs(np.arange(30) - 12) > 4
    assert moved[far].max() <= 1e-3
    assert moved[~far].max() > 0                                               # it acted where it is
    if exact:
        assert np.linalg.norm(after[12, motion.skeleton.index("Hand_L")] - target) < 1e-6
    del pushed["constraints"][-1]["radius"]
    everywhere = np.linalg.norm(np.asarray(rig(pushed)["positions"]) - before, axis=-1).max(-1)
    assert everywhere[far].max() > max(moved[far].max(), 1e-9)               # without a radius it reaches farther


def test_radius_is_validated(checkpoint, motion):
    from betweener.rig.request import RequestError

    rig = Inbetweener.load(checkpoint)
    req = request_from_motion(motion, 20, 12)
    req["constraints"] = [{"frame": 5, "joint": "Hand_L", "position": [0, 1, 0], "radius": -1}]
    with pytest.raises(RequestError, match="radius"):
        rig(req)


def test_a_constant_falloff_holds_the_whole_effect_within_the_radius_and_nothing_beyond(checkpoint, motion):
    """falloff "constant" blends the network's motion with the constraint in more than the default
    smooth one inside the radius; the returned motion moves there at least as much, frames beyond
    it stay those without the constraint (to rounding: the post-pass that keeps the network's reach
    solves every constraint of the window together), and without a radius a falloff changes
    nothing. (Where the post-pass meets the constraint, within exact.NEAR of the network's reach,
    its own kernel shapes the motion around it, so the returned motion shows the shape less.)"""
    rig = Inbetweener.load(checkpoint)
    base = request_from_motion(motion, 20, 30, positions=[(22, "Hand_R")])
    before = np.asarray(rig(base)["positions"])
    target = np.asarray(before[12, motion.skeleton.index("Hand_L")]) + [0.15, 0.1, 0.0]

    def pushed(**extra) -> dict:
        out = json.loads(json.dumps(base))
        out["constraints"].append({"frame": 12, "joint": "Hand_L", "position": target.tolist(), **extra})
        return out

    def moved(**extra) -> np.ndarray:
        after = np.asarray(rig(pushed(**extra))["positions"])
        return np.linalg.norm(after - before, axis=-1).max(-1)                  # (T,) per frame, m

    def blended(request: dict) -> np.ndarray:  # the network's motion before the post-pass: local rotations (T, J, 4)
        return rig._blended(parse_request(request, rig.skeleton), smooth=False)[0].numpy()

    smooth, constant = moved(radius=4), moved(radius=4, falloff="constant")
    assert np.array_equal(moved(radius=4, falloff="smooth"), smooth)           # the default
    far, near = np.abs(np.arange(30) - 12) > 4, np.abs(np.arange(30) - 12) <= 4
    assert constant[far].max() < 1e-12 and smooth[far].max() < 1e-12           # as without it
    assert constant[12] == smooth[12] and (constant[near] >= smooth[near] - 1e-12).all()
    unpushed = blended(base)
    turned = [np.abs(blended(pushed(radius=4, falloff=f)) - unpushed)[near].sum() for f in ("smooth", "constant")]
    assert turned[1] > turned[0] + 1e-3
    assert np.array_equal(moved(falloff="constant"), moved())                 # no radius: no effect


def test_falloff_is_validated(checkpoint, motion):
    from typing import get_args

    from betweener.core.exact import FALLOFF_SHAPES
    from betweener.rig.request import Falloff, RequestError

    assert get_args(Falloff) == FALLOFF_SHAPES  # a request's names are the shapes, in the order of their codes

    rig = Inbetweener.load(checkpoint)
    req = request_from_motion(motion, 20, 12)
    req["constraints"] = [{"frame": 5, "joint": "Hand_L", "position": [0, 1, 0], "radius": 3, "falloff": "cubic"}]
    with pytest.raises(RequestError, match=r"constraints\[0\]\.falloff: Input should be 'smooth', 'linear' or "
                                           "'constant'"):
        rig(req)


def _global_rotations(rig: Inbetweener, req: dict, sk) -> torch.Tensor:
    """The answer's global orientations (T, J, 3, 3)."""
    from betweener.core.rotations import quaternion_to_matrix

    return quaternion_to_matrix(torch.from_numpy(Motion.from_json_dict(rig(req), sk).global_transforms()[0]))


def _euler(grot: torch.Tensor, frame: int, joint: int, parent: int | None) -> np.ndarray:
    """A joint's orientation at ``frame`` as Euler angles in the graph's order, in the world or
    relative to ``parent``'s."""
    from betweener.core.rotations import matrix_to_euler
    from betweener.rig.request import EULER_ORDER

    R = grot[frame, joint] if parent is None else grot[frame, parent].T @ grot[frame, joint]
    return matrix_to_euler(R, EULER_ORDER).numpy()


@pytest.mark.parametrize("space", ["global", "local"])
def test_a_channel_constraint_pins_its_channel_and_leaves_the_others_to_the_motion(checkpoint, motion, space):
    """A rotation constraint with ``channels: [1]`` meets that Euler channel, with or without
    options.exact, while the other two are the motion's without the constraint, not the (different)
    ones it was sent with."""
    from betweener.core.rotations import euler_to_matrix, matrix_to_quaternion
    from betweener.rig.request import EULER_ORDER

    rig, sk = Inbetweener.load(checkpoint), motion.skeleton
    req = request_from_motion(motion, 20, 30)
    req["options"] = {"exact": True}
    j = sk.index("Hand_L")
    parent = sk.parents[j] if space == "local" else None
    before = _global_rotations(rig, req, sk)
    free = _euler(before, 12, j, parent)
    sent = free + np.array([0.3, 0.4, -0.3])                                   # channels 0 and 2 off the motion
    R = euler_to_matrix(torch.from_numpy(sent), EULER_ORDER)
    if parent is not None:  # the editor composes a local triple with the parent's orientation shown
        R = before[12, parent] @ R
    req["constraints"] = [{"frame": 12, "joint": "Hand_L", "rotation": matrix_to_quaternion(R).tolist(),
                           "channels": [1], "space": space}]
    for exact in (True, False):
        req["options"] = {"exact": exact}
        got = _euler(_global_rotations(rig, req, sk), 12, j, parent)
        assert abs(got[1] - sent[1]) < 1e-6
        np.testing.assert_allclose(got[[0, 2]], free[[0, 2]], atol=1e-6)
        assert np.abs(got[[0, 2]] - sent[[0, 2]]).min() > 0.25                 # not frozen at the values sent


def test_a_channel_constraint_takes_no_extra_pass(checkpoint, motion, monkeypatch):
    """A channel constraint costs no network pass more than a whole rotation (the network does not
    see it; the post-pass meets it), and ``space`` alone changes nothing, bit for bit."""
    rig = Inbetweener.load(checkpoint)
    req = request_from_motion(motion, 20, 30, rotations=[(12, "Hand_L")])
    req["options"] = {"exact": True}
    calls = []
    generate = rig._generate
    monkeypatch.setattr(rig, "_generate", lambda *a: calls.append(1) or generate(*a))
    whole = rig(req)
    req["constraints"][0]["space"] = "local"
    assert rig(req)["rotations"] == whole["rotations"]
    req["constraints"][0]["channels"] = [2]
    assert rig(req)["rotations"] != whole["rotations"]
    assert len(calls) == 3


@pytest.mark.parametrize("channels, message", [
    ([], r"constraints\[0\]\.channels: List should have at least 1 item"),
    ([1, 1], r"constraints\[0\]\.channels: each channel at most once"),
    ([3], r"constraints\[0\]\.channels\[0\]: Input should be less than or equal to 2"),
    ("all", r"constraints\[0\]\.channels: Input should be a valid list"),
])
def test_channels_are_validated(checkpoint, motion, channels, message):
    from betweener.rig.request import RequestError

    rig = Inbetweener.load(checkpoint)
    req = request_from_motion(motion, 20, 12)
    req["constraints"] = [{"frame": 5, "joint": "Hand_L", "rotation": [1, 0, 0, 0], "channels": channels}]
    with pytest.raises(RequestError, match=message):
        rig(req)
    req["constraints"] = [{"frame": 5, "joint": "Hand_L", "position": [0, 1, 0], "channels": [0]}]
    with pytest.raises(RequestError, match=r"constraints\[0\]\.channels: channels are only given with a rotation"):
        rig(req)


def test_a_rotation_far_from_the_motion_leaves_a_root_constraint_met():
    """A graph drag's channel constraint (the network does not see it, so the post-pass turns the
    hand far) and a root raised 40 cm six frames on, where the feet are planted: both are met.
    The post-pass's first steps were cut short by the hand's turn, and the planted feet, held
    where the first step left them, kept the root 6 mm off."""
    from betweener.rig.session import Rig

    rig = Rig.new(Inbetweener.load(), 30)  # the bundled model: the case is its motion's
    rig.set_constraint(18, "Hand_L", "rotation", [0.98317, -0.11094, 0.03275, -0.14142], channels=[0])
    target = [-0.004943691, 1.3603616229268998, 0.8493719]
    rig.set_constraint(24, "Hips", "position", target)
    assert np.linalg.norm(rig.regenerate().root_positions[24] - target) < 1e-6


MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.mark.parametrize("checkpoint", sorted(p.name for p in MODELS.glob("*.pt")))
def test_every_committed_checkpoint_answers_inbetween(tmp_path, checkpoint, walk):
    """Issue 18: `betweener inbetween --checkpoint` works for every checkpoint under models/; an
    editing model (SKEL-Betweener*) is given the take itself as its base motion."""
    path = MODELS / checkpoint
    take = load_motion(walk)
    request = request_from_motion(take, 10, 30, positions=[(15, "Hand_L")])
    if Inbetweener.load(path, backend="torch").editing:
        window = slice(10, 40)
        base = Motion(take.skeleton, take.local_rotations[window], take.root_positions[window], take.fps)
        request["base_motion"] = base.to_json_dict()
    (tmp_path / "r.json").write_text(json.dumps(request))
    assert main(["inbetween", str(tmp_path / "r.json"), "-o", str(tmp_path / "m.json"), "--checkpoint", str(path),
                 "--backend", "torch"]) == 0
    out = json.loads((tmp_path / "m.json").read_text())
    assert len(out["root_positions"]) == 30 and np.isfinite(np.asarray(out["positions"])).all()


def test_a_checkpoint_with_options_this_version_lacks_says_which(tmp_path, checkpoint):
    state = load_checkpoint(checkpoint)
    state["model_config"]["halo"] = True  # as a later version might write
    newer = tmp_path / "newer.pt"
    torch.save(state, newer)
    with pytest.raises(ValueError, match="unknown ModelConfig options: halo"):
        load_model(newer)
