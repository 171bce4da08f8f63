"""The server's limits on stateless work (docs/rig.md, "Security"): POST /api/inbetween with
``options.exact`` at the documented limits and beyond them, timed, with the server's peak RSS growth.

Starts ``betweener serve`` on a free loopback port (the bundled model, or ``--checkpoint``) and sends,
one at a time:

- beyond the limits, each to be refused (413 or 422, or 400 for a body that is not JSON) before any
  work, within 100 ms: ``frames+1`` (MAX_REQUEST_FRAMES + 1 frames), ``constraints+1``
  (MAX_CONSTRAINTS + 1 constraints), ``body+1`` (a body of MAX_BODY_BYTES + 1),
  ``root-1e30``, ``position-1e20``, ``rotation-1e200``, ``nested`` (10,000 levels deep);
- at the limits, each answered: ``shot`` (MAX_SHOT_FRAMES frames, a session's longest shot, a position
  constraint every 7 frames), ``dense`` (MAX_SHOT_FRAMES frames with MAX_CONSTRAINTS position
  constraints, one on each of 8 joints frame after frame), ``frames`` (MAX_REQUEST_FRAMES frames, a position constraint every 7 frames).

The peak RSS growth is the server's VmHWM after the request (reset before it through
/proc/PID/clear_refs) less its VmRSS before: Linux only.

    python benchmarks/server_limits.py                      # every case 
    python benchmarks/server_limits.py --cases frames+1 shot --json
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from betweener.rig.request import MAX_CONSTRAINTS, MAX_REQUEST_FRAMES, MAX_SHOT_FRAMES
from betweener.server.app import MAX_BODY_BYTES

BEYOND = ("frames+1", "constraints+1", "body+1", "root-1e30", "position-1e20", "rotation-1e200", "nested")
AT = ("shot", "dense", "frames")
JOINTS = ("Hand_L", "Hand_R", "Foot_L", "Foot_R", "Head", "Spine", "LowerArm_L", "LowerArm_R")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _proc_kb(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def _request(pose: dict, frames: int, constraints: list | None = None) -> dict:
    first = {"frame": 0, "root_position": pose["root_position"], "rotations": pose["rotations"]}
    x, y, _ = pose["root_position"]
    last = {**first, "frame": frames - 1, "root_position": [x, y, frames / 30.0]}  # walking pace
    return {"format": "betweener.request/1", "frames": frames, "keyframes": [first, last],
            "constraints": constraints or [], "options": {"exact": True}}


def _every(frames: int, step: int = 7) -> list:
    return [{"frame": f, "joint": JOINTS[i % len(JOINTS)], "position": [0.3, 1.1, f / 30.0]}
            for i, f in enumerate(range(3, frames - 3, step))]


def _dense(frames: int) -> list:
    """Position constraints on JOINTS, frame after frame from the start, up to MAX_CONSTRAINTS (and as many
    as fit in a body under the limit)."""
    out, size = [], 0
    for f in range(1, frames - 1):
        for j in JOINTS:
            c = {"frame": f, "joint": j, "position": [0.25, 1.05, round(f / 30.0, 4)]}
            size += len(json.dumps(c)) + 2
            if size > MAX_BODY_BYTES - 200_000 or len(out) == MAX_CONSTRAINTS:  # room for the keyframes
                return out
            out.append(c)
    return out


def _body(case: str, pose: dict) -> bytes:
    """The JSON body of ``case``."""
    small = _request(pose, 30)
    if case == "frames+1":
        return json.dumps(_request(pose, MAX_REQUEST_FRAMES + 1)).encode()
    if case == "constraints+1":
        cons = [{"frame": 1 + i % 27, "joint": "Foot_L", "contact": True} for i in range(MAX_CONSTRAINTS + 1)]
        return json.dumps({**small, "constraints": cons}).encode()
    if case == "body+1":
        text = json.dumps({**small, "pad": ""})
        return text.replace('"pad": ""', '"pad": "' + "x" * (MAX_BODY_BYTES + 1 - len(text)) + '"').encode()
    if case == "root-1e30":
        small["keyframes"][0]["root_position"] = [1e30, 0.9, 0.0]
    elif case == "position-1e20":
        small["constraints"] = [{"frame": 9, "joint": "Hand_L", "position": [1e20, 1.0, 0.0]}]
    elif case == "rotation-1e200":
        small["constraints"] = [{"frame": 9, "joint": "Head", "rotation": [1e200, 0.0, 0.0, 0.0]}]
    elif case == "nested":
        return b'{"frames": ' + b"[" * 10_000 + b"]" * 10_000 + b"}"
    elif case == "shot":
        return json.dumps(_request(pose, MAX_SHOT_FRAMES, _every(MAX_SHOT_FRAMES))).encode()
    elif case == "dense":
        return json.dumps(_request(pose, MAX_SHOT_FRAMES, _dense(MAX_SHOT_FRAMES))).encode()
    elif case == "frames":
        return json.dumps(_request(pose, MAX_REQUEST_FRAMES, _every(MAX_REQUEST_FRAMES))).encode()
    return json.dumps(small).encode()


def _time(http: httpx.Client, pid: int, case: str, pose: dict, timeout: float) -> dict:
    body = _body(case, pose)
    Path(f"/proc/{pid}/clear_refs").write_text("5")  # reset the peak RSS to the current RSS
    before = _proc_kb(pid, "VmRSS")
    start = time.perf_counter()
    try:
        r = http.post("/api/inbetween", content=body, headers={"content-type": "application/json"}, timeout=timeout)
        status, detail = r.status_code, (r.json().get("detail", "") if r.status_code != 200 else "")
    except httpx.TimeoutException:
        status, detail = "timeout", f"no answer within {timeout:.0f} s"
    seconds = time.perf_counter() - start
    return {"case": case, "status": status, "seconds": round(seconds, 3), "body_bytes": len(body),
            "peak_rss_growth_mb": round((_proc_kb(pid, "VmHWM") - before) / 1024, 1), "detail": str(detail)[:100]}


def _start(checkpoint: str | None, folder: str) -> tuple[subprocess.Popen, str, str]:
    port = _free_port()
    runtime = os.path.join(folder, "runtime")
    cmd = [sys.executable, "-m", "betweener", "serve", "--port", str(port), "--projects", os.path.join(folder, "p")]
    cmd += ["--checkpoint", checkpoint] if checkpoint else []
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env={**os.environ, "BETWEENER_RUNTIME_DIR": runtime})
    base = f"http://127.0.0.1:{port}"
    for _ in range(1200):
        try:
            token = json.loads(Path(runtime, f"server-{port}.json").read_text())["token"]
            httpx.get(base + "/api/info", headers={"Authorization": f"Bearer {token}"}, timeout=2).raise_for_status()
            return proc, base, token
        except (OSError, ValueError, KeyError, httpx.HTTPError):
            if proc.poll() is not None:
                break
            time.sleep(0.1)
    proc.kill()
    raise SystemExit("the server did not start")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", nargs="+", default=[*BEYOND, *AT], choices=[*BEYOND, *AT])
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds to wait for one answer")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        proc, base, token = _start(args.checkpoint, folder)
        try:
            with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}) as http:
                pose = http.post("/api/sessions", json={"frames": 30}).json()["project"]["keyframes"][0]
                results = [_time(http, proc.pid, case, pose, args.timeout) for case in args.cases]
        finally:
            proc.terminate()
            proc.wait(10)
    refused_late = [r["case"] for r in results if r["case"] in BEYOND and (r["status"] == 200 or r["seconds"] > 0.1)]
    if args.json:
        print(json.dumps({"hardware": f"{os.cpu_count()} CPU cores", "results": results, "slow_refusals": refused_late}))
    else:
        print(f"{'case':>16} {'status':>7} {'seconds':>9} {'body kB':>8} {'peak RSS +MB':>13}  detail")
        for r in results:
            print(f"{r['case']:>16} {r['status']!s:>7} {r['seconds']:>9.3f} {r['body_bytes'] / 1024:>8.0f} "
                  f"{r['peak_rss_growth_mb']:>13.1f}  {r['detail']}")
        if refused_late:
            print("beyond the limits but not refused within 100 ms:", ", ".join(refused_late))
    return 1 if refused_late else 0


if __name__ == "__main__":
    sys.exit(main())
