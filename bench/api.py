"""API benchmark: job-creation latency at a fixed request rate, status-stream delivery to many clients.

Starts ``rog-cell serve`` (a real uvicorn process on loopback, temporary database and tokens), then

1. posts jobs at ``--rate`` requests/s for ``--seconds`` (open loop: each request is sent at its
   scheduled time, concurrently) and reports the latency p50/p99 in ms;
2. connects ``--clients`` WebSocket clients to ``/ws/status`` at 50 Hz for ``--ws-seconds`` and
   reports the lowest per-client message rate.

The last line is one JSON object: ``post_job_p50_ms``, ``post_job_p99_ms``, ``ws_clients``,
``ws_rate_hz_min`` (targets: p99 ≤ 20 ms, 50 Hz to 20 clients). Run: ``nice -n 10 .venv/bin/python
bench/api.py``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import websockets

MES = "bench-mes-token-0123456789"
VIEWER = "bench-viewer-token-012345"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(tmp: Path, port: int) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "ROG_CELL_DATABASE__PATH": str(tmp / "cell.db"),
        "ROG_CELL_AUTH__MES_TOKENS": f"[{MES}]",
        "ROG_CELL_AUTH__VIEWER_TOKENS": f"[{VIEWER}]",
        "ROG_CELL_AUTH__TOKEN_FILE": str(tmp / "tokens.json"),
        "ROG_CELL_SERVER__STATUS_RATE_HZ": "50",
        "ROG_CELL_SERVER__LOG_LEVEL": "warning",
        "ROG_CELL_PERCEPTION__SEGMENTER__BACKEND": "truth",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "rog_cell", "serve", "--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1).raise_for_status()
            return proc
        except httpx.HTTPError:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit("server did not start")


async def post_jobs(base: str, rate: float, seconds: float) -> list[float]:
    """Latencies (s) of ``rate * seconds`` job posts sent on a fixed schedule."""
    latencies: list[float] = []
    headers = {"Authorization": f"Bearer {MES}"}
    limits = httpx.Limits(max_connections=64, max_keepalive_connections=64)
    async with httpx.AsyncClient(base_url=base, headers=headers, limits=limits, timeout=10) as client:
        await client.post("/api/v1/jobs", json={"produce": "any", "holder": "h1", "count": 1})  # warm up

        async def one(i: int) -> None:
            t0 = time.perf_counter()
            r = await client.post(
                "/api/v1/jobs",
                json={"produce": "any", "holder": "h1", "count": 1, "external_ref": f"b{i}"},
                headers={"Idempotency-Key": f"bench-{i}"},
            )
            r.raise_for_status()
            latencies.append(time.perf_counter() - t0)

        loop = asyncio.get_running_loop()
        start = loop.time()
        tasks = []
        for i in range(int(rate * seconds)):
            delay = start + i / rate - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            tasks.append(asyncio.create_task(one(i)))
        await asyncio.gather(*tasks)
    return latencies


async def status_clients(ws_base: str, clients: int, seconds: float) -> list[float]:
    """Message rate (Hz) each client received over ``seconds`` (after a 0.5 s settling time)."""

    async def one() -> float:
        async with websockets.connect(f"{ws_base}/api/v1/ws/status?token={VIEWER}") as ws:
            await ws.recv()
            loop = asyncio.get_running_loop()
            t_settle = loop.time() + 0.5
            while loop.time() < t_settle:
                await ws.recv()
            n = 0
            t0 = loop.time()
            while loop.time() - t0 < seconds:
                await ws.recv()
                n += 1
            return n / (loop.time() - t0)

    return list(await asyncio.gather(*(one() for _ in range(clients))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=200.0, help="job posts per second")
    ap.add_argument("--seconds", type=float, default=10.0, help="duration of the post phase, s")
    ap.add_argument("--clients", type=int, default=20, help="status-stream clients")
    ap.add_argument("--ws-seconds", type=float, default=5.0, help="duration of the stream phase, s")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        port = _free_port()
        proc = _start(Path(tmp), port)
        try:
            lat = asyncio.run(post_jobs(f"http://127.0.0.1:{port}", args.rate, args.seconds))
            rates = asyncio.run(status_clients(f"ws://127.0.0.1:{port}", args.clients, args.ws_seconds))
        finally:
            proc.terminate()
            proc.wait(timeout=20)
    ms = np.asarray(lat) * 1e3
    p50, p99 = float(np.percentile(ms, 50)), float(np.percentile(ms, 99))
    print(
        f"post /jobs: {len(ms)} requests at {args.rate:g}/s: "
        f"p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {ms.max():.1f} ms"
    )
    print(f"/ws/status: {args.clients} clients: min {min(rates):.1f} Hz, mean {np.mean(rates):.1f} Hz")
    print(
        json.dumps(
            {
                "post_job_p50_ms": round(p50, 3),
                "post_job_p99_ms": round(p99, 3),
                "post_job_requests": len(ms),
                "ws_clients": args.clients,
                "ws_rate_hz_min": round(min(rates), 2),
                "ws_rate_hz_mean": round(float(np.mean(rates)), 2),
            }
        )
    )


if __name__ == "__main__":
    main()
