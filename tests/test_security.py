"""Issue 21, the server's hardening (docs/rig.md, "Security"): other web pages (Host, Origin, the
token), hostile messages and files, no lost work, bounded work. Each test reproduces one finding
and asserts its fix."""

import asyncio
import importlib.util
import json
import os
import signal
import stat
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from servers import start_server, wait_for
from starlette.websockets import WebSocketDisconnect
from test_server import TOKEN, make_client

from betweener.rig.request import MAX_COORDINATE, MAX_REQUEST_FRAMES
from betweener.rig.session import Rig
from betweener.server import app as server_app
from betweener.server import live, sessions
from betweener.server.app import create_app
from betweener.server.guard import host_name, remote_warning

ROOT = Path(__file__).resolve().parents[1]
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def client(model, tmp_path):
    with make_client(model, tmp_path / "projects") as c:
        yield c


def _session(client, frames=30) -> str:
    r = client.post("/api/sessions", json={"frames": frames})
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _constraints(client, sid) -> list:
    return client.get(f"/api/sessions/{sid}").json()["project"]["constraints"]


# ---- 1. other web pages: Host, Origin, the token ------------------------------------------

def test_the_api_needs_the_launch_token_and_the_page_does_not(model, tmp_path, monkeypatch):
    monkeypatch.setattr(server_app, "EDITOR", tmp_path / "missing")
    c = TestClient(create_app(model, tmp_path / "projects", token=TOKEN), base_url="http://127.0.0.1:8000")
    assert c.get("/api/info").status_code == 401                       # before: 200 to anyone
    assert c.post("/api/sessions", json={"frames": 10}).status_code == 401
    assert c.get("/api/info", headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert c.get("/api/info", params={"token": TOKEN[:-1]}).status_code == 401
    assert "joints" in c.get("/api/info", headers=AUTH).json()
    assert "joints" in c.get("/api/info", params={"token": TOKEN}).json()
    assert c.get("/").status_code == 200 and c.get("/docs").status_code == 200  # the page loads without it
    sid = c.post("/api/sessions", json={"frames": 10}, headers=AUTH).json()["id"]
    with pytest.raises(WebSocketDisconnect) as refused, \
            c.websocket_connect(f"ws://127.0.0.1:8000/api/sessions/{sid}/live") as ws:
        ws.receive_json()
    assert refused.value.code == 1008
    with c.websocket_connect(f"ws://127.0.0.1:8000/api/sessions/{sid}/live?token={TOKEN}") as ws:
        ws.send_json({"edit": {"seq": 1, "op": "regenerate"}})
        assert ws.receive_json()["seq"] == 1
    # create_app without a token makes its own, random one
    assert len(create_app(model, tmp_path / "p2").state.token) >= 32


@pytest.mark.parametrize("host, allowed", [
    ("127.0.0.1:8000", True), ("localhost:8000", True), ("LOCALHOST", True), ("[::1]:8000", True),
    ("127.3.4.5", True), ("evil.example:8000", False), ("127.0.0.1.evil.example", False),
    ("localhost.evil.example", False), ("", False), ("[::1", False), ("::1", False), ("10.0.0.2:8000", False),
])
def test_dns_rebinding_the_host_must_be_this_machine(model, tmp_path, host, allowed):
    # a page of evil.example re-pointed at 127.0.0.1 sends its own name as the Host
    c = TestClient(create_app(model, tmp_path / "projects", token=TOKEN))
    r = c.get("/api/info", headers={**AUTH, "host": host})
    assert (r.status_code == 200) == allowed, (host, r.status_code, r.text)
    if not allowed:
        assert r.status_code == 403 and "host" in r.json()["detail"]


def test_allow_host_lets_a_named_host_in(model, tmp_path):
    c = TestClient(create_app(model, tmp_path / "projects", token=TOKEN, allow_hosts=["studio.local"]))
    assert c.get("/api/info", headers={**AUTH, "host": "studio.local:8000"}).status_code == 200
    assert c.get("/api/info", headers={**AUTH, "host": "other.local:8000"}).status_code == 403
    assert c.get("/api/info", headers={"host": "studio.local:8000"}).status_code == 401  # the token still counts
    anyone = TestClient(create_app(model, tmp_path / "projects", token=TOKEN, allow_hosts=["*"]))
    assert anyone.get("/api/info", headers={**AUTH, "host": "other.local"}).status_code == 200
    assert host_name("[::1]:80") == "::1" and host_name("a:b") is None


@pytest.mark.parametrize("origin, ok", [
    (None, True), ("http://127.0.0.1:8000", True), ("http://127.0.0.1:8001", False), ("http://evil.example", False),
    ("null", False), ("http://localhost:8000", False), ("file://", False),
])
def test_state_changing_requests_and_websockets_need_the_servers_own_origin(model, tmp_path, origin, ok):
    c = TestClient(create_app(model, tmp_path / "projects", token=TOKEN), base_url="http://127.0.0.1:8000")
    headers = {**AUTH, **({"origin": origin} if origin else {})}
    r = c.post("/api/sessions", json={"frames": 10}, headers=headers)
    assert (r.status_code == 201) == ok, (origin, r.status_code)
    assert r.status_code in (201, 403)
    assert c.get("/api/info", headers=headers).status_code == 200  # a read is answered (the page cannot see it)
    sid = c.post("/api/sessions", json={"frames": 10}, headers=AUTH).json()["id"]
    url = f"ws://127.0.0.1:8000/api/sessions/{sid}/live?token={TOKEN}"
    if ok:
        with c.websocket_connect(url, headers=headers) as ws:
            ws.send_json({"edit": {"seq": 1, "op": "regenerate"}})
            assert ws.receive_json()["seq"] == 1
    else:
        with pytest.raises(WebSocketDisconnect) as refused, c.websocket_connect(url, headers=headers) as ws:
            ws.receive_json()
        assert refused.value.code == 1008


def test_serve_and_edit_take_allow_host_print_the_token_url_and_warn_off_loopback(tmp_path, monkeypatch, capsys):
    from betweener.cli import main

    seen = {}

    def fake_serve(model, projects, host, port, on_ready=None, allow_hosts=()):
        seen.update(host=host, allow_hosts=list(allow_hosts))
        on_ready(f"http://{host}:{port}/?token=abc")

    monkeypatch.setattr(server_app, "serve", fake_serve)
    checkpoint = _tiny_checkpoint(tmp_path)
    assert main(["serve", "--checkpoint", str(checkpoint), "--host", "0.0.0.0", "--allow-host", "a.local",
                 "--allow-host", "b.local", "--projects", str(tmp_path / "p")]) == 0
    out = capsys.readouterr()
    assert seen == {"host": "0.0.0.0", "allow_hosts": ["a.local", "b.local"]}
    assert "?token=abc" in out.out and "warning" in out.err and "token" in out.err
    assert remote_warning("127.0.0.1") is None and remote_warning("::1") is None and remote_warning("0.0.0.0")


# ---- a real server: the token file, the Blender client, SIGTERM --------------------------------

def _tiny_checkpoint(tmp_path: Path) -> Path:
    from betweener.models.registry import DEFAULT_CHECKPOINT, load_model, save_checkpoint
    from betweener.models.skel_betweener import ModelConfig, SkelBetweener
    from betweener.training.train import TrainConfig

    path = tmp_path / "tiny.pt"
    if not path.exists():
        _, sk, _ = load_model(DEFAULT_CHECKPOINT)
        net = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8), sk.parents, sk.feet)
        save_checkpoint(path, net, sk, TrainConfig())
    return path


