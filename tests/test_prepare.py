import io
import json
import tarfile

import numpy as np
import pytest
from synthetic import lafan1_like_bvh

from betweener.cli import main
from betweener.data.cache import MotionCache
from betweener.data.prepare import split_by_take_number, split_lafan1


def test_split_by_take_number():
    assert split_by_take_number("dataset-2_walk_normal_010.bvh") == "test"
    assert split_by_take_number("dataset-2_walk_normal_100.bvh") == "test"
    assert split_by_take_number("dataset-2_walk_normal_015.bvh") == "validation"
    assert split_by_take_number("dataset-2_walk_normal_001.bvh") == "train"
    assert split_by_take_number("data/dataset-2_raise-up-both-hands_active_025.bvh") == "validation"
    assert split_by_take_number("no_number.bvh") == "train"


def test_split_lafan1():
    names = [f"walk{i}_subject{s}.bvh" for s in range(1, 6) for i in range(1, 5)]
    split = split_lafan1(names)
    assert all(split[n] == "test" for n in names if "subject5" in n)
    assert {split[n] for n in names if "subject5" not in n} == {"train", "validation"}
    assert sum(v == "validation" for v in split.values()) == 2  # every tenth of 16


@pytest.fixture(scope="module")
def bandai_archive(tmp_path_factory, samples):
    """A small tar.xz laid out like the dataset: three samples renamed into every split."""
    path = tmp_path_factory.mktemp("bn2") / "data.tar.xz"
    names = {samples[0]: "dataset-2_a_normal_001.bvh", samples[3]: "dataset-2_b_normal_005.bvh",
             samples[8]: "dataset-2_c_normal_010.bvh", samples[4]: "dataset-2_d_active_012.bvh"}
    with tarfile.open(path, "w:xz") as tar:
        for src, name in names.items():
            tar.add(src, arcname=f"data/{name}")
            label = json.dumps({"content": name}).encode()
            info = tarfile.TarInfo(f"data/{name[:-4]}.json")
            info.size = len(label)
            tar.addfile(info, io.BytesIO(label))
    return path, names


def test_prepare_bandai_archive(tmp_path, bandai_archive):
    archive, names = bandai_archive
    out = tmp_path / "cache"
    assert main(["prepare", "bandai-namco-2", "--source", str(archive), "--out", str(out), "--quiet",
                 "--workers", "2"]) == 0
    index = json.loads((out / "index.json").read_text())
    assert index["format"] == "betweener.cache/1"
    assert index["skeleton"]["joints"][0] == "Hips" and len(index["skeleton"]["joints"]) == 21
    assert index["splits"]["train"]["takes"] == 2
    assert index["splits"]["validation"]["takes"] == 1
    assert index["splits"]["test"]["takes"] == 1
    assert [index["skeleton"]["joints"][f] for f in index["skeleton"]["feet"]] == ["Foot_L", "Foot_R"]
    train = MotionCache(out, "train")
    z = np.load(out / "train.npz")
    assert z["local_rotations"].dtype == np.float32 and z["local_rotations"].shape[1:] == (21, 4)
    assert z["contacts"].dtype == np.uint8 and set(np.unique(z["contacts"])) <= {0, 1}
    assert int(z["take_lengths"].sum()) == len(z["root_positions"]) == train.num_frames
    assert sorted(str(n) for n in z["take_names"]) == ["dataset-2_a_normal_001.bvh", "dataset-2_d_active_012.bvh"]
    np.testing.assert_allclose(z["take_offsets"][0, 1], [0.157357, 0.00000005, -0.00000001], atol=1e-7)


def test_prepare_lafan1_layout(tmp_path):
    src = tmp_path / "lafan1"
    src.mkdir()
    for s in range(1, 6):
        for i in range(1, 3):
            (src / f"walk{i}_subject{s}.bvh").write_text(lafan1_like_bvh(60 + 10 * i, seed=10 * s + i))
    out = tmp_path / "cache"
    assert main(["prepare", "lafan1", "--source", str(src), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    index = json.loads((out / "index.json").read_text())
    test_takes = [t["name"] for t in index["takes"] if t["split"] == "test"]
    assert sorted(test_takes) == ["walk1_subject5.bvh", "walk2_subject5.bvh"]
    assert index["splits"]["validation"]["takes"] == 1
    assert index["skeleton"]["joints"][index["skeleton"]["feet"][0]] == "LeftFoot"
    assert index["fps"] == pytest.approx(30.0, rel=1e-4)


def test_prepare_bvh_folder_and_mixed_skeletons(tmp_path, samples):
    src = tmp_path / "takes"
    src.mkdir()
    (src / "mine_001.bvh").write_text(samples[0].read_text())
    (src / "mine_010.bvh").write_text(samples[1].read_text())
    out = tmp_path / "cache"
    assert main(["prepare", "bvh", "--source", str(src), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    assert json.loads((out / "index.json").read_text())["splits"]["test"]["takes"] == 1
    (src / "other_002.bvh").write_text(lafan1_like_bvh(40))
    assert main(["prepare", "bvh", "--source", str(src), "--out", str(tmp_path / "c2"), "--quiet",
                 "--workers", "1"]) == 1


def test_prepare_reports_a_malformed_take(tmp_path, samples, capsys):
    src = tmp_path / "takes"
    src.mkdir()
    (src / "good_001.bvh").write_text(samples[0].read_text())
    text = samples[1].read_text().splitlines()
    text[-1] = text[-1].replace("0", "x", 1)
    (src / "bad_002.bvh").write_text("\n".join(text) + "\n")
    assert main(["prepare", "bvh", "--source", str(src), "--out", str(tmp_path / "c"), "--quiet",
                 "--workers", "1"]) == 1
    err = capsys.readouterr().err
    assert "bad_002.bvh" in err and f":{len(text)}:" in err


def test_prepare_missing_source(tmp_path, capsys):
    assert main(["prepare", "bvh", "--source", str(tmp_path / "nope"), "--out", str(tmp_path / "c")]) == 2
    assert "does not exist" in capsys.readouterr().err
