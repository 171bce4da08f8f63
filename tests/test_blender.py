"""The Blender add-on (blender/) headless, against a real ``betweener serve`` with the bundled model.

Blender's Python is the ``bpy`` module from PyPI (bpy==4.2.0, built for Python
3.11) in its own virtual environment, ``.venv-blender``, made by
``scripts/install.sh --blender`` (``make test`` runs it through ``--browser``).
tests/blender_scenario.py runs in it: it installs the zip that
``build_addon_zip`` makes as an extension, sets up the rig, drives the
add-on's operators and writes its measurements to a JSON report, asserted on
here. A bpy module has no GPU context in the background, so the viewport's
curves are rendered from the add-on's own draw list (``curves.draw_list``,
what its gpu/blf handlers draw) seen through a camera, with matplotlib, to
$BETWEENER_SCREENSHOTS/blender-curves.png (docs/ holds the committed one).
"""

import json
import math
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from servers import running_server

from betweener.blender import ADDON, build_addon_zip
from betweener.models.registry import DEFAULT_CHECKPOINT

ROOT = Path(__file__).resolve().parents[1]
BLENDER_PY = ROOT / ".venv-blender" / "bin" / "python"
SCENARIO = ROOT / "tests" / "blender_scenario.py"
MAKE_VENV = "scripts/install.sh --blender"


@pytest.fixture
def blender_python() -> Path:
    if not BLENDER_PY.exists():
        pytest.fail(f"the Blender tests need the bpy module in {BLENDER_PY.parent.parent}: run `{MAKE_VENV}`")
    check = subprocess.run([str(BLENDER_PY), "-c", "import bpy; print(bpy.app.version_string)"],
                           capture_output=True, text=True, timeout=120)
    if check.returncode != 0:
        pytest.fail(f"`import bpy` fails in {BLENDER_PY}: run `{MAKE_VENV}`\n{check.stderr[-2000:]}")
    return BLENDER_PY


@pytest.fixture
def server(tmp_path):
    """The server with the bundled model (and the bundled editing model, where there is one)."""
    with running_server(tmp_path) as server:
        yield server


@pytest.fixture
def server_without_editor(tmp_path):
    """The bundled model named explicitly: no editing model is loaded beside it."""
    with running_server(tmp_path, "--checkpoint", str(DEFAULT_CHECKPOINT)) as server:
        yield server


