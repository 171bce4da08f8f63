import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from betweener.rig.session import Rig
from betweener.server.app import MAX_BODY_BYTES, create_app

TOKEN = "test-token"


def make_client(inbetweener, projects, **kwargs) -> TestClient:
    """A client of the app that sends its token; the TestClient's Host ('testserver', also for its
    WebSockets) is allowed as --allow-host would."""
    app = create_app(inbetweener, projects, token=TOKEN, allow_hosts=["testserver"])
    return TestClient(app, headers={"Authorization": f"Bearer {TOKEN}"}, **kwargs)


@pytest.fixture
def client(model, tmp_path):
    with make_client(model, tmp_path / "projects") as c:
        yield c


def _session(client, frames=30) -> tuple[str, dict]:
    r = client.post("/api/sessions", json={"frames": frames})
    assert r.status_code == 201, r.text
    return r.json()["id"], r.json()


def test_stateless_inbetween_matches_the_rig(client, model):
    rig = Rig.new(model, frames=20)
    rig.set_constraint(9, "Hand_L", "position", [0.3, 1.2, 0.5])
    r = client.post("/api/inbetween", json=rig.window_request(0, 19))
    assert r.status_code == 200, r.text
    assert r.json()["format"] == "betweener.motion/1"
    np.testing.assert_allclose(r.json()["rotations"], rig.regenerate().local_rotations)
    info = client.get("/api/info").json()
    assert info["joints"][0] == "Hips" and info["fps"] == 30


def test_a_session_edits_undoes_and_regenerates(client):
    sid, s = _session(client)
    assert s["project"]["frames"] == 30 and not s["can_undo"]
    r = client.put(f"/api/sessions/{sid}/constraints", json={"frame": 12, "joint": "Hand_L", "position": [0.3, 1.1, 0.6]})
    assert r.status_code == 200 and r.json()["can_undo"]
    assert r.json()["project"]["constraints"] == [{"frame": 12, "joint": "Hand_L", "position": [0.3, 1.1, 0.6]}]
    motion = client.get(f"/api/sessions/{sid}/motion").json()
    assert np.asarray(motion["positions"]).shape == (30, 21, 3)
    curves = client.get(f"/api/sessions/{sid}/curves", params={"joints": "Hand_L,Foot_R"}).json()
    assert set(curves) == {"Hand_L", "Foot_R"} and curves["Hand_L"]["constrained"]["position"] == [12]
    key = s["project"]["keyframes"][0]
    r = client.put(f"/api/sessions/{sid}/keyframes/15", json={"root_position": [0, 0.9, 0.5], "rotations": key["rotations"]})
    assert [k["frame"] for k in r.json()["project"]["keyframes"]] == [0, 15, 29]
    r = client.post(f"/api/sessions/{sid}/undo")
    assert [k["frame"] for k in r.json()["project"]["keyframes"]] == [0, 29] and r.json()["can_redo"]
    r = client.put(f"/api/sessions/{sid}/constraints/position/12/Hand_L/radius", json={"radius": 4})
    assert r.json()["project"]["constraints"][0]["radius"] == 4
    for bad in ({"radius": -1}, {"radius": 2.5}, {}):
        assert client.put(f"/api/sessions/{sid}/constraints/position/12/Hand_L/radius", json=bad).status_code == 422
    r = client.put(f"/api/sessions/{sid}/constraints/position/11/Hand_L/radius", json={"radius": 4})
    assert r.status_code == 422 and "no position constraint" in r.json()["detail"]
    r = client.delete(f"/api/sessions/{sid}/constraints/position/12/Hand_L")
    assert r.json()["project"]["constraints"] == []
    r = client.put(f"/api/sessions/{sid}/frames", json={"frames": 45})
    assert r.json()["project"]["frames"] == 45
    bvh = client.get(f"/api/sessions/{sid}/export.bvh")
    assert bvh.status_code == 200 and bvh.text.startswith("HIERARCHY") and "Frames: 45" in bvh.text


