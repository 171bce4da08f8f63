"""``betweener bench``: the rig's regenerate latency and the live WebSocket round trip.

A shot of 30, 60 or 120 frames has a keyframe every 30 frames (the training
window length); each timed step moves one position constraint in one
window, as a drag does, and regenerates the shot: the touched window runs,
the others are reused. The long shot (240 frames) has its two keyframes
only, and the drag is in its middle: one window, made coarse to fine
(longshot.py), of which the drag reruns one segment. Measured for the fast backend and for eager torch,
then end to end through ``betweener serve``'s WebSocket on loopback; each figure starts from an empty
cache of passes (Inbetweener.forget_passes), so none is answered from another figure's drag.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import statistics
import tempfile
import threading
import time

import torch

from betweener.rig.inference import DEFAULT_BACKEND, Inbetweener
from betweener.rig.session import Pose, Rig

SHOTS = (30, 60, 120)
LONG_SHOT = 240  # frames between the shot's only two keyframes


def _figures(ms: list[float]) -> dict:
    ms = sorted(ms)
    return {"median_ms": round(statistics.median(ms), 2), "p95_ms": round(ms[int(0.95 * (len(ms) - 1))], 2)}


def _shot(model: Inbetweener, frames: int) -> Rig:
    rig = Rig.new(model, frames=frames, distance=frames / 30.0)
    if frames == LONG_SHOT:
        return rig
    first = rig.pose(0)
    for f in range(29, frames - 1, 30):
        rig.set_keyframe(f, Pose(first.rotations, (0.0, first.root_position[1], f / 30.0)))
    return rig


def _drag_position(i: int, frame: int) -> list[float]:
    angle = 0.2 * i
    return [0.3 + 0.1 * math.cos(angle), 1.2, frame / 30.0 + 0.1 * math.sin(angle)]


def regenerate_latency(model: Inbetweener, frames: int, runs: int, exact: bool = True) -> dict:
    """Median and p95 of one drag step (move a constraint, regenerate the shot), with options.exact
    (the rig's default) or without it."""
    model.forget_passes()
    rig = _shot(model, frames)
    rig.exact = exact
    frame = frames // 2 if frames == LONG_SHOT else min(frames - 2, 14)  # inside the first window
    rig.regenerate()
    times = []
    for i in range(runs + 3):
        start = time.perf_counter()
        rig.set_constraint(frame, "Hand_L", "position", _drag_position(i, frame), drag="bench")
        rig.regenerate()
        times.append(1000 * (time.perf_counter() - start))
    return _figures(times[3:])  # the first steps warm the backend up


def websocket_latency(model: Inbetweener, frames: int, runs: int) -> dict:
    """Round trip of one live edit through the server on loopback (send, wait for its motion)."""
    import uvicorn

    from betweener.server.app import MAX_WS_MESSAGE_BYTES, create_app
    from betweener.server.guard import new_token

    model.forget_passes()
    token = new_token()
    with tempfile.TemporaryDirectory() as projects:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        server = uvicorn.Server(uvicorn.Config(create_app(model, projects, token=token), host="127.0.0.1", port=port,
                                               ws_max_size=MAX_WS_MESSAGE_BYTES, log_level="warning"))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        while not server.started:
            time.sleep(0.02)
        try:
            return asyncio.run(_round_trips(port, frames, runs, token))
        finally:
            server.should_exit = True
            thread.join(10)


async def _round_trips(port: int, frames: int, runs: int, token: str) -> dict:
    import httpx
    import websockets

    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", headers={"Authorization": f"Bearer {token}"}) as http:
        sid = (await http.post("/api/sessions", json={"frames": frames})).json()["id"]
    times = []
    live = f"ws://127.0.0.1:{port}/api/sessions/{sid}/live?token={token}"  # the server's token (guard.py)
    async with websockets.connect(live, max_size=2 ** 24) as ws:
        for i in range(runs + 3):
            msg = {"edit": {"seq": i, "op": "set_constraint", "frame": 14, "joint": "Hand_L",
                            "position": _drag_position(i, 14), "drag": "bench"}, "curves": ["Hand_L"]}
            start = time.perf_counter()
            await ws.send(json.dumps(msg))
            reply = json.loads(await ws.recv())
            times.append(1000 * (time.perf_counter() - start))
            if "error" in reply:
                raise RuntimeError(reply["error"])
    return _figures(times[3:])


def hardware(threads: int) -> str:
    from betweener.training.train import cpu_name

    return f"{cpu_name()}, {os.cpu_count()} cores; torch {torch.__version__}, {threads} intra-op thread(s) per request"


def run(checkpoint: str | None = None, runs: int = 50, progress=print) -> dict:
    fast = Inbetweener.load(checkpoint, backend=DEFAULT_BACKEND)
    eager = Inbetweener.load(checkpoint, backend="torch")
    out = {"hardware": hardware(fast.threads), "backend": DEFAULT_BACKEND, "regenerate": {}, "eager": {}}
    for frames in (*SHOTS, LONG_SHOT):
        progress(f"regenerate, {frames} frames ({DEFAULT_BACKEND})")
        out["regenerate"][str(frames)] = regenerate_latency(fast, frames, runs)
        progress(f"regenerate, {frames} frames (eager torch)")
        out["eager"][str(frames)] = regenerate_latency(eager, frames, runs)
    progress("regenerate, 30 frames, without options.exact")
    without = regenerate_latency(fast, 30, runs, exact=False)
    out["exact_post_pass"] = {"30": {"without_ms": without["median_ms"], "added_ms": round(
        out["regenerate"]["30"]["median_ms"] - without["median_ms"], 2)}}
    progress("websocket round trip, 30 frames")
    out["websocket"] = {"30": websocket_latency(fast, 30, runs)}
    return out