def _blender_client():
    """blender/client.py as the add-on loads it (urllib only); its exit hook needs bpy, so it goes."""
    import atexit

    spec = importlib.util.spec_from_file_location("betweener_blender_client", ROOT / "blender" / "client.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    atexit.unregister(mod.stop)
    return mod


def test_a_real_server_writes_its_token_file_and_stops_within_2s_on_sigterm(tmp_path, monkeypatch):
    proc, port, runtime = start_server(tmp_path, "--checkpoint", str(_tiny_checkpoint(tmp_path)),
                                       "--allow-host", "studio.local")
    try:
        server = wait_for(proc, port, runtime)
        file = runtime / f"server-{port}.json"
        assert stat.S_IMODE(file.stat().st_mode) == 0o600
        assert json.loads(file.read_text())["url"] == f"http://127.0.0.1:{port}/"
        request = urllib.request.Request(server.url + "/api/info", headers={
            "Host": f"studio.local:{port}", "Authorization": f"Bearer {server.token}"})  # --allow-host
        assert "joints" in json.loads(urllib.request.urlopen(request, timeout=10).read())
        # the Blender add-on finds the token in the file; one in the URL wins; none goes to another host
        monkeypatch.setenv("BETWEENER_RUNTIME_DIR", str(runtime))
        client = _blender_client()
        assert "joints" in client.Server(server.url).get("/api/info")
        assert client.Server(f"{server.url}/?token={server.token}").url == server.url
        with pytest.raises(client.ServerError, match="token"):
            client.Server(f"{server.url}/?token=wrong").get("/api/info")
        assert client.Server(f"http://192.0.2.1:{port}").token() is None
        seconds = _sigterm_with_a_live_session(proc, server, client)
        assert seconds < 2.0, f"the server took {seconds:.1f} s to stop"
        assert not file.exists(), "the token file goes with the server"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)


