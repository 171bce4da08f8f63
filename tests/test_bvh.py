"""Tests for betweener.bvh: raw BVH parsing and writing."""

from __future__ import annotations

import os
import pickle
import re
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from betweener.formats import bvh as bvh_mod
from betweener.formats.bvh import CHANNEL_NAMES, Bvh, BvhError, format_bvh, parse_bvh, read_bvh, unit_scale, write_bvh

SAMPLES = Path("/work/shared/data/samples")
SAMPLE_FILES = sorted(SAMPLES.glob("*.bvh")) if SAMPLES.is_dir() else []
needs_samples = pytest.mark.skipif(
    not SAMPLE_FILES, reason=f"sample BVH folder {SAMPLES} is missing or empty"
)
SIX = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")


def motion_block(text: str) -> list[str]:
    """The raw frame-line tokens of a BVH text (everything after 'Frame Time:')."""
    i = text.index("Frame Time")
    return text[text.index("\n", i) + 1 :].split()


def position_mask(b: Bvh) -> np.ndarray:
    return np.array([c.endswith("position") for ch in b.channels for c in ch], dtype=bool)


def in_file_units(b: Bvh, unit="cm") -> np.ndarray:
    m = b.motion.copy()
    m[:, position_mask(b)] /= unit_scale(unit)
    return m


def assert_same_bvh(a: Bvh, b: Bvh, unit="cm", motion_tol=0.5e-6, offset_tol=1e-9) -> None:
    assert a.names == b.names
    np.testing.assert_array_equal(a.parents, b.parents)
    assert a.parents.dtype == b.parents.dtype == np.int64
    assert a.channels == b.channels
    assert sorted(a.end_sites) == sorted(b.end_sites)
    for j in a.end_sites:
        np.testing.assert_allclose(a.end_sites[j], b.end_sites[j], rtol=0, atol=offset_tol)
    np.testing.assert_allclose(a.offsets, b.offsets, rtol=0, atol=offset_tol)
    assert a.frame_time == b.frame_time
    assert a.motion.shape == b.motion.shape
    if a.motion.size:
        diff = np.abs(in_file_units(a, unit) - in_file_units(b, unit)).max()
        assert diff <= motion_tol + 1e-9, diff


# --------------------------------------------------------------------- samples


