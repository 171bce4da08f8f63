"""Hostile and broken motion files and requests (issue 21): a one-line error or a valid result, never a traceback."""

import io
import json
import struct
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from betweener.formats.jsontext import MAX_DEPTH, json_depth, parse_json
from betweener.formats.motion import MAX_ARRAY_BYTES, Motion, load_motion
from betweener.rig.inference import request_from_motion
from betweener.rig.request import RequestArrays, RequestError, parse_request


@pytest.fixture(scope="module")
def motion(walk) -> Motion:
    return load_motion(walk)


def _one_line_error(path):
    """The reader's answer: the motion, or the one-line message of its ValueError."""
    try:
        return load_motion(path)
    except ValueError as e:
        message = str(e)
        assert message and "\n" not in message and "Traceback" not in message
        return message


def test_deep_nesting_is_refused_before_parsing(tmp_path):
    deep = "[" * 100_000 + "]" * 100_000
    with pytest.raises(ValueError, match="nested 100000 levels"):
        parse_json(deep)
    path = tmp_path / "deep.json"
    path.write_text(deep)
    assert "nested" in _one_line_error(path)


def test_depth_ignores_brackets_in_strings():
    assert json_depth('{"a": "[[[[{{{{", "b": [1, [2]]}') == 3
    assert json_depth('"\\"[["') == 0
    assert parse_json("[" * MAX_DEPTH + "]" * MAX_DEPTH) is not None


@pytest.mark.parametrize("text", ["[NaN]", "[Infinity]", "[-Infinity]", "[1e400]"])
def test_non_finite_numbers_are_refused(text):
    with pytest.raises(ValueError, match="number"):
        parse_json(text)


@pytest.mark.parametrize("content, expected", [
    ("[]", "expected a betweener.motion/1 object"),
    ('"motion"', "expected a betweener.motion/1 object"),
    ("{}", "format"),
    ('{"format": "betweener.motion/1"}', "joints"),
    ("{", "not JSON"),
    (b"\xff\xfe", "not UTF-8"),
])
def test_json_motion_files_that_are_not_motions(tmp_path, content, expected):
    path = tmp_path / "m.json"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    assert expected in _one_line_error(path)


def test_a_parent_cycle_and_non_finite_values_are_refused(tmp_path, motion):
    d = motion.to_json_dict()
    cyclic = {**d, "parents": [1, 0] + d["parents"][2:]}
    (tmp_path / "cycle.json").write_text(json.dumps(cyclic))
    assert "parents" in _one_line_error(tmp_path / "cycle.json")
    huge = {**d, "root_positions": [[1e300, 0, 0]] + d["root_positions"][1:]}
    (tmp_path / "huge.json").write_text(json.dumps(huge).replace("1e+300", "1e999"))
    assert "number" in _one_line_error(tmp_path / "huge.json")
    zero = json.loads(json.dumps(d))
    zero["rotations"][0][0] = [0, 0, 0, 0]
    (tmp_path / "zero.json").write_text(json.dumps(zero))
    assert "length zero" in _one_line_error(tmp_path / "zero.json")


def test_an_empty_npz_and_a_non_zip_are_refused(tmp_path):
    np.savez(tmp_path / "empty.npz")
    assert "missing" in _one_line_error(tmp_path / "empty.npz")
    (tmp_path / "text.npz").write_text("not a zip")
    assert "not an NPZ" in _one_line_error(tmp_path / "text.npz")


def test_an_npz_that_declares_gigabytes_is_refused_before_allocation(tmp_path):
    """A small file whose header promises more than MAX_ARRAY_BYTES is refused from the header."""
    shape = (MAX_ARRAY_BYTES // 8 // 84 + 1, 21, 4)
    header = repr({"descr": "<f8", "fortran_order": False, "shape": shape}).encode()
    header += b" " * (-(10 + len(header) + 1) % 64) + b"\n"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + b"\0" * 64
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w") as z:
        z.writestr("local_rotations.npy", npy)
    assert (tmp_path / "bomb.npz").stat().st_size < 10_000
    assert "more than" in _one_line_error(tmp_path / "bomb.npz")


def test_an_npz_round_trip_still_reads(tmp_path, motion):
    motion.to_npz(tmp_path / "m.npz")
    back = load_motion(tmp_path / "m.npz")
    np.testing.assert_allclose(back.local_rotations, motion.local_rotations)


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(["format", "fps", "joints", "parents", "root_positions", "rotations", "positions",
                              "contacts", None]),
       value=_json_values, frames=st.integers(1, 3))