def _run_scenario(blender_python: Path, server, tmp_path: Path, mode: str, stop=None) -> dict:
    """Run tests/blender_scenario.py in ``mode`` against ``server`` (servers.RunningServer: the add-on
    finds its token in the server file of its runtime folder); ``stop()`` is called when it asks for
    the server to be stopped. Returns its report."""
    report = tmp_path / "report.json"
    env = {**os.environ, **server.env, "BETWEENER_URL": server.url,
           "BETWEENER_ZIP": str(build_addon_zip(tmp_path / "betweener.zip")),
           "BETWEENER_REPORT": str(report), "BETWEENER_SCENARIO": mode,
           "BLENDER_USER_RESOURCES": str(tmp_path / "blender-user"),
           "BETWEENER_MIXAMO": str(ROOT / "tests" / "data" / "mixamo_tpose.bvh")}
    run = subprocess.Popen([str(blender_python), str(SCENARIO)], env=env, cwd=tmp_path, text=True,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines = []
    for line in run.stdout:  # up to the point where the scenario wants the server gone
        lines.append(line)
        if line.strip() == "STOP-SERVER":
            stop()
            run.stdin.write("stopped\n")
            run.stdin.flush()
            break
    try:
        rest, _ = run.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        run.kill()
        rest = run.communicate()[0]
    output = "".join(lines) + (rest or "")
    assert report.exists(), output[-6000:]
    r = json.loads(report.read_text())
    print("blender figures:", json.dumps({k: v for k, v in r.items() if k != "render"}))
    assert run.returncode == 0, output[-6000:]
    return r


def test_addon_zip_is_an_extension_without_torch(tmp_path):
    out = subprocess.run([sys.executable, "-m", "betweener", "blender-addon", "-o", str(tmp_path / "b.zip")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    names = zipfile.ZipFile(tmp_path / "b.zip").namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names  # at the top level, for Install from Disk
    assert not any("__pycache__" in n for n in names)
    manifest = (ADDON / "blender_manifest.toml").read_text()
    for field in ('id = "betweener"', 'type = "add-on"', 'blender_version_min = "4.2.0"', "network = "):
        assert field in manifest, field
    for path in ADDON.glob("*.py"):  # HTTP/JSON only inside Blender
        assert not re.search(r"^\s*(import|from)\s+(torch|betweener|numpy)\b", path.read_text(), re.M), path


def test_addon_in_headless_blender(blender_python, server, tmp_path):
    _, proc = server

    def stop():
        proc.terminate()
        proc.wait(timeout=10)

    r = _run_scenario(blender_python, server, tmp_path, "full", stop)
    render = r.pop("render")
    assert r["addon"]["enabled"]
    setup = r["setup"]
    assert setup["bones"] == 21 and setup["fcurves"] == 21 * 4 + 3
    assert setup["missing_keys"] == {}, "every channel has a key on every frame of the shot"
    assert setup["first_last_types"] == ["KEYFRAME", "KEYFRAME"] and setup["breakdowns"] == setup["frames"] - 2
    assert setup["max_fk_error_m"] < 1e-4  # Blender's evaluation of the keys == the server's kinematics

    assert r["full_key"]["server_keyframes"] == [0, 9, 29] and r["full_key"]["type_at_10"] == "KEYFRAME"
    assert r["full_key"]["pose_kept_angle_rad"] < 1e-3

    pos = r["position"]
    assert pos["moved_m"] > 0.3 and pos["distance_m"] < 0.03
    assert [pos["frame"], "Hand_L", "position"] in pos["listed"]

    g = r["graph_edit"]
    assert g["scheduled"] and g["idle"]  # the depsgraph handler noticed the edit
    assert g["type_before"] == "BREAKDOWN" and g["type_after"] == "EXTREME"
    assert [g["frame"] - 1, g["bone"]] in g["server_rotation_constraints"]
    assert g["edit_angle_rad"] > math.radians(5.0)  # a real edit...
    assert g["angle_rad"] < math.radians(1.0) and g["regenerated_frames"]  # ...met, the rest regenerated

    panel = r["panel"]
    assert [6, "Foot_L", "contact"] in panel["with_contact"] and [6, "Foot_L", "contact"] not in panel["without_contact"]
    assert panel["after_delete"] == [[18, "Hand_L", "position"]] and panel["type_after_delete"] == "BREAKDOWN"

    e = r["editing"]
    assert e["poll"] == e["can_edit"] and e["take_frames"] == 30
    if e["can_edit"]:  # the bundled editing model is there: editing mode keeps the action
        assert e["editing"] == "blender" and e["after_stop"] == ""
        assert e["ends_kept_m"] < 1e-3 and e["constraint_distance_m"] < 0.03

    b = r["bind"]
    assert "Hand_L" in b["status_before_mapping"] and b["armature"] != "Betweener"
    assert b["keyed_frames"] == 30 and b["max_fk_error_m"] < 1e-4

    stopped = r["server_stopped"]
    assert stopped["error"] and "betweener serve --port" in stopped["error"]
    assert "betweener serve --port" in stopped["status"]  # also shown in the panel
    assert stopped["unchanged"]

    out = Path(os.environ.get("BETWEENER_SCREENSHOTS", tmp_path)) / "blender-curves.png"
    _render(render, out)
    assert 5_000 < out.stat().st_size < 300_000


def test_editing_mode_degrades_without_an_editing_model(blender_python, server_without_editor, tmp_path):
    e = _run_scenario(blender_python, server_without_editor, tmp_path, "no-editing-model")["editing"]
    assert e["can_edit"] is False and e["poll"] is False
    assert "no editing model" in e["error"]  # the operator refuses with the reason, the rig still works
    assert e["keys"] == 87 * 30


def _render(items: dict, path: Path) -> None:
    """The viewport's curves (the add-on's draw list, projected through the scenario's camera) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = items["size"]
    fig = plt.figure(figsize=(w / 120, h / 120), dpi=120)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_facecolor((0.24, 0.24, 0.24))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.axis("off")
    fig.patch.set_facecolor((0.24, 0.24, 0.24))
    for head, tail in items["bones"]:  # the armature at the current frame, for context
        ax.plot([head[0], tail[0]], [head[1], tail[1]], color=(0.62, 0.62, 0.62), lw=3, solid_capstyle="round")
        ax.scatter([head[0]], [head[1]], s=10, color=(0.8, 0.8, 0.8), zorder=2, edgecolors="none")
    for colour, pts in items["lines"]:
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color=colour[:3], alpha=colour[3], lw=1.5)
    for colour, size, pts in items["points"]:
        if pts:
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=size ** 2 * 0.9, color=colour[:3], zorder=3,
                       edgecolors="none")
    for text, p in items["labels"]:
        ax.annotate(text, p, xytext=(4, 3), textcoords="offset points", fontsize=7, color=(0.9, 0.9, 0.9))
    ax.text(0.015, 0.97, f"Betweener neural motion curves, frame {items['frame']}: blue generated, "
            "orange constrained, white the current frame", transform=ax.transAxes, fontsize=8,
            color=(0.9, 0.9, 0.9), va="top")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def test_addon_binds_any_humanoid_armature_as_a_character(blender_python, server, tmp_path):
    """Issue 19: "Bind as character" on Rigify's human metarig, generated in the headless Blender by
    the Rigify add-on: the server maps the model's joints onto its 159 bones, every bone is keyed,
    Blender's evaluation of the keys puts each bone's head where the server's motion does, and a
    hand constraint is met on the metarig's own hand. Then the rig Rigify generates from a fresh
    metarig, bound as a character: the metarig is the character and the rig's FK controls are keyed
    to follow (only controls keyed); its deform bones sit where the server's motion puts the joints
    (the neck's middle, which Rigify's bendy neck places itself, within 5 mm), a hand constraint is
    met on DEF-hand.L, and a pose set on the controls and keyed with Key pose comes back as set. A
    rig generated from the posed metarig is refused in words. Then the same as the first for a
    Mixamo-named armature that Blender's BVH importer made."""
    r = _run_scenario(blender_python, server, tmp_path, "character")
    c = r["character"]
    assert c["status"] == "" and c["bones"] == c["joints"] == 159
    assert c["fcurves"] == 159 * 4 + 3
    assert c["max_fk_error_m"] < 1e-4
    assert c["moved_m"] > 0.3 and c["distance_m"] < 1e-3
    g = r["generated_rig"]
    assert g["bound"] == g["metarig"] and g["follows"] and g["status"] == g["status_after"] == ""
    assert {"torso", "spine_fk", "thigh_fk.L", "hand_fk.R", "head"} <= set(g["keyed_bones"])
    assert not [b for b in g["keyed_bones"] if b.startswith(("DEF-", "ORG-", "MCH-"))]
    assert g["max_def_error_m"] < 1e-4 and g["after_drag"]["max_def_error_m"] < 1e-4
    assert g["neck_middle_error_m"] < 5e-3 and g["after_drag"]["neck_middle_error_m"] < 5e-3
    assert g["hand_moved_m"] > 0.3 and g["hand_distance_m"] < 1e-3
    assert g["key_unchanged_m"] < 1e-4
    assert g["key_pose_moved_m"] > 0.1 and max(g["key_pose_errors_m"].values()) < 1e-4
    assert "DEF-foot.L (its foot_tweak.L)" in g["refused"] and "generate the rig again" in g["refused"]
    m = r["mixamo"]
    assert m["status"] == "" and m["bones"] == 65 and m["distance_m"] < 1e-3