@needs_samples
@pytest.mark.parametrize("path", SAMPLE_FILES, ids=lambda p: p.name)
def test_sample_files_parse(path: Path):
    text = path.read_text()
    b = read_bvh(path)
    assert b.num_joints == 22 and len(b.names) == 22
    assert b.names[0] == "joint_Root"
    assert b.parents[0] == -1
    assert all(0 <= b.parents[i] < i for i in range(1, 22))
    assert b.num_channels == 132
    assert all(ch == SIX for ch in b.channels)
    assert b.frame_time == pytest.approx(1 / 30, abs=1e-6)
    assert b.fps == pytest.approx(30, abs=1e-3)
    declared = int(re.search(r"Frames:\s*(\d+)", text).group(1))
    assert b.num_frames == declared == b.motion.shape[0]
    assert b.motion.shape == (declared, 132) and b.motion.dtype == np.float64
    assert b.rotation_order("Hips") == "ZXY"
    # offsets in meters: the file's OFFSET line for Hips times 0.01
    hips = re.search(r"JOINT Hips\s*\{\s*OFFSET\s+(\S+)\s+(\S+)\s+(\S+)", text)
    expected = [float(v) * 0.01 for v in hips.groups()]
    np.testing.assert_allclose(b.offsets[b.joint_index("Hips")], expected, rtol=0, atol=1e-12)
    # raw values: unit "m" leaves everything exactly as written in the file
    raw = read_bvh(path, unit="m")
    np.testing.assert_array_equal(raw.motion.ravel(), np.array(motion_block(text), dtype=float))
    pos = position_mask(b)
    np.testing.assert_allclose(b.motion[:, pos], raw.motion[:, pos] * 0.01, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(b.motion[:, ~pos], raw.motion[:, ~pos])


@needs_samples
def test_sample_hips_offset_in_meters():
    offsets = {}
    for path in SAMPLE_FILES:
        b = read_bvh(path)
        offsets[path.name] = tuple(b.offsets[b.names.index("Hips")])
    target = (-0.00726466, 0.933139, -0.0200062)
    matching = [n for n, o in offsets.items() if np.allclose(o, target, rtol=0, atol=1e-12)]
    assert matching, offsets
    walk = SAMPLES / "dataset-2_walk_normal_001.bvh"
    if walk.exists():
        assert walk.name in matching


@needs_samples
@pytest.mark.parametrize("path", SAMPLE_FILES, ids=lambda p: p.name)
def test_sample_round_trip_and_idempotent(path: Path):
    b = read_bvh(path)
    text1 = format_bvh(b, unit="cm", precision=6)
    b2 = parse_bvh(text1)
    assert_same_bvh(b, b2, unit="cm", motion_tol=0.5e-6, offset_tol=1e-9)
    text2 = format_bvh(b2, unit="cm", precision=6)
    assert text1 == text2
    # the samples are written with 6 decimals, so the printed numbers are identical
    assert motion_block(text1) == [f"{float(t):.6f}" for t in motion_block(path.read_text())]
    assert "Frame Time: 0.0333333\n" in text1
    assert "\t\tOFFSET " in text1 and "End Site" in text1


# ------------------------------------------------------------- small hand-made

SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 1.0 2.0 3.0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tJOINT Slider
\t\t{
\t\t\tOFFSET 0 5 0
\t\t\tCHANNELS 6 Yrotation Xrotation Zrotation Xposition Zposition Yposition
\t\t\tJOINT Head
\t\t\t{
\t\t\t\tOFFSET 0 4 0
\t\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\t\tEnd Site
\t\t\t\t{
\t\t\t\t\tOFFSET 0 3 0
\t\t\t\t}
\t\t\t}
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET 5 -20 0
\t\tEnd site
\t\t{
\t\t\tOFFSET 0 -40 1
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 10 20 30 1 2 3 4 5 6 7 8 9 11 12 13
-1 -2 -3 -10 -20 -30 -1 -2 -3 -4 -5 -6 -7 -8 -9 -11 -12 -13
"""
# line numbers in SMALL
SMALL_MOTION_LINE = 34
SMALL_FRAMES_LINE = 35
SMALL_FIRST_FRAME = 37


def test_small_structure():
    b = parse_bvh(SMALL)
    assert b.names == ["Hips", "Spine", "Slider", "Head", "Leg"]
    assert b.parents.tolist() == [-1, 0, 1, 2, 0]
    assert b.channels == [
        SIX,
        ("Xrotation", "Yrotation", "Zrotation"),
        ("Yrotation", "Xrotation", "Zrotation", "Xposition", "Zposition", "Yposition"),
        ("Zrotation", "Xrotation", "Yrotation"),
        (),
    ]
    assert b.num_channels == 18 and b.num_frames == 2 and b.num_joints == 5
    assert b.frame_time == 0.0333333
    np.testing.assert_allclose(b.offsets, np.array([[1, 2, 3], [0, 10, 0], [0, 5, 0], [0, 4, 0], [5, -20, 0]]) * 0.01)
    assert sorted(b.end_sites) == [3, 4]
    np.testing.assert_allclose(b.end_sites[3], [0, 0.03, 0])
    np.testing.assert_allclose(b.end_sites[4], [0, -0.4, 0.01])
    # rotation orders
    assert b.rotation_order(0) == "ZXY"
    assert b.rotation_order("Spine") == "XYZ"
    assert b.rotation_order("Slider") == "YXZ"
    assert b.rotation_order("Head") == "ZXY"
    with pytest.raises(ValueError, match="Leg"):
        b.rotation_order("Leg")
    with pytest.raises(ValueError):
        b.rotations_deg("Leg")
    # channel layout
    assert b.channel_slices == [slice(0, 6), slice(6, 9), slice(9, 15), slice(15, 18), slice(18, 18)]
    assert b.channel_index("Spine", "Yrotation") == 7
    assert b.channel_index(2, "Xposition") == 12
    with pytest.raises(KeyError):
        b.channel_index("Spine", "Xposition")
    with pytest.raises(KeyError):
        b.joint_index("Nope")
    # values: rotations in degrees, positions in meters
    np.testing.assert_allclose(b.rotations_deg("Hips"), [[10, 20, 30], [-10, -20, -30]])
    np.testing.assert_allclose(b.rotations_deg("Slider"), [[4, 5, 6], [-4, -5, -6]])
    np.testing.assert_allclose(b.positions("Hips"), [[0.01, 0.02, 0.03], [-0.01, -0.02, -0.03]])
    # Slider channels: Xposition=7, Zposition=8, Yposition=9 (cm) -> XYZ order in meters
    np.testing.assert_allclose(b.positions("Slider"), [[0.07, 0.09, 0.08], [-0.07, -0.09, -0.08]])
    assert b.positions("Spine") is None and b.positions("Leg") is None
    np.testing.assert_allclose(b.rotations_deg("Head"), [[11, 12, 13], [-11, -12, -13]])


def test_partial_position_channels_use_offset():
    text = SMALL.replace(
        "CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS 3 Xrotation Yposition Zrotation"
    )
    b = parse_bvh(text)
    assert b.rotation_order("Spine") == "XZ"
    p = b.positions("Spine")
    np.testing.assert_allclose(p, [[0.0, 0.02, 0.0], [0.0, -0.02, 0.0]])


def test_whitespace_variants_are_equivalent():
    ref = parse_bvh(SMALL)
    spaces = SMALL.replace("\t", "    ")
    mixed = "\n\n" + SMALL.replace("\t", " \t ").replace("\n", "  \n\n") + "\n\n \n"
    crlf = SMALL.replace("\n", "\r\n")
    frames_ws = SMALL.replace("Frames: 2", "Frames:\t \t2").replace(
        "Frame Time: 0.0333333", "Frame   Time :0.0333333  "
    )
    packed = SMALL.replace("Frames: 2", "Frames:2").replace("Frame Time: 0.0333333", "Frame Time:0.0333333")
    motion_tabs = SMALL.replace("1 2 3 10", "1\t2\t  3 10")
    for text in (spaces, mixed, crlf, crlf.replace("\r\n", "\r"), frames_ws, packed, motion_tabs, "\ufeff" + SMALL):
        assert_same_bvh(ref, parse_bvh(text), motion_tol=0, offset_tol=0)


def test_brace_on_header_line_and_names_with_spaces():
    text = SMALL.replace("JOINT Spine\n\t{", "JOINT Upper Spine {").replace("End Site\n\t\t\t\t{", "End Site {")
    b = parse_bvh(text)
    assert b.names[1] == "Upper Spine"
    assert sorted(b.end_sites) == [3, 4]
    b2 = parse_bvh(format_bvh(b))
    assert b2.names == b.names
    b3 = parse_bvh(SMALL.replace("End Site", "EndSite").replace("End site", "END SITE"))
    assert sorted(b3.end_sites) == [3, 4]


def test_scientific_notation():
    text = (
        SMALL.replace("OFFSET 1.0 2.0 3.0", "OFFSET 1.0e+00 2E0 3.0e-0")
        .replace("OFFSET 0 10 0", "OFFSET 0 1e1 -0.0E+5")
        .replace("1 2 3 10 20 30 1", "1.2e-05 -3E+2 +3 1e1 2.0E1 .3e2 1")
    )
    b = parse_bvh(text, unit="m")
    np.testing.assert_allclose(b.offsets[0], [1, 2, 3])
    np.testing.assert_allclose(b.offsets[1], [0, 10, 0])
    np.testing.assert_allclose(b.motion[0, :7], [1.2e-05, -300, 3, 10, 20, 30, 1])
    # the same values through the strict line scan
    lines = text[text.index("0.0333333") + 10 :].split("\n")
    slow = bvh_mod._scan_motion(lines, 1, 99, 2, 18, "<t>", 1)
    np.testing.assert_array_equal(slow, b.motion)


@pytest.mark.parametrize(
    "unit, scale", [("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("in", 0.0254), (0.5, 0.5), (2, 2.0)]
)
def test_units(unit, scale):
    b = parse_bvh(SMALL, unit=unit)
    raw = parse_bvh(SMALL, unit="m")
    np.testing.assert_allclose(b.offsets, raw.offsets * scale, rtol=1e-15)
    np.testing.assert_allclose(b.end_sites[4], raw.end_sites[4] * scale, rtol=1e-15)
    pos = position_mask(b)
    np.testing.assert_allclose(b.motion[:, pos], raw.motion[:, pos] * scale, rtol=1e-15)
    np.testing.assert_array_equal(b.motion[:, ~pos], raw.motion[:, ~pos])  # degrees untouched
    # writing in the same unit gives back the file's numbers
    b2 = parse_bvh(format_bvh(b, unit=unit), unit=unit)
    assert_same_bvh(b, b2, unit=unit)
    again = parse_bvh(format_bvh(b, unit=unit), unit="m")
    np.testing.assert_allclose(again.offsets, raw.offsets, atol=1e-12)
    np.testing.assert_allclose(again.motion, raw.motion, atol=1e-6)


def test_unit_conversion_between_files():
    b = parse_bvh(SMALL, unit="cm")
    mm_text = format_bvh(b, unit="mm")
    assert "OFFSET 10 20 30" in mm_text
    assert_same_bvh(b, parse_bvh(mm_text, unit="mm"), unit="mm")


@pytest.mark.parametrize("bad", ["km", "CM", "", 0, -1.0, float("nan"), float("inf"), None, True])
def test_bad_units(bad):
    with pytest.raises(ValueError) as info:
        parse_bvh(SMALL, unit=bad)
    if isinstance(bad, str):
        for u in ("'m'", "'cm'", "'mm'", "'in'"):
            assert u in str(info.value)
    with pytest.raises(ValueError):
        format_bvh(parse_bvh(SMALL), unit=bad)


def test_zero_frames_and_single_frame():
    head, _ = SMALL.split("MOTION")
    b = parse_bvh(head + "MOTION\nFrames: 0\nFrame Time: 0.01\n")
    assert b.motion.shape == (0, 18) and b.num_frames == 0
    b = parse_bvh(head + "MOTION\nFrame Time: 0.01\nFrames: 0")  # either order, no final newline
    assert b.motion.shape == (0, 18) and b.frame_time == 0.01
    assert_same_bvh(b, parse_bvh(format_bvh(b)))
    b = parse_bvh(head + "MOTION\nFrames: 1\nFrame Time: 0.01\n" + " ".join(["1.5"] * 18))
    assert b.motion.shape == (1, 18)
    b = parse_bvh(head + "MOTION\nFrames: 1\nFrame Time: 0.01\n\n\n" + " ".join(["1.5"] * 18) + "\n\n\n")
    assert b.motion.shape == (1, 18)


def test_single_channel_root():
    text = "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 1 Yrotation\n}\nMOTION\nFrames: 3\nFrame Time: 0.5\n1\n2\n3\n"
    b = parse_bvh(text)
    assert b.motion.shape == (3, 1) and b.motion[:, 0].tolist() == [1, 2, 3]
    assert b.rotation_order(0) == "Y" and b.fps == 2.0
    assert b.end_sites == {}
    assert_same_bvh(b, parse_bvh(format_bvh(b)))


def test_large_synthetic_file():
    rng = np.random.default_rng(1)
    T, J = 5000, 22
    values = np.round(rng.uniform(-200, 200, size=(T, J * 6)), 6)
    values[::7, ::5] = -0.0
    lines = ["HIERARCHY"]
    for j in range(J):
        ind = "\t" * j
        lines += [f"{ind}{'ROOT' if j == 0 else 'JOINT'} j{j}", f"{ind}{{", f"{ind}\tOFFSET {j} 1.5 -2.25"]
        lines.append(f"{ind}\tCHANNELS 6 " + " ".join(SIX))
    lines += [f"{chr(9) * J}End Site", f"{chr(9) * J}{{", f"{chr(9) * J}\tOFFSET 0 1 0", f"{chr(9) * J}}}"]
    lines += [f"{chr(9) * j}}}" for j in reversed(range(J))]
    lines += ["MOTION", f"Frames: {T}", "Frame Time: 0.0333333"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    text = "\n".join(lines) + "\n"
    b = parse_bvh(text, unit="m")
    assert b.motion.shape == (T, 132) and b.num_joints == J
    assert b.parents.tolist() == [-1] + list(range(J - 1))
    np.testing.assert_array_equal(b.motion, values)
    # bit-identical to Python's float() on each token
    expected = np.array([float(t) for t in motion_block(text)]).reshape(T, 132)
    assert np.array_equal(b.motion, expected)
    assert np.array_equal(np.signbit(b.motion), np.signbit(expected))
    cm = parse_bvh(text)  # unit cm
    np.testing.assert_allclose(cm.motion[:, 0:3], values[:, 0:3] * 0.01, rtol=1e-15)


# ---------------------------------------------------------------------- errors


def error_of(text: str, source: str = "<string>") -> BvhError:
    with pytest.raises(BvhError) as info:
        parse_bvh(text, source=source)
    return info.value


def frame(n: int, value: str = "1") -> str:
    return " ".join([value] * n)


def replace_line(text: str, lineno: int, new: str) -> str:
    lines = text.split("\n")
    lines[lineno - 1] = new
    return "\n".join(lines)


HEAD = SMALL.split("MOTION")[0]  # lines 1-33, ending with "}\n"


def with_motion(frames_decl: str, rows: list[str], frame_time: str = "0.0333333") -> str:
    return HEAD + f"MOTION\nFrames: {frames_decl}\nFrame Time: {frame_time}\n" + "\n".join(rows) + "\n"


ERROR_CASES = {
    "empty": ("", 1, "empty file"),
    "blank only": ("  \n\t\n\n", 1, "empty file"),
    "no hierarchy": (SMALL.replace("HIERARCHY\n", "", 1), 1, "HIERARCHY"),
    "garbage first": ("hello\n" + SMALL, 1, "HIERARCHY"),
    "no motion": (HEAD, 33, "missing MOTION"),
    "no root": ("HIERARCHY\nMOTION\nFrames: 0\nFrame Time: 0.1\n", 2, "ROOT"),
    "missing brace at eof": (HEAD.rsplit("}", 1)[0], 32, "missing '}' for ROOT 'Hips'"),
    "missing brace before motion": (
        replace_line(SMALL, 33, ""),
        SMALL_MOTION_LINE,
        "missing '}' for ROOT 'Hips' opened at line 2",
    ),
    "extra brace": (replace_line(SMALL, 33, "}\n}"), 34, "unmatched '}'"),
    "extra brace inside": (replace_line(SMALL, 24, "\t\t}\n\t\t}\n\t}"), 26, "unbalanced braces: unmatched"),
    "brace without header": (replace_line(SMALL, 5, "\t{"), 5, "unexpected '{'"),
    "no brace after joint": (replace_line(SMALL, 7, "\tOFFSET 0 0 0"), 7, "expected '{'"),
    "second root": (HEAD + "ROOT Other\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\n", 34, "second ROOT"),
    "duplicate name": (SMALL.replace("JOINT Leg", "JOINT Spine"), 25, "duplicate joint name 'Spine' (first defined at line 6)"),
    "offset two numbers": (replace_line(SMALL, 8, "\t\tOFFSET 0 10"), 8, "OFFSET needs 3 numbers, got 2"),
    "offset four numbers": (replace_line(SMALL, 8, "\t\tOFFSET 0 10 0 0"), 8, "OFFSET needs 3 numbers, got 4"),
    "offset non-numeric": (replace_line(SMALL, 8, "\t\tOFFSET 0 ten 0"), 8, "non-numeric OFFSET value 'ten'"),
    "offset nan": (replace_line(SMALL, 8, "\t\tOFFSET 0 nan 0"), 8, "non-finite OFFSET value 'nan'"),
    "offset inf": (replace_line(SMALL, 8, "\t\tOFFSET 0 10 -inf"), 8, "non-finite OFFSET value '-inf'"),
    "offset overflow": (replace_line(SMALL, 8, "\t\tOFFSET 1e999 10 0"), 8, "non-finite OFFSET value '1e999'"),
    "end site offset nan": (replace_line(SMALL, 20, "\t\t\t\t\tOFFSET 0 NaN 0"), 20, "non-finite OFFSET value 'NaN'"),
    "no offset": (replace_line(SMALL, 8, ""), 6, "has no OFFSET"),
    "second offset": (replace_line(SMALL, 9, "\t\tOFFSET 0 0 0"), 9, "second OFFSET"),
    "channels count mismatch": (
        replace_line(SMALL, 9, "\t\tCHANNELS 3 Xrotation Yrotation"), 9, "declares 3 channels but lists 2"
    ),
    "channels count not int": (replace_line(SMALL, 9, "\t\tCHANNELS x Xrotation"), 9, "non-negative integer"),
    "unknown channel": (
        replace_line(SMALL, 9, "\t\tCHANNELS 3 Xrotation Wrotation Zrotation"), 9, "unknown channel name 'Wrotation'"
    ),
    "repeated channel": (
        replace_line(SMALL, 9, "\t\tCHANNELS 3 Xrotation Xrotation Zrotation"), 9, "listed twice"
    ),
    "channels in end site": (
        replace_line(SMALL, 20, "\t\t\t\t\tOFFSET 0 3 0\n\t\t\t\t\tCHANNELS 0"), 21, "CHANNELS inside an End Site"
    ),
    "root without channels": (replace_line(SMALL, 5, ""), 2, "no CHANNELS"),
    "unknown keyword": (replace_line(SMALL, 9, "\t\tCHANNEL 3 Xrotation Yrotation Zrotation"), 9, "unexpected 'CHANNEL'"),
    "missing frames": (HEAD + "MOTION\nFrame Time: 0.1\n", 35, "missing 'Frames:'"),
    "missing frame time": (HEAD + "MOTION\nFrames: 0\n", 35, "missing 'Frame Time:'"),
    "garbage instead of frames": (HEAD + "MOTION\n1 2 3\n", 35, "expected 'Frames:'"),
    "frames negative": (with_motion("-1", []), SMALL_FRAMES_LINE, "non-negative integer, got '-1'"),
    "frames float": (with_motion("2.5", []), SMALL_FRAMES_LINE, "non-negative integer, got '2.5'"),
    "frames text": (with_motion("many", []), SMALL_FRAMES_LINE, "non-negative integer, got 'many'"),
    "frames empty": (with_motion("", []), SMALL_FRAMES_LINE, "non-negative integer"),
    "frame time zero": (with_motion("0", [], "0"), 36, "Frame Time must be positive"),
    "frame time negative": (with_motion("0", [], "-0.1"), 36, "Frame Time must be positive"),
    "frame time text": (with_motion("0", [], "fast"), 36, "non-numeric Frame Time 'fast'"),
    "frame time inf": (with_motion("0", [], "inf"), 36, "non-finite"),
    "frame time nan": (with_motion("0", [], "nan"), 36, "non-finite Frame Time 'nan'"),
    # 1e-320 s is positive and finite, but 1 / 1e-320 is inf: refused by the fps bound
    "frame time denormal": (with_motion("0", [], "1e-320"), 36, "Frame Time '1e-320' is too small"),
    "frame time over max fps": (with_motion("0", [], "0.00005"), 36, "over 10000 frames per second"),
    "frames too many digits": (with_motion("9" * 5000, []), SMALL_FRAMES_LINE, "Frames is too large (5000 digits)"),
    "channels count too many digits": (
        replace_line(SMALL, 9, "\t\tCHANNELS " + "3" * 5000 + " Xrotation"), 9, "CHANNELS count is too large"
    ),
    "truncated motion": (
        with_motion("3", [frame(18), frame(18)]),
        SMALL_FIRST_FRAME + 1,
        "expected 3 frames, found 2",
    ),
    "truncated to nothing": (with_motion("3", []), SMALL_FIRST_FRAME, "expected 3 frames, found 0"),
    "truncated with blank tail": (
        with_motion("3", [frame(18), "", frame(18), "", ""]),
        SMALL_FIRST_FRAME + 4,
        "found 2",
    ),
    "extra frames": (
        with_motion("2", [frame(18), frame(18), frame(18), frame(18)]),
        SMALL_FIRST_FRAME + 2,
        "frame count mismatch: 'Frames: 2' (line 35) but the file has 4 frame lines",
    ),
    "frames zero but data": (with_motion("0", [frame(18)]), SMALL_FIRST_FRAME, "frame count mismatch"),
    "short frame line": (
        with_motion("3", [frame(18), frame(17), frame(18)]),
        SMALL_FIRST_FRAME + 1,
        "frame 2: expected 18 values, got 17",
    ),
    "long frame line": (
        with_motion("3", [frame(18), frame(18), frame(19)]),
        SMALL_FIRST_FRAME + 2,
        "frame 3: expected 18 values, got 19",
    ),
    "cut last line": (
        with_motion("2", [frame(18), "1 1 1 1 1 1 1 1 1 1 1 1 1 1 1 1."]),
        SMALL_FIRST_FRAME + 1,
        "expected 18 values, got 16",
    ),
    "misaligned lines": (
        with_motion("2", [frame(17), frame(19)]),
        SMALL_FIRST_FRAME,
        "expected 18 values, got 17",
    ),
    "non-numeric value": (
        with_motion("2", [frame(18), "1 2 3 abc" + " 1" * 14]),
        SMALL_FIRST_FRAME + 1,
        "non-numeric value 'abc'",
    ),
    "comma decimal": (with_motion("1", ["1,5" + " 1" * 17]), SMALL_FIRST_FRAME, "'1,5'"),
    "underscore": (with_motion("1", ["1_0" + " 1" * 17]), SMALL_FIRST_FRAME, "non-numeric value '1_0'"),
    "nan value": (with_motion("2", [frame(18), "nan" + " 1" * 17]), SMALL_FIRST_FRAME + 1, "non-finite value 'nan'"),
    "inf value": (with_motion("1", [frame(17) + " -inf"]), SMALL_FIRST_FRAME, "non-finite value '-inf'"),
    "infinity value": (
        with_motion("2", [frame(18), "1 Infinity" + " 1" * 16]),
        SMALL_FIRST_FRAME + 1,
        "non-finite value 'Infinity'",
    ),
    "overflow value": (with_motion("1", [frame(17) + " 1e999"]), SMALL_FIRST_FRAME, "non-finite"),
}


@pytest.mark.parametrize("name", list(ERROR_CASES))
def test_malformed(name):
    text, line, fragment = ERROR_CASES[name]
    err = error_of(text, source="bad.bvh")
    msg = str(err)
    assert isinstance(err, ValueError)
    assert msg.startswith(f"bad.bvh:{line}: "), msg
    assert err.line == line and err.source == "bad.bvh"
    assert fragment in msg, msg
    # CRLF line endings give the same line numbers
    err2 = error_of(text.replace("\n", "\r\n"), source="bad.bvh")
    assert str(err2) == msg


def test_error_default_source_and_pickle():
    err = error_of(with_motion("1", ["x" + " 1" * 17]))
    assert str(err).startswith(f"<string>:{SMALL_FIRST_FRAME}: ")
    again = pickle.loads(pickle.dumps(err))
    assert isinstance(again, BvhError) and str(again) == str(err) and again.line == err.line


def test_read_bvh_error_names_path(tmp_path):
    path = tmp_path / "broken.bvh"
    path.write_text(with_motion("2", [frame(18), frame(18, "oops")]))
    with pytest.raises(BvhError) as info:
        read_bvh(path)
    assert str(info.value).startswith(f"{path}:{SMALL_FIRST_FRAME + 1}: ")
    assert "'oops'" in str(info.value)
    bad_utf8 = tmp_path / "latin.bvh"
    bad_utf8.write_bytes(SMALL.replace("JOINT Leg", "JOINT L\xe9g").encode("latin-1"))
    with pytest.raises(BvhError, match=re.escape(f"{bad_utf8}:25: ")):
        read_bvh(bad_utf8)


def test_unit_conversion_overflow_names_the_line():
    # finite in the file, infinite in meters: refused like a non-finite value
    text = SMALL.replace("OFFSET 0 10 0", "OFFSET 0 1e300 0")
    with pytest.raises(BvhError, match=r"^<string>:8: OFFSET 0 1e300 0 overflows when converted to meters$"):
        parse_bvh(text, unit=1e10)
    text = SMALL.replace("-1 -2 -3 -10", "-1 -2e300 -3 -10")
    line = SMALL_FIRST_FRAME + 1
    with pytest.raises(BvhError, match=rf"^<string>:{line}: frame 2: position value '-2e300' overflows"):
        parse_bvh(text, unit=1e10)
    # rotations are not converted, so a large angle stays what the file says
    text = SMALL.replace("1 2 3 10 20 30", "1 2 3 1e300 20 30")
    assert parse_bvh(text, unit=1e10).motion[0, 3] == 1e300


def test_frame_time_bounds():
    b = parse_bvh(with_motion("0", [], "0.0001"))  # exactly 10,000 fps is still accepted
    assert b.fps == pytest.approx(10_000)
    b.frame_time = 1e-5  # the writer refuses what the reader would
    with pytest.raises(ValueError, match="fps"):
        format_bvh(b)


def test_declared_frames_never_size_an_allocation():
    text = with_motion(str(10**12), [frame(18), frame(18)])
    tracemalloc.start()
    try:
        err = error_of(text)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert err.line == SMALL_FIRST_FRAME + 1
    assert "'Frames: 1000000000000' (line 35) expected 1000000000000 frames, found 2" in str(err)
    assert peak < 10 * 2**20, peak  # 10**12 frames of 18 float64 would be 144 TB


def wide_bvh(joints: int, frames: int = 2) -> str:
    """A root with ``joints - 1`` children, each with 3 rotation channels and an End Site."""
    lines = ["HIERARCHY", "ROOT root", "{", "\tOFFSET 0 0 0", "\tCHANNELS 6 " + " ".join(SIX)]
    for j in range(1, joints):
        lines += [f"\tJOINT j{j}", "\t{", f"\t\tOFFSET {j} 0 0", "\t\tCHANNELS 3 Zrotation Xrotation Yrotation"]
        lines += ["\t\tEnd Site", "\t\t{", "\t\t\tOFFSET 0 1 0", "\t\t}", "\t}"]
    lines += ["}", "MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    row = " ".join(str(k % 360) for k in range(6 + 3 * (joints - 1)))
    return "\n".join(lines + [row] * frames) + "\n"


def test_many_joints_read_in_linear_time():
    joints = 20_000
    text = wide_bvh(joints)
    start = time.perf_counter()
    b = parse_bvh(text, unit="m")
    # every per-joint accessor, as Motion.from_bvh uses them: O(1) each, not a walk over all joints
    for j, name in enumerate(b.names):
        assert b.joint_index(name) == j
        assert b.rotations_deg(j).shape == (2, 3)
        assert b.positions(j) is None or j == 0
    elapsed = time.perf_counter() - start
    assert b.num_joints == joints and b.num_channels == 6 + 3 * (joints - 1)
    assert b.parents.tolist() == [-1] + [0] * (joints - 1)
    assert len(b.end_sites) == joints - 1 and b.offsets[-1].tolist() == [joints - 1, 0, 0]
    last = b.num_channels - 1
    assert b.channel_index(joints - 1, "Yrotation") == last and b.motion[1, last] == last % 360
    # about 2 s on a loaded 2-core machine; quadratic code took minutes
    assert elapsed < 20, elapsed


def chain_bvh_lines(depth: int) -> list[str]:
    """A chain of ``depth`` nested joints (one channel on the root), unindented to stay small."""
    lines = ["HIERARCHY", "ROOT j0 {", "OFFSET 0 0 0", "CHANNELS 1 Zrotation"]
    for j in range(1, depth):
        lines += [f"JOINT j{j} {{", "OFFSET 0 1 0"]
    return lines + ["End Site {", "OFFSET 0 1 0", "}" * (depth + 1), "MOTION", "Frames: 1", "Frame Time: 0.5", "7"]


def test_deep_nesting_is_not_recursive():
    depth = 100_000  # far beyond Python's recursion limit
    b = parse_bvh("\n".join(chain_bvh_lines(depth)), unit="m")
    assert b.num_joints == depth
    np.testing.assert_array_equal(b.parents, np.arange(-1, depth - 1))
    assert list(b.end_sites) == [depth - 1] and b.motion.tolist() == [[7.0]]
    # an unclosed block deep down is still reported, naming the innermost one
    depth = 5_000
    lines = chain_bvh_lines(depth)[: 2 + 2 * depth]
    err = error_of("\n".join(lines))
    assert err.line == len(lines)
    assert f"missing '}}' for JOINT 'j{depth - 1}' opened at line {len(lines) - 1}" in str(err)


def test_channel_layout_follows_a_new_channels_list():
    b = parse_bvh(SMALL)
    assert b.channel_index("Head", "Yrotation") == 17
    b.channels = [SIX, (), b.channels[2], b.channels[3], ()]
    assert b.num_channels == 15 and b.channel_slices[3] == slice(12, 15)
    assert b.channel_index("Head", "Yrotation") == 14
    b.names = ["Hips", "Spine", "Slider", "Neck", "Leg"]
    assert b.joint_index("Neck") == 3
    with pytest.raises(KeyError):
        b.joint_index("Head")
    # the caches stay out of vars(), so a Bvh still copies field by field
    assert sorted(vars(b)) == sorted(["names", "parents", "offsets", "channels", "end_sites", "frame_time", "motion"])
    assert Bvh(**vars(b)).channel_slices == b.channel_slices
    again = pickle.loads(pickle.dumps(b))
    assert again.channel_slices == b.channel_slices and again.joint_index("Neck") == 3


# --------------------------------------------------------------------- writing


def test_format_layout():
    b = parse_bvh(SMALL)
    text = format_bvh(b)
    lines = text.split("\n")
    assert lines[:6] == [
        "HIERARCHY",
        "ROOT Hips",
        "{",
        "\tOFFSET 1 2 3",
        "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "\tJOINT Spine",
    ]
    assert "\t\t\t\tEnd Site" in lines and "\t\t\t\t\tOFFSET 0 3 0" in lines
    assert "\tJOINT Leg" in lines and "\t\tCHANNELS 0" in lines
    i = lines.index("MOTION")
    assert lines[i + 1 : i + 3] == ["Frames: 2", "Frame Time: 0.0333333"]
    assert lines[i + 3].split()[:4] == ["1.000000", "2.000000", "3.000000", "10.000000"]
    assert text.endswith("\n") and lines[-1] == ""
    assert len(lines) == i + 3 + 2 + 1
    assert format_bvh(b, precision=2).split("\n")[i + 3].startswith("1.00 2.00 3.00 10.00 ")
    assert format_bvh(b, precision=0).split("\n")[i + 4].startswith("-1 -2 -3 -10 ")
    assert_same_bvh(b, parse_bvh(text), motion_tol=0)


def test_offsets_written_without_noise():
    text = SMALL.replace("OFFSET 0 10 0", "OFFSET 15.7357 -0.406207 8.98455")
    out = format_bvh(parse_bvh(text))  # 15.7357 * 0.01 / 0.01 != 15.7357 in binary
    assert "OFFSET 15.7357 -0.406207 8.98455\n" in out


def test_frame_time_round_trips_exactly():
    b = parse_bvh(SMALL)
    b.frame_time = 1 / 30
    assert parse_bvh(format_bvh(b)).frame_time == 1 / 30
    b.frame_time = 0.0333333
    assert "Frame Time: 0.0333333\n" in format_bvh(b)


def test_format_rejects_inconsistent_bvh():
    b = parse_bvh(SMALL)
    bad = [
        dict(motion=b.motion[:, :-1]),
        dict(parents=np.array([-1, 0, 3, 2, 0])),
        dict(names=["Hips", "Spine", "Spine", "Head", "Leg"]),
        dict(names=["Hips", "Spine", "", "Head", "Leg"]),
        dict(channels=[SIX, ("Xrot",), (), (), ()]),
        dict(frame_time=0.0),
        dict(motion=np.where(b.motion > 5, np.nan, b.motion)),
    ]
    for change in bad:
        args = dict(vars(b))
        args.update(change)
        with pytest.raises(ValueError):
            format_bvh(Bvh(**args))
    with pytest.raises(ValueError):
        format_bvh(b, precision=-1)


def test_format_reorders_non_depth_first_joints():
    # breadth-first order: root, its two children, then a grandchild of the first child
    b = Bvh(
        names=["root", "a", "b", "a_child"],
        parents=np.array([-1, 0, 0, 1]),
        offsets=np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0]], dtype=float),
        channels=[("Xposition", "Zrotation"), ("Xrotation",), ("Yrotation",), ("Zrotation",)],
        end_sites={2: np.array([0.0, 0.5, 0.0]), 3: np.array([0.0, 0.25, 0.0])},
        frame_time=0.05,
        motion=np.array([[1.0, 2.0, 3.0, 4.0, 5.0]]),
    )
    out = parse_bvh(format_bvh(b, unit="m"), unit="m")
    assert out.names == ["root", "a", "a_child", "b"]
    assert out.parents.tolist() == [-1, 0, 1, 0]
    for name in b.names:
        j, k = b.names.index(name), out.names.index(name)
        assert out.channels[k] == b.channels[j]
        np.testing.assert_array_equal(out.offsets[k], b.offsets[j])
        np.testing.assert_array_equal(out.motion[:, out.channel_slices[k]], b.motion[:, b.channel_slices[j]])
        assert (j in b.end_sites) == (k in out.end_sites)


def test_write_bvh_atomic_round_trip(tmp_path, monkeypatch):
    b = parse_bvh(SMALL)
    path = tmp_path / "out.bvh"
    result = write_bvh(b, path)
    assert Path(result) == path
    assert sorted(os.listdir(tmp_path)) == ["out.bvh"]
    assert path.read_text() == format_bvh(b)
    assert_same_bvh(b, read_bvh(write_bvh(b, path)))  # overwrite works too
    assert sorted(os.listdir(tmp_path)) == ["out.bvh"]
    # unit / precision are passed through
    write_bvh(b, tmp_path / "mm.bvh", unit="mm", precision=3)
    assert_same_bvh(b, read_bvh(tmp_path / "mm.bvh", unit="mm"), unit="mm", motion_tol=0.5e-3)

    # a failure while replacing leaves the old file intact and no temp file behind
    before = path.read_bytes()
    other = parse_bvh(SMALL.replace("Frames: 2", "Frames: 1").rsplit("\n", 2)[0] + "\n")

    def boom(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(bvh_mod.os, "replace", boom)
    with pytest.raises(OSError, match="disk on fire"):
        write_bvh(other, path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["mm.bvh", "out.bvh"]

    # a Bvh that cannot be written leaves nothing behind
    broken = parse_bvh(SMALL)
    broken.motion = broken.motion[:, :3]
    with pytest.raises(ValueError):
        write_bvh(broken, tmp_path / "never.bvh")
    assert not (tmp_path / "never.bvh").exists()
    assert sorted(os.listdir(tmp_path)) == ["mm.bvh", "out.bvh"]


# ------------------------------------------------------------------ hypothesis

NAME_ALPHABET = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-:."
SIX_DECIMALS = st.integers(min_value=-10**9, max_value=10**9).map(lambda i: i / 1e6)


@st.composite
def skeletons(draw):
    unit = draw(st.sampled_from(["cm", "m", "mm", "in", 0.025]))
    scale = unit_scale(unit)
    J = draw(st.integers(1, 7))
    names = draw(
        st.lists(st.text(NAME_ALPHABET, min_size=1, max_size=8), min_size=J, max_size=J, unique=True)
    )
    parents = [-1]
    path = [0]  # ancestors of the last joint: a depth-first (file) order
    for i in range(1, J):
        k = draw(st.integers(0, len(path) - 1))
        parents.append(path[k])
        path = path[: k + 1] + [i]
    channels = []
    for j in range(J):
        order = draw(st.permutations(CHANNEL_NAMES))
        n = draw(st.integers(1 if j == 0 else 0, 6))
        channels.append(tuple(order[:n]))
    offsets = np.array([[draw(SIX_DECIMALS) for _ in range(3)] for _ in range(J)]) * scale
    has_children = set(parents[1:])
    end_sites = {
        j: np.array([draw(SIX_DECIMALS) for _ in range(3)]) * scale
        for j in range(J)
        if j not in has_children and draw(st.booleans())
    }
    T = draw(st.integers(0, 4))
    C = sum(len(c) for c in channels)
    motion = np.array([[draw(SIX_DECIMALS) for _ in range(C)] for _ in range(T)]).reshape(T, C)
    pos = np.array([c.endswith("position") for ch in channels for c in ch], dtype=bool)
    motion[:, pos] *= scale
    frame_time = draw(st.floats(min_value=1e-4, max_value=1.0, allow_nan=False))
    b = Bvh(
        names=names,
        parents=np.array(parents, dtype=np.int64),
        offsets=offsets,
        channels=channels,
        end_sites=end_sites,
        frame_time=frame_time,
        motion=motion,
    )
    return b, unit


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(skeletons())
def test_property_format_parse_round_trip(case):
    b, unit = case
    text = format_bvh(b, unit=unit, precision=6)
    b2 = parse_bvh(text, unit=unit)
    assert_same_bvh(b, b2, unit=unit, motion_tol=0.5e-6, offset_tol=1e-9)
    assert b2.frame_time == b.frame_time
    for j in range(b.num_joints):
        if any(c.endswith("rotation") for c in b.channels[j]):
            assert b2.rotation_order(j) == b.rotation_order(j)
    assert format_bvh(b2, unit=unit, precision=6) == text
    # spaces instead of tabs, CRLF: same result
    b3 = parse_bvh(text.replace("\t", "  ").replace("\n", "\r\n"), unit=unit)
    assert_same_bvh(b2, b3, unit=unit, motion_tol=0, offset_tol=0)
