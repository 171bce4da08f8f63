"""Load test of the rig server: concurrent sessions dragging over the live WebSocket.

Starts ``betweener serve`` on a free loopback port (it never binds anything
else), opens ``--sessions`` sessions, and in each drags a hand's position
constraint along a circle at ``--rate`` messages per second for
``--seconds``, as a mouse drag would. Reports errors, the messages the
server answered (the rest were stale and dropped, by design), and the round
trip from sending a message to receiving its motion.

    python benchmarks/load_test.py                       # 20 sessions, 30 s
    python benchmarks/load_test.py --sessions 5 --seconds 10 --json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import websockets

MAX_SESSIONS, MAX_SECONDS = 64, 120  # bounded: this is a test of one local machine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _drag(base: str, token: str, seconds: float, rate: float, frames: int, stats: dict) -> None:
    async with httpx.AsyncClient(base_url=base, timeout=30, headers={"Authorization": f"Bearer {token}"}) as http:
        r = await http.post("/api/sessions", json={"frames": frames})
        r.raise_for_status()
        sid = r.json()["id"]
    sent: dict[int, float] = {}
    answered = asyncio.Event()  # set when the newest message sent so far has its answer
    live = f"{base.replace('http', 'ws')}/api/sessions/{sid}/live?token={token}"
    async with websockets.connect(live, max_size=2 ** 24) as ws:
        async def receive():
            while True:
                reply = json.loads(await ws.recv())
                if "error" in reply:
                    stats["errors"].append(reply["error"])
                    continue
                stats["rtt"].append(time.perf_counter() - sent[reply["seq"]])
                stats["answered"] += 1
                if reply["seq"] == max(sent):
                    answered.set()

        reader = asyncio.create_task(receive())
        start, seq = time.perf_counter(), 0
        while time.perf_counter() - start < seconds:
            angle = math.pi * seq / rate  # one turn every two seconds
            msg = {"edit": {"seq": seq, "op": "set_constraint", "frame": frames // 2, "joint": "Hand_L",
                            "position": [0.3 + 0.2 * math.cos(angle), 1.2, 0.5 + 0.2 * math.sin(angle)],
                            "drag": "load"}}
            answered.clear()
            sent[seq] = time.perf_counter()
            await ws.send(json.dumps(msg))
            stats["sent"] += 1
            seq += 1
            await asyncio.sleep(1 / rate)
        try:
            await asyncio.wait_for(answered.wait(), timeout=60)  # the last message is always answered
        finally:
            reader.cancel()


async def _run(base: str, token: str, sessions: int, seconds: float, rate: float, frames: int) -> dict:
    stats = {"sent": 0, "answered": 0, "errors": [], "rtt": []}
    started = time.perf_counter()
    results = await asyncio.gather(*(_drag(base, token, seconds, rate, frames, stats) for _ in range(sessions)),
                                   return_exceptions=True)
    failures = [repr(r) for r in results if isinstance(r, BaseException)]
    rtt = sorted(stats["rtt"])
    return {"sessions": sessions, "seconds": round(time.perf_counter() - started, 1), "rate_per_session": rate,
            "frames": frames, "sent": stats["sent"], "answered": stats["answered"],
            "errors": len(stats["errors"]) + len(failures), "first_errors": (stats["errors"] + failures)[:3],
            "rtt_median_ms": round(1000 * statistics.median(rtt), 1) if rtt else None,
            "rtt_p95_ms": round(1000 * rtt[int(0.95 * (len(rtt) - 1))], 1) if rtt else None,
            "motions_per_s": round(stats["answered"] / seconds, 1)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sessions", type=int, default=20)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--rate", type=float, default=30.0, help="drag messages per second per session")
    p.add_argument("--frames", type=int, default=30, help="shot length")
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    if not 1 <= args.sessions <= MAX_SESSIONS or not 0 < args.seconds <= MAX_SECONDS:
        p.error(f"--sessions must be 1..{MAX_SESSIONS} and --seconds at most {MAX_SECONDS}")
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as projects:
        cmd = [sys.executable, "-m", "betweener", "serve", "--port", str(port), "--projects", projects]
        if args.checkpoint:
            cmd += ["--checkpoint", args.checkpoint]
        # the server writes its token to <runtime>/server-<port>.json (docs/rig.md, Security)
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "BETWEENER_RUNTIME_DIR": os.path.join(projects, ".runtime")}
        server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env=env)
        try:
            for _ in range(600):
                try:
                    token = json.loads((Path(projects) / ".runtime" / f"server-{port}.json").read_text())["token"]
                    httpx.get(f"{base}/api/info", timeout=1, headers={"Authorization": f"Bearer {token}"}).raise_for_status()
                    break
                except (httpx.HTTPError, OSError, ValueError, KeyError):
                    time.sleep(0.1)
            else:
                raise SystemExit("the server did not start")
            res = asyncio.run(_run(base, token, args.sessions, args.seconds, args.rate, args.frames))
        finally:
            server.terminate()
            server.wait(10)
    res["hardware"] = f"{os.cpu_count()} CPU cores"
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:>18}: {v}")
    return 0 if res["errors"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