def test_projects_save_open_and_refuse_paths(client, tmp_path):
    sid, _ = _session(client, frames=24)
    client.put(f"/api/sessions/{sid}/constraints", json={"frame": 5, "joint": "Head", "rotation": [1, 0, 0, 0]})
    assert client.put("/api/projects/walk-01", json={"session": sid}).json() == {"saved": "walk-01"}
    assert client.get("/api/projects").json() == {"projects": ["walk-01"]}
    opened = client.post("/api/sessions", json={"project": "walk-01"}).json()
    assert opened["project"] == client.get(f"/api/sessions/{sid}").json()["project"]
    assert client.get("/api/projects/walk-01").json()["format"] == "betweener.project/1"
    outside = tmp_path / "secret.json"
    outside.write_text("{}")
    for name in ("../secret", "..", "a/b", "%2e%2e%2fsecret", ".hidden", "x" * 65, "/etc/passwd", "name.json"):
        for r in (client.get(f"/api/projects/{name}"), client.put(f"/api/projects/{name}", json={"session": sid}),
                  client.post("/api/sessions", json={"project": name})):
            assert r.status_code in (400, 404, 405), (name, r.status_code)
    assert sorted(p.name for p in (tmp_path / "projects").iterdir()) == ["walk-01.json"]
    assert outside.read_text() == "{}"
    assert client.get("/api/projects/missing").status_code == 404


@pytest.mark.parametrize("body, field", [
    ({"frame": 3, "joint": "Tail", "position": [0, 1, 0]}, "joint"),
    ({"frame": 99, "joint": "Head", "position": [0, 1, 0]}, "frame"),
    ({"frame": 3, "joint": "Head", "rotation": [0, 0, 0, 0]}, "zero"),
    ({"frame": 3, "joint": "Head", "position": [0, 1]}, "position"),
    ({"frame": 3, "joint": "Head", "position": [0, 1, 0], "rotation": [1, 0, 0, 0]}, "exactly one"),
    ({"frame": "3", "joint": "Head", "position": [0, 1, 0]}, "frame"),
    ({"frame": 3, "joint": "Head", "position": [0, 1, 0], "colour": "red"}, "colour"),
    ({"frame": 3, "joint": "Hips", "contact": True}, "not a foot"),
])
def test_malformed_edits_get_a_4xx_naming_the_field_and_change_nothing(client, body, field):
    sid, before = _session(client)
    r = client.put(f"/api/sessions/{sid}/constraints", json=body)
    assert 400 <= r.status_code < 500 and field in r.text, r.text
    assert client.get(f"/api/sessions/{sid}").json() == before


def test_nan_in_a_json_body_is_refused(client):
    sid, before = _session(client)
    r = client.put(f"/api/sessions/{sid}/constraints", content=b'{"frame": 3, "joint": "Head", "position": [NaN, 1, 0]}',
                   headers={"content-type": "application/json"})
    assert 400 <= r.status_code < 500
    assert client.get(f"/api/sessions/{sid}").json() == before