def _sigterm_with_a_live_session(proc, server, client) -> float:
    """Seconds from SIGTERM to the server's exit, with a session and a live WebSocket open."""
    from websockets.sync.client import connect

    sid = client.Server(server.url).post("/api/sessions", {"frames": 30})["id"]
    with connect(f"{server.url.replace('http', 'ws')}/api/sessions/{sid}/live?token={server.token}") as ws:
        ws.send(json.dumps({"edit": {"seq": 1, "op": "set_constraint", "frame": 9, "joint": "Hand_L",
                                     "position": [0.3, 1.2, 0.4], "drag": "d"}}))
        assert json.loads(ws.recv(timeout=30))["seq"] == 1
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        return time.monotonic() - start


# ---- 2. the WebSocket: binary frames, hostile messages, the inbox, connection limits ----------

def _within(seconds: float, check) -> None:
    """Run ``check()`` in a thread: a failure if it has not returned after ``seconds`` (a hang)."""
    import threading

    errors = []
    thread = threading.Thread(target=lambda: _record(check, errors), daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"no answer within {seconds} s: the handler hangs"
    if errors:
        raise errors[0]


def _record(check, errors: list) -> None:
    try:
        check()
    except BaseException as e:  # noqa: BLE001 (handed to the test's thread)
        errors.append(e)


def test_a_binary_frame_closes_with_1003_instead_of_hanging(client):
    sid = _session(client)

    def check():
        with client.websocket_connect(f"/api/sessions/{sid}/live") as ws:
            ws.send_bytes(b'{"edit": {"seq": 1, "op": "regenerate"}}')
            message = ws.receive()  # before: the handler's reader died and this waited forever
            assert message["type"] == "websocket.close" and message["code"] == 1003
        with client.websocket_connect(f"/api/sessions/{sid}/live") as ws:  # the session still answers
            ws.send_json({"edit": {"seq": 2, "op": "regenerate"}})
            assert ws.receive_json()["seq"] == 2

    _within(60, check)


def _edit(seq) -> dict:
    return {"edit": {"seq": seq, "op": "set_constraint", "frame": 9, "joint": "Hand_L", "position": [0.3, 1.2, 0.4]}}


@pytest.mark.parametrize("text, seq", [
    (json.dumps(_edit(2 ** 64)), None),             # before: applied, then the reply failed and the handler died
    (json.dumps(_edit(2 ** 53)), None),
    (json.dumps(_edit(-1)), None),
    (json.dumps(_edit(1.5)), None),
    (json.dumps(_edit("3")), None),
    (json.dumps(_edit(True)), None),
    (json.dumps(_edit(4)).replace("0.3", "NaN"), None),
    (json.dumps(_edit(4)).replace("0.3", "1e400"), None),
    (json.dumps(_edit(5)).replace("0.3", "1e20"), 5),
    ('{"edit": {"seq": 6, "op": "regenerate"}, "curves": ' + "[" * 40 + "]" * 40 + "}", None),
    ("[" * 100_000 + "]" * 100_000, None),
])
def test_hostile_messages_get_an_error_before_any_edit(client, text, seq):
    sid = _session(client)
    with client.websocket_connect(f"/api/sessions/{sid}/live") as ws:
        ws.send_text(text)
        reply = ws.receive_json()
        assert "error" in reply and reply["seq"] == seq, reply
        ws.send_text(json.dumps({"edit": {"seq": 7, "op": "regenerate"}}))  # the connection survives
        assert ws.receive_json()["seq"] == 7
    assert _constraints(client, sid) == []


def _drag(seq: int, frame: int = 9, drag: str = "d1") -> live.LiveMessage:
    return live.parse_message(json.dumps({"edit": {"seq": seq, "op": "set_constraint", "frame": frame,
                                                   "joint": "Hand_L", "position": [0.3, 1.2, seq / 100],
                                                   "drag": drag}}))


def test_the_inbox_is_bounded_and_a_drag_keeps_only_its_latest_position():
    async def scenario():
        inbox = live.Inbox(size=4)
        for i in range(50):  # one drag on one constraint: the older positions are dropped, not queued
            await inbox.put(_drag(i))
        assert len(inbox.items) == 1 and inbox.items[0].edit.seq == 49 and inbox.replaced == 49
        await inbox.put(_drag(50, frame=10))                   # another constraint: queued
        await inbox.put(live.parse_message(json.dumps({"edit": {"seq": 51, "op": "undo"}})))
        await inbox.put(_drag(52, frame=10))                   # not right after its drag: queued
        assert [m.edit.seq for m in inbox.items] == [49, 50, 51, 52]
        blocked = asyncio.create_task(inbox.put(_drag(53, frame=11)))
        await asyncio.sleep(0.05)
        assert not blocked.done() and len(inbox.items) == 4   # full: the reader waits (backpressure)
        batch, replaced = await inbox.take()
        assert len(batch) == 4 and replaced == 49
        await asyncio.wait_for(blocked, 1)
        assert [m.edit.seq for m in inbox.items] == [53]

    asyncio.run(scenario())


def test_a_burst_of_drags_applies_the_last_and_reports_what_was_dropped(client):
    sid = _session(client)
    with client.websocket_connect(f"/api/sessions/{sid}/live") as ws:
        for i in range(300):
            ws.send_text(json.dumps({"edit": {"seq": i, "op": "set_constraint", "frame": 9, "joint": "Hand_L",
                                              "position": [0.3, 1.2, i / 1000], "drag": "d"}}))
        replies = [ws.receive_json()]
        while replies[-1]["seq"] != 299:
            replies.append(ws.receive_json())
    assert len(replies) + sum(r["dropped"] for r in replies) == 300
    assert _constraints(client, sid) == [{"frame": 9, "joint": "Hand_L", "position": [0.3, 1.2, 0.299]}]


def test_live_connections_are_limited_per_session_and_in_all(client, monkeypatch):
    monkeypatch.setattr(sessions, "MAX_LIVE_PER_SESSION", 2)
    monkeypatch.setattr(sessions, "MAX_LIVE", 3)
    a, b, c = (_session(client) for _ in range(3))

    def refused(sid) -> int:
        with pytest.raises(WebSocketDisconnect) as e, client.websocket_connect(f"/api/sessions/{sid}/live") as ws:
            ws.receive_json()
        return e.value.code

    with client.websocket_connect(f"/api/sessions/{a}/live"), client.websocket_connect(f"/api/sessions/{a}/live"):
        assert refused(a) == 1013                                   # a third to one session
        with client.websocket_connect(f"/api/sessions/{b}/live"):
            assert refused(c) == 1013                               # a fourth in all
    with client.websocket_connect(f"/api/sessions/{c}/live") as ws:  # closed ones make room again
        ws.send_json({"edit": {"seq": 1, "op": "regenerate"}})
        assert ws.receive_json()["seq"] == 1


# ---- 3. no lost work ----------------------------------------------------------------------

def test_at_the_session_limit_unsaved_work_is_never_lost(model, tmp_path, monkeypatch):
    monkeypatch.setattr(sessions, "MAX_SESSIONS", 2)
    c = make_client(model, tmp_path / "projects")
    hand = {"frame": 12, "joint": "Hand_L", "position": [0.3, 1.1, 0.6]}
    a = _session(c, 20)
    assert c.put(f"/api/sessions/{a}/constraints", json=hand).status_code == 200  # Blender's: REST only, unsaved
    b = _session(c, 20)                                 # newer than a, but with nothing to lose
    d = _session(c, 20)
    assert c.get(f"/api/sessions/{b}").status_code == 404          # b made room, not the older a
    assert c.get(f"/api/sessions/{a}").json()["project"]["constraints"] == [hand]
    c.put(f"/api/sessions/{d}/constraints", json={**hand, "frame": 5})
    c.put("/api/projects/kept", json={"session": d})    # saved: d has nothing to lose now
    e = _session(c, 20)
    assert c.get(f"/api/sessions/{d}").status_code == 404 and c.get(f"/api/sessions/{a}").status_code == 200
    c.put(f"/api/sessions/{e}/constraints", json={**hand, "frame": 6})
    f = _session(c, 20)                                 # a and e both unsaved: the older, a, is saved, then closed
    gone = c.get(f"/api/sessions/{a}")
    assert gone.status_code == 404 and f"recovered-{a}" in gone.json()["detail"]
    assert c.get(f"/api/sessions/{e}").status_code == 200 and c.get(f"/api/sessions/{f}").status_code == 200
    recovered = c.post("/api/sessions", json={"project": f"recovered-{a}"}).json()  # f, clean, makes room
    assert recovered["project"]["constraints"] == [hand]
    assert c.get(f"/api/sessions/{e}").json()["project"]["constraints"] == [{**hand, "frame": 6}]


def test_stale_temporary_files_are_removed_on_start_and_saves_are_fsynced(model, tmp_path, monkeypatch):
    projects = tmp_path / "projects"
    projects.mkdir()
    (projects / ".walk.json.k3j2.tmp").write_text('{"half": ')  # a save killed half-way
    (projects / "walk.json").write_text("{}")
    c = make_client(model, projects)
    assert sorted(p.name for p in projects.iterdir()) == ["walk.json"]
    calls = []
    fsync, replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append("fsync"), fsync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append(("replace", Path(b).name)), replace(a, b))[1])
    sid = _session(c)
    assert c.put("/api/projects/shot", json={"session": sid}).status_code == 200
    assert calls == ["fsync", ("replace", "shot.json")]