def test_fuzzed_json_motions_give_a_motion_or_a_one_line_error(tmp_path, motion, field, value, frames):
    d = json.loads(json.dumps(motion.to_json_dict()))
    d = {k: v[:frames] if isinstance(v, list) and k not in ("joints", "parents") else v for k, v in d.items()}
    if field is not None:
        d[field] = value
    path = tmp_path / "fuzz.json"
    path.write_text(json.dumps(d))
    _one_line_error(path)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(drop=st.sets(st.sampled_from(["local_rotations", "root_positions", "parents", "joints", "offsets", "fps",
                                     "feet", "contacts"]), max_size=3),
       swap=st.sampled_from(["local_rotations", "root_positions", "parents", "joints", "offsets", "fps", "feet"]),
       value=st.sampled_from([np.zeros(0), np.zeros((2, 2)), np.array(["a", "b"]), np.array(np.inf),
                              np.array([[np.nan] * 3] * 21), np.arange(21) - 1, np.array(3.0)]))
def test_fuzzed_npz_motions_give_a_motion_or_a_one_line_error(tmp_path, motion, drop, swap, value):
    buffer = io.BytesIO()
    motion.to_npz(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as z:
        arrays = {k: z[k] for k in z.files if k not in drop}
    arrays[swap] = value
    np.savez(buffer, **arrays)
    path = tmp_path / "fuzz.npz"
    path.write_bytes(buffer.getvalue())
    _one_line_error(path)


# ---- requests -----------------------------------------------------------------


def _request_answer(data, skeleton):
    """parse_request's answer: the arrays, or the message of its RequestError (never another error)."""
    try:
        return parse_request(data, skeleton)
    except RequestError as e:
        assert str(e) and "Traceback" not in str(e)
        return str(e)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=st.lists(st.sampled_from(["frames", "keyframes", "constraints", "options", "fps", "format", 0, 1,
                                      "frame", "joint", "position", "rotation", "contact", "radius",
                                      "rotations", "root_position", "exact", "Hand_L"]), min_size=1, max_size=4),
       value=_json_values)
def test_fuzzed_requests_give_arrays_or_a_request_error(motion, path, value):
    request = request_from_motion(motion, 10, 20, positions=[(5, "Hand_L")], rotations=[(7, "Head")])
    request = json.loads(json.dumps(request))
    node = request
    for key in path[:-1]:  # walk as far as the path exists, then replace what is there
        child = node.get(key) if isinstance(node, dict) else node[key] if isinstance(key, int) and \
            isinstance(node, list) and key < len(node) else None
        if not isinstance(child, (dict, list)):
            break
        node = child
    key = path[-1]
    if isinstance(node, dict):
        node[key if isinstance(key, str) else str(key)] = value
    elif isinstance(key, int) and key < len(node):
        node[key] = value
    answer = _request_answer(request, motion.skeleton)
    assert isinstance(answer, (RequestArrays, str))


def test_inbetween_on_a_deeply_nested_request_is_a_one_line_error(tmp_path, capsys):
    """Issue 21: `betweener inbetween` on a request nested 100,000 deep ended in a RecursionError."""
    from betweener.cli import main

    (tmp_path / "deep.json").write_text('{"frames": ' + "[" * 100_000 + "]" * 100_000 + "}")
    assert main(["inbetween", str(tmp_path / "deep.json"), "-o", str(tmp_path / "m.json"), "--backend", "torch"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "nested" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "m.json").exists()