def test_bad_requests_and_sizes(client):
    r = client.post("/api/inbetween", json={"format": "betweener.request/1", "frames": 10, "keyframes": []})
    assert r.status_code == 422 and "keyframes" in r.text
    big = b'{"pad": "' + b"x" * (MAX_BODY_BYTES + 1) + b'"}'
    r = client.post("/api/inbetween", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert client.get("/api/sessions/nope").status_code == 404
    assert client.post("/api/sessions", json={"frames": 1}).status_code == 422
    assert client.get("/openapi.json").json()["info"]["title"] == "Betweener"
    docs = client.get("/docs").text
    assert "/api/inbetween" in docs and "http" not in docs.replace("href=/openapi.json", "")  # no CDN assets


def test_takes_upload_and_become_keyframes(client, model, tmp_path):
    rig = Rig.new(model, frames=12)
    rig.export_bvh(tmp_path / "t.bvh")
    sid, _ = _session(client)
    r = client.post(f"/api/sessions/{sid}/takes", params={"name": "walk"}, content=(tmp_path / "t.bvh").read_bytes())
    assert r.status_code == 200 and r.json()["takes"] == {"walk": 12}
    r = client.post(f"/api/sessions/{sid}/keyframes/10/from-take", json={"take": "walk", "take_frame": 6})
    assert [k["frame"] for k in r.json()["project"]["keyframes"]] == [0, 10, 29]
    r = client.post(f"/api/sessions/{sid}/takes", params={"name": "bad"}, content=b"HIERARCHY\nnonsense")
    assert r.status_code == 422 and "take" in r.text
    r = client.post(f"/api/sessions/{sid}/takes", params={"name": "../x"}, content=b"HIERARCHY")
    assert r.status_code == 400


def test_take_frames_are_read_back(client, model, tmp_path):
    rig = Rig.new(model, frames=12)
    rig.export_bvh(tmp_path / "t.bvh")
    take = rig.regenerate()
    sid, _ = _session(client)
    r = client.post(f"/api/sessions/{sid}/takes", params={"name": "walk"}, content=(tmp_path / "t.bvh").read_bytes())
    assert r.json()["takes"] == {"walk": 12}  # the listing gives each take's frame count
    before = client.get(f"/api/sessions/{sid}").json()
    for frame in (0, 6, 11):
        r = client.get(f"/api/sessions/{sid}/takes/walk/frames/{frame}")
        assert r.status_code == 200, r.text
        pose = r.json()
        assert set(pose) == {"rotations", "root_position"} and list(pose["rotations"]) == list(model.skeleton.joints)
        np.testing.assert_allclose(pose["root_position"], take.root_positions[frame], atol=1e-4)  # BVH in cm
        q = np.array([pose["rotations"][j] for j in model.skeleton.joints])
        dots = np.abs(np.sum(q * take.local_rotations[frame], axis=-1))
        assert dots.min() > 1 - 1e-6
    a, b = (client.get(f"/api/sessions/{sid}/takes/walk/frames/{f}").json() for f in (0, 11))
    assert a["root_position"] != b["root_position"]
    assert client.get(f"/api/sessions/{sid}").json() == before  # read only: no edit, no undo step
    r = client.get(f"/api/sessions/{sid}/takes/nope/frames/0")
    assert r.status_code == 404 and "unknown take" in r.json()["detail"]
    for bad in ("12", "-1", "x", "1.5"):
        r = client.get(f"/api/sessions/{sid}/takes/walk/frames/{bad}")
        assert r.status_code == 422, (bad, r.text)
    assert "0..11" in client.get(f"/api/sessions/{sid}/takes/walk/frames/12").json()["detail"]
    assert client.get("/api/sessions/nosuch/takes/walk/frames/0").status_code == 404


def test_editing_mode_over_rest(editing_model, model, tmp_path):
    Rig.new(model, frames=40).export_bvh(tmp_path / "t.bvh")
    with make_client(editing_model, tmp_path / "projects") as client:
        sid, s = _session(client)
        assert s["can_edit"] and s["editing"] is None
        client.post(f"/api/sessions/{sid}/takes", params={"name": "walk"}, content=(tmp_path / "t.bvh").read_bytes())
        r = client.post(f"/api/sessions/{sid}/editing", json={"take": "walk"})
        assert r.status_code == 200 and r.json()["editing"] == "walk"
        project = r.json()["project"]
        assert project["frames"] == 40 and project["base_motion"] == {"take": "walk"}  # named, not sent
        assert [k["frame"] for k in project["keyframes"]] == [0, 29, 39]
        r = client.put(f"/api/sessions/{sid}/constraints", json={"frame": 12, "joint": "Hand_L", "position": [0.3, 1.1, 0.6]})
        motion = client.get(f"/api/sessions/{sid}/motion").json()
        assert np.linalg.norm(np.asarray(motion["positions"])[12, 8] - [0.3, 1.1, 0.6]) < 1e-3
        assert client.put("/api/projects/edit", json={"session": sid}).status_code == 200
        saved = json.loads((tmp_path / "projects" / "edit.json").read_text())
        assert saved["base_motion"]["take"] == "walk" and len(saved["base_motion"]["motion"]["rotations"]) == 40
        r = client.post("/api/sessions", json={"project": "edit"})
        assert r.json()["editing"] == "walk" and r.json()["takes"] == {"walk": 40}
        assert client.delete(f"/api/sessions/{sid}/editing").json()["editing"] is None
        r = client.delete(f"/api/sessions/{sid}/editing")
        assert r.status_code == 422 and "not in editing mode" in r.json()["detail"]
        r = client.post(f"/api/sessions/{sid}/editing", json={"take": "nope"})
        assert r.status_code == 422 and "unknown take" in r.json()["detail"]
    with make_client(model, tmp_path / "p2") as client:
        sid, s = _session(client)
        assert not s["can_edit"]


def _drag(seq: int, z: float) -> str:
    return json.dumps({"edit": {"seq": seq, "op": "set_constraint", "frame": 14, "joint": "Hand_R",
                                "position": [0.4, 1.2, z], "drag": "d1"}, "curves": ["Hand_R"]})


def test_a_websocket_burst_ends_with_the_latest_state(client):
    sid, _ = _session(client)
    with client.websocket_connect(f"/api/sessions/{sid}/live") as ws:
        for i in range(200):
            ws.send_text(_drag(i, 0.001 * i))
        replies = []
        while not replies or replies[-1].get("seq") != 199:
            replies.append(ws.receive_json())
    assert all("error" not in r for r in replies)
    assert len(replies) < 200  # stale regenerations were dropped
    seqs = [r["seq"] for r in replies]
    assert seqs == sorted(seqs)
    last = replies[-1]
    assert last["curves"]["Hand_R"]["constrained"]["position"] == [14]
    state = client.get(f"/api/sessions/{sid}").json()
    assert state["project"]["constraints"] == [{"frame": 14, "joint": "Hand_R", "position": [0.4, 1.2, 0.199]}]
    # the whole drag is one undo step, and the live motion is the session's motion
    rest = client.get(f"/api/sessions/{sid}/motion").json()
    np.testing.assert_allclose(rest["rotations"], last["motion"]["rotations"], atol=1e-6)  # float32 on the wire
    np.testing.assert_allclose(rest["positions"], last["motion"]["positions"], atol=1e-6)
    assert client.post(f"/api/sessions/{sid}/undo").json()["project"]["constraints"] == []


def test_a_falloff_over_rest_is_one_undo_step_and_a_bad_name_is_refused(client):
    sid, _ = _session(client)
    base = f"/api/sessions/{sid}"
    client.put(f"{base}/constraints", json={"frame": 12, "joint": "Hand_L", "position": [0.3, 1.1, 0.6]})
    client.put(f"{base}/constraints/position/12/Hand_L/radius", json={"radius": 4})
    r = client.put(f"{base}/constraints/position/12/Hand_L/falloff", json={"falloff": "constant"})
    assert r.status_code == 200 and r.json()["project"]["constraints"][0]["falloff"] == "constant"
    for bad in ({"falloff": "cubic"}, {"falloff": None}, {}):
        r = client.put(f"{base}/constraints/position/12/Hand_L/falloff", json=bad)
        assert r.status_code == 422 and "falloff" in r.json()["detail"], bad
    assert client.post(f"{base}/undo").json()["project"]["constraints"][0] == {
        "frame": 12, "joint": "Hand_L", "position": [0.3, 1.1, 0.6], "radius": 4}


def test_a_rotation_constraint_over_rest_and_websocket_may_pin_some_channels(client):
    sid, _ = _session(client)
    base = f"/api/sessions/{sid}"
    q = [0.98, 0.0, 0.17, 0.0]
    r = client.put(f"{base}/constraints", json={"frame": 12, "joint": "Hand_L", "rotation": q, "channels": [1],
                                                "space": "local"})
    assert r.status_code == 200 and r.json()["project"]["constraints"] == [
        {"frame": 12, "joint": "Hand_L", "rotation": q, "channels": [1], "space": "local"}]
    r = client.put(f"{base}/constraints", json={"frame": 12, "joint": "Hand_L", "rotation": q, "channels": [5]})
    assert r.status_code == 422 and "channels[0]" in r.json()["detail"]
    with client.websocket_connect(f"{base}/live") as ws:
        ws.send_text(json.dumps({"edit": {"seq": 1, "op": "set_constraint", "frame": 12, "joint": "Hand_L",
                                          "rotation": q, "channels": [0, 2]}}))
        reply = ws.receive_json()
    assert reply.get("error") is None
    assert client.get(f"{base}").json()["project"]["constraints"][0]["channels"] == [0, 2]


def test_websocket_errors_name_the_field_and_the_connection_survives(client):
    sid, _ = _session(client)
    with client.websocket_connect(f"/api/sessions/{sid}/live") as ws:
        ws.send_text(json.dumps({"edit": {"seq": 1, "op": "set_constraint", "frame": 3, "joint": "Tail",
                                          "position": [0, 1, 0]}}))
        assert ws.receive_json() == {"seq": 1, "error": "joint: unknown joint 'Tail'"}
        ws.send_text(json.dumps({"edit": {"seq": 2, "op": "explode"}}))
        r = ws.receive_json()
        assert r["seq"] == 2 and "op" in r["error"]
        ws.send_text("not json")
        assert ws.receive_json()["seq"] is None
        ws.send_text(_drag(3, 0.5))
        assert ws.receive_json()["seq"] == 3
        ws.send_text(json.dumps({"edit": {"seq": 4, "op": "set_radius", "frame": 14, "joint": "Hand_R",
                                          "kind": "position", "radius": 2}}))
        assert "motion" in ws.receive_json()
        assert client.get(f"/api/sessions/{sid}").json()["project"]["constraints"][0]["radius"] == 2
    with pytest.raises(Exception):
        with client.websocket_connect("/api/sessions/nope/live") as ws:
            ws.receive_json()


def test_the_editor_is_served_at_the_root_and_the_api_still_wins(model, tmp_path, monkeypatch):
    from betweener.server import app as server

    editor = tmp_path / "static"
    (editor / "assets").mkdir(parents=True)
    (editor / "index.html").write_text("<!doctype html><title>editor</title>")
    (editor / "assets" / "app.js").write_text("console.log(1)")
    (tmp_path / "secret.txt").write_text("not yours")
    monkeypatch.setattr(server, "EDITOR", editor)
    c = make_client(model, tmp_path / "projects")
    assert "editor" in c.get("/").text
    assert c.get("/assets/app.js").text == "console.log(1)"
    assert "joints" in c.get("/api/info").json()
    assert c.get("/assets/../../secret.txt").status_code == 404
    assert c.get("/%2e%2e/secret.txt").status_code == 404


def test_without_a_build_the_root_says_how_to_build_it(model, tmp_path, monkeypatch):
    from betweener.server import app as server

    monkeypatch.setattr(server, "EDITOR", tmp_path / "missing")
    page = make_client(model, tmp_path / "projects").get("/")
    assert page.status_code == 200 and "make run" in page.text


def test_edit_refuses_to_start_without_the_editor_build(tmp_path, monkeypatch, capsys):
    from betweener.cli import main
    from betweener.server import app as server

    monkeypatch.setattr(server, "EDITOR", tmp_path / "missing")
    assert main(["edit", "--no-browser", "--projects", str(tmp_path / "p")]) == 1
    assert "npm run build" in capsys.readouterr().err


def test_at_the_session_limit_the_longest_unused_unconnected_session_makes_room(model, tmp_path, monkeypatch):
    from betweener.server import sessions

    monkeypatch.setattr(sessions, "MAX_SESSIONS", 3)
    c = make_client(model, tmp_path / "projects")
    a, b, d = (c.post("/api/sessions", json={"frames": 10}).json()["id"] for _ in range(3))
    c.get(f"/api/sessions/{a}")                              # a is used again: b is now the oldest
    with c.websocket_connect(f"/api/sessions/{b}/live"):     # ... but an editor is connected to b
        e = c.post("/api/sessions", json={"frames": 10}).json()["id"]
        assert c.get(f"/api/sessions/{d}").status_code == 404   # so d, unused and unconnected, went
        assert c.get(f"/api/sessions/{b}").status_code == 200
        with c.websocket_connect(f"/api/sessions/{a}/live"), c.websocket_connect(f"/api/sessions/{e}/live"):
            full = c.post("/api/sessions", json={"frames": 10})
            assert full.status_code == 429 and "at most 3" in full.json()["detail"]


def _every_edit(rotations: dict) -> list[tuple[str, dict]]:
    """A valid sequence of edits (op name, fields) that uses every operation of the table."""
    return [
        ("set_constraint", {"frame": 12, "joint": "Hand_L", "position": [0.3, 1.1, 0.6], "drag": "d1"}),
        ("set_constraint", {"frame": 12, "joint": "Hand_L", "position": [0.3, 1.2, 0.6], "drag": "d1"}),
        ("set_radius", {"frame": 12, "joint": "Hand_L", "kind": "position", "radius": 4}),
        ("set_falloff", {"frame": 12, "joint": "Hand_L", "kind": "position", "falloff": "constant"}),
        ("set_constraint", {"frame": 9, "joint": "Foot_L", "contact": True}),
        ("remove_constraint", {"frame": 9, "joint": "Foot_L", "kind": "contact"}),
        ("set_keyframe", {"frame": 15, "root_position": [0.0, 0.9, 0.5], "rotations": rotations}),
        ("keyframe_from_take", {"frame": 20, "take": "walk", "take_frame": 6}),
        ("move_keyframe", {"frame": 20, "to": 22}),
        ("move_keyframes", {"moves": [{"frame": 15, "to": 17}, {"frame": 22, "to": 14}]}),
        ("remove_keyframe", {"frame": 17}),
        ("undo", {}),
        ("redo", {}),
        ("set_frames", {"frames": 36}),
        ("edit_take", {"take": "walk"}),
        ("set_constraint", {"frame": 10, "joint": "Head", "rotation": [0.98, 0.0, 0.17, 0.0]}),
        ("stop_editing", {}),
    ]


def _rest(client, sid: str, name: str, fields: dict):
    """An edit sent to its REST route, made from the op table: path fields in the path, the rest as the body."""
    from betweener.server.ops import OPS

    op = OPS[name]
    body = {k: v for k, v in fields.items() if k not in op.path_fields}
    return client.request(op.method, f"/api/sessions/{sid}" + op.path.format(**fields),
                          json=body if op.body is not None else None)


def test_rest_and_websocket_dispatch_through_the_same_op_table(editing_model, model, tmp_path):
    from betweener.server.live import LIVE_EDITS
    from betweener.server.ops import OPS

    assert set(LIVE_EDITS) == set(OPS) | {"regenerate"}  # every op is a WebSocket edit
    Rig.new(model, frames=40).export_bvh(tmp_path / "t.bvh")
    with make_client(editing_model, tmp_path / "projects") as client:
        a, b = (_session(client)[0] for _ in range(2))  # a is edited over REST, b over the WebSocket
        for sid in (a, b):
            client.post(f"/api/sessions/{sid}/takes", params={"name": "walk"}, content=(tmp_path / "t.bvh").read_bytes())
        rotations = client.get(f"/api/sessions/{a}").json()["project"]["keyframes"][0]["rotations"]
        edits = _every_edit(rotations)
        assert {name for name, _ in edits} == set(OPS), "every op of the table is exercised"
        routes = {(m, r.path) for r in client.app.routes for m in getattr(r, "methods", ())}
        with client.websocket_connect(f"/api/sessions/{b}/live") as ws:
            for seq, (name, fields) in enumerate(edits):
                assert (OPS[name].method, "/api/sessions/{sid}" + OPS[name].path) in routes, name
                r = _rest(client, a, name, fields)
                assert r.status_code == 200, (name, r.text)
                ws.send_text(json.dumps({"edit": {"seq": seq, "op": name, **fields}}))
                reply = ws.receive_json()
                assert reply["seq"] == seq and "error" not in reply, (name, reply)
                by_rest, by_ws = r.json(), client.get(f"/api/sessions/{b}").json()
                assert {**by_rest, "id": None} == {**by_ws, "id": None}, name  # the same state either way
                assert (reply["can_undo"], reply["can_redo"]) == (by_ws["can_undo"], by_ws["can_redo"])
            # the same refusal either way: a constraint on an unknown joint changes nothing (a contact,
            # since stopping editing left a keyframe on every frame)
            bad = {"frame": 3, "joint": "Tail", "contact": True}
            assert _rest(client, a, "set_constraint", bad).json() == {"detail": "joint: unknown joint 'Tail'"}
            ws.send_text(json.dumps({"edit": {"seq": 99, "op": "set_constraint", **bad}}))
            assert ws.receive_json() == {"seq": 99, "error": "joint: unknown joint 'Tail'"}
        np.testing.assert_array_equal(client.get(f"/api/sessions/{a}/motion").json()["rotations"],
                                      client.get(f"/api/sessions/{b}/motion").json()["rotations"])


def test_moving_keyframes_over_rest_is_one_undo_step(model, tmp_path):
    with make_client(model, tmp_path / "projects") as client:
        sid = _session(client)[0]
        base = f"/api/sessions/{sid}"
        rotations = client.get(base).json()["project"]["keyframes"][0]["rotations"]
        for f in (10, 20):
            client.put(f"{base}/keyframes/{f}", json={"root_position": [0.0, 0.9, 0.1 * f], "rotations": rotations})
        r = client.post(f"{base}/keyframes/10/move", json={"to": 12})
        assert r.status_code == 200 and [k["frame"] for k in r.json()["project"]["keyframes"]] == [0, 12, 20, 29]
        r = client.post(f"{base}/keyframes/move", json={"moves": [{"frame": 12, "to": 15}, {"frame": 20, "to": 22}]})
        keys = r.json()["project"]["keyframes"]
        assert [k["frame"] for k in keys] == [0, 15, 22, 29] and keys[1]["root_position"] == [0.0, 0.9, 1.0]
        r = client.post(f"{base}/undo")
        assert [k["frame"] for k in r.json()["project"]["keyframes"]] == [0, 12, 20, 29]
        r = client.post(f"{base}/keyframes/12/move", json={"to": 20})
        assert r.status_code == 422 and r.json()["detail"] == "moves[0].to: frame 20 already holds a keyframe"
        r = client.post(f"{base}/keyframes/move", json={"moves": []})
        assert r.status_code == 422 and "moves" in r.json()["detail"]
        assert client.post(f"{base}/keyframes/12/move", json={"to": 13, "drag": "x"}).status_code == 422