def test_hostile_project_files_are_refused_not_a_500(client, tmp_path):
    (tmp_path / "projects" / "deep.json").write_text("[" * 50_000 + "]" * 50_000)
    (tmp_path / "projects" / "nan.json").write_text('{"format": "betweener.project/1", "fps": NaN}')
    for name in ("deep", "nan"):
        assert client.get(f"/api/projects/{name}").status_code == 422
        assert client.post("/api/sessions", json={"project": name}).status_code == 422


# ---- 4. bounded work --------------------------------------------------------------------

def _request(model, frames=20) -> dict:
    return Rig.new(model, frames=frames).window_request(0, frames - 1)


def test_oversized_requests_are_refused_before_the_model_runs(client, model, monkeypatch):
    monkeypatch.setattr(model, "run", lambda r: pytest.fail("the model ran"))
    req = _request(model)
    req["frames"], req["keyframes"][-1]["frame"] = MAX_REQUEST_FRAMES + 1, MAX_REQUEST_FRAMES
    req["options"] = {"exact": True}
    r = client.post("/api/inbetween", json=req)
    assert r.status_code == 422 and "frames" in r.json()["detail"]
    req = _request(model)
    req["constraints"] = [{"frame": 1 + i % 18, "joint": "Hand_L", "contact": True} for i in range(100_001)]
    assert client.post("/api/inbetween", json=req).status_code == 413  # beyond MAX_CONSTRAINTS: beyond the body limit
    deep = b'{"frames": ' + b"[" * 10_000 + b"]" * 10_000 + b"}"
    r = client.post("/api/inbetween", content=deep, headers={"content-type": "application/json"})
    assert 400 <= r.status_code < 500


