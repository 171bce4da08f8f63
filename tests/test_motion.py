import json

import numpy as np
import pytest
import torch

from betweener.cli import main
from betweener.core.rotations import quaternion_geodesic_distance
from betweener.formats.bvh import parse_bvh, read_bvh
from betweener.formats.motion import Motion, load_motion, save_motion


def _same_motion(a: Motion, b: Motion, atol=1e-6):
    qa, pa = a.global_transforms()
    qb, pb = b.global_transforms()
    np.testing.assert_allclose(pa, pb, atol=atol)
    ang = quaternion_geodesic_distance(torch.from_numpy(qa), torch.from_numpy(qb))
    assert float(ang.max()) < 1e-5


def test_convert_bvh_to_npz_fields(tmp_path, walk):
    out = tmp_path / "walk.npz"
    assert main(["convert", str(walk), str(out)]) == 0
    z = np.load(out)
    t = read_bvh(walk).num_frames
    assert z["global_positions"].shape == (t, 21, 3)
    assert z["global_rotations"].shape == (t, 21, 4)
    assert z["local_rotations"].shape == (t, 21, 4)
    assert z["root_positions"].shape == (t, 3)
    assert list(z["parents"][:3]) == [-1, 0, 1]
    assert list(z["joints"][:2]) == ["Hips", "Spine"]
    assert float(z["fps"]) == pytest.approx(30.0, rel=1e-4)
    assert z["contacts"].shape == (t, 2)
    # meters: the hips of a standing adult are about 0.9 m up
    assert 0.8 < z["global_positions"][0, 0, 1] < 1.0
    np.testing.assert_allclose(np.linalg.norm(z["global_rotations"], axis=-1), 1.0, atol=1e-9)


def test_npz_to_bvh_round_trip(tmp_path, walk):
    npz, bvh = tmp_path / "w.npz", tmp_path / "w.bvh"
    assert main(["convert", str(walk), str(npz)]) == 0
    assert main(["convert", str(npz), str(bvh)]) == 0
    _same_motion(load_motion(walk), load_motion(bvh), atol=2e-6)  # 6 printed decimals of cm and degrees


def test_bvh_to_json_is_motion_format(tmp_path, walk):
    out = tmp_path / "w.json"
    assert main(["convert", str(walk), str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["format"] == "betweener.motion/1"
    assert set(d) == {"format", "fps", "joints", "parents", "root_positions", "rotations", "positions", "contacts"}
    t = len(d["root_positions"])
    assert np.asarray(d["rotations"]).shape == (t, 21, 4)
    assert np.asarray(d["positions"]).shape == (t, 21, 3)
    assert np.asarray(d["contacts"]).shape == (t, 2)
    back = Motion.from_json_dict(d)
    _same_motion(load_motion(walk), back)
    np.testing.assert_allclose(back.skeleton.offsets, load_motion(walk).skeleton.offsets, atol=1e-9)


def test_units_scale_on_read_and_write(tmp_path, walk):
    m_cm = load_motion(walk)
    save_motion(m_cm, tmp_path / "m.bvh", unit="m")
    m_m = load_motion(tmp_path / "m.bvh", unit="m")
    _same_motion(m_cm, m_m, atol=2e-6)
    text = (tmp_path / "m.bvh").read_text()
    assert "OFFSET 0.157357" in text  # the Spine offset, written in meters


def test_animated_non_root_translation_is_refused():
    text = """HIERARCHY
ROOT A
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
 JOINT B
 {
  OFFSET 0 10 0
  CHANNELS 3 Xposition Yposition Zposition
  End Site
  {
   OFFSET 0 5 0
  }
 }
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 0 0 0 0 10 0
1 2 3 0 0 0 0 12 0
"""
    with pytest.raises(ValueError, match="'B' has position channels that move by up to 0.02 m"):
        Motion.from_bvh(parse_bvh(text))
    still = text.replace("1 2 3 0 0 0 0 12 0", "1 2 3 0 0 0 0 10.00001 0")
    m = Motion.from_bvh(parse_bvh(still))  # print noise is read as the fixed offset
    np.testing.assert_allclose(m.skeleton.offsets[1], [0, 0.1, 0])
    np.testing.assert_allclose(m.root_positions[1], [0.01, 0.02, 0.03])


def test_unknown_format_is_refused(tmp_path, walk):
    with pytest.raises(ValueError, match="unknown motion format"):
        save_motion(load_motion(walk), tmp_path / "x.fbx")
    assert main(["convert", str(walk), str(tmp_path / "x.fbx")]) == 1


def test_partial_rotation_channels_and_any_order():
    text = """HIERARCHY
ROOT A
{
 OFFSET 0 0 0
 CHANNELS 4 Xposition Yposition Zposition Yrotation
 JOINT B
 {
  OFFSET 0 10 0
  CHANNELS 2 Zrotation Xrotation
  JOINT C
  {
   OFFSET 0 10 0
   CHANNELS 3 Xrotation Yrotation Zrotation
   End Site
   {
    OFFSET 0 5 0
   }
  }
 }
}
MOTION
Frames: 1
Frame Time: 0.04
0 0 0 90 90 0 0 0 0
"""
    m = Motion.from_bvh(parse_bvh(text))
    _, gpos = m.global_transforms()
    # A turns 90 about Y (no effect on the Y bone), B turns 90 about Z: C lies along -X of A's frame,
    # and A's 90 about Y maps -X to +Z
    np.testing.assert_allclose(gpos[0, 2], [0.0, 0.1, 0.1], atol=1e-12)
    assert m.fps == pytest.approx(25.0)