@pytest.mark.parametrize("where, value", [
    ("root", 1e30), ("root", -2 * MAX_COORDINATE), ("position", 1e20), ("position", 1e300), ("rotation", 1e200),
])
def test_huge_numbers_are_refused_with_422_not_answered_with_nulls(client, model, where, value):
    req = _request(model)
    if where == "root":
        req["keyframes"][0]["root_position"] = [value, 0.9, 0.0]
    elif where == "position":
        req["constraints"] = [{"frame": 5, "joint": "Hand_L", "position": [value, 1.0, 0.0]}]
    else:
        req["constraints"] = [{"frame": 5, "joint": "Head", "rotation": [value, 0.0, 0.0, 0.0]}]
    req["options"] = {"exact": True}
    r = client.post("/api/inbetween", json=req)  # before: 200 with nulls (or a 500 for the root)
    assert r.status_code == 422, r.text[:300]
    assert ("root_position" if where == "root" else where) in r.json()["detail"] and "{" not in r.json()["detail"]
    sid = _session(client)
    r = client.put(f"/api/sessions/{sid}/constraints", json={"frame": 5, "joint": "Hand_L", "position": [1e20, 0, 0]})
    assert r.status_code == 422 and _constraints(client, sid) == []


def test_a_base_motion_far_away_is_refused(model):
    from betweener.rig.request import RequestError, parse_request

    req = _request(model)
    motion = Rig.new(model, frames=20).regenerate().to_json_dict()
    motion["root_positions"][3] = [1e30, 0.0, 0.0]
    req["base_motion"] = motion
    with pytest.raises(RequestError, match="root_positions"):
        parse_request(req, model.skeleton)


def test_the_stateless_route_runs_a_bounded_number_at_once(model, tmp_path, monkeypatch):
    monkeypatch.setattr(server_app, "MAX_INBETWEEN_AT_ONCE", 0)  # as if every slot were taken
    c = make_client(model, tmp_path / "projects")
    r = c.post("/api/inbetween", json=_request(model))
    assert r.status_code == 503 and r.headers["retry-after"] == "1"


def test_takes_are_limited_in_number_size_and_magnitude(client, model, tmp_path, monkeypatch):
    Rig.new(model, frames=12).export_bvh(tmp_path / "t.bvh")
    bvh = (tmp_path / "t.bvh").read_text()
    sid = _session(client)

    def upload(name, text=bvh):
        return client.post(f"/api/sessions/{sid}/takes", params={"name": name}, content=text.encode())

    monkeypatch.setattr(server_app, "MAX_TAKES", 2)
    assert upload("a").status_code == 200 and upload("b").status_code == 200
    r = upload("c")
    assert r.status_code == 422 and "at most 2" in r.json()["detail"]
    assert upload("a").status_code == 200                          # replacing one is not one more
    monkeypatch.setattr(server_app, "MAX_SESSION_TAKE_BYTES", len(bvh) * 2 + 10)
    r = upload("b", bvh + " " * 100)
    assert r.status_code == 413 and "session" in r.json()["detail"]
    head, motion = bvh.split("MOTION")
    lines = motion.strip().split("\n")
    lines[3] = "1e33 " + lines[3].split(" ", 1)[1]                 # a root 1e31 m away
    far = head + "MOTION\n" + "\n".join(lines) + "\n"
    monkeypatch.setattr(server_app, "MAX_SESSION_TAKE_BYTES", 64 * 2 ** 20)
    r = upload("a", far)
    assert r.status_code == 422 and "take 'a'" in r.json()["detail"], r.text
    assert client.get(f"/api/sessions/{sid}").json()["takes"] == {"a": 12, "b": 12}  # a kept as it was
