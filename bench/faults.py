"""Fault benchmark: the running service under kill -9, a full disk, a locked database and API load.

Everything runs against real ``rog-cell serve`` processes on loopback (temporary databases), the
simulated cell at the default configuration (built-in segmenter) unless stated; parts 1 and 2 run
on the kinematic world (``RECOVERY_WORLD``: they judge the stored records and the way back, not
the picking):

1. **kill -9 in every pick phase** (``--kill-scale`` time scale, so each phase can be caught): the
   service is killed the moment the event stream shows the running attempt entering the phase,
   then restarted. A record is *intact* when the stored attempt exists with its phases in order up
   to the killed one (or the one before it: the write in flight), its outcome is ``placed`` exactly
   when the release had begun, and the job's counts agree with its records. The job is then resumed
   (or, once placed, a new one posted).
2. **database full**: the database on a small tmpfs that is then filled to the last byte (needs
   root; otherwise reported ``null``): the cell must be Aborted with a reason naming the full disk;
   the disk is freed; Clear, Reset and a new job must succeed.
3. **database locked**: while the cell picks and 20 status clients listen, an outside connection
   holds a write lock for ``--lock-seconds``. Every 100 ms the benchmark asks ``/health/live``,
   ``GET /cell`` and ``POST /jobs``, and every 2 s a Hold and an Unhold. ``lock_freeze_ms_max`` is
   the longest of: those answers, an Unhold's answer, a Hold's answer less that Hold's own braking
   (a Hold answers once the arm stands still; the service's ``rog_cell_stop_seconds`` says how long
   that took), and the longest gap in any status stream beyond one period. The same probes run for
   8 s before the lock for comparison (``worst_ms_unlocked``).
   Afterwards every event must be stored (``lock.records_lost``).
4. **API with the cell running**: ``--rate`` job posts per second for ``--seconds`` while the cell
   picks and ``--clients`` status clients listen at 50 Hz (in another process): p99 over all
   requests, every request must be accepted (201); the lowest client rate; the loop's lag p99
   over the whole run is ``loop_lag_ms_p99`` (the service's own probe, ``/health/live``).

The last line is one JSON object with ``kills_survived``, ``db_full_recovered``,
``lock_freeze_ms_max``, ``loop_lag_ms_p99``, ``post_job_p99_ms``, ``ws_rate_hz_min`` and the details.
Targets: every phase tried and intact, recovered, ≤ 100 ms, ≤ 10 ms, ≤ 20 ms, ≥ 49 Hz. The machine
is shared: timings vary from run to run.

Run: ``.venv/bin/python bench/faults.py`` (``--skip kill,full,lock,api`` to leave parts out).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sqlite3
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import service_load as sl
from websockets.sync.client import connect as ws_connect

PHASES = (
    "observe",
    "approach",
    "descend",
    "grasp",
    "lift",
    "reorient",
    "transfer",
    "place",
    "release",
    "retreat",
    "home",
)
PLACED_FROM = PHASES.index("release")


RECOVERY_WORLD = {"ROG_CELL_SIM__WORLD": "kinematic"}
"""The kill and full-disk parts judge what is stored and whether the cell comes back, not the
picking: they run on the kinematic world (one grasp per pick, and the job after the recovery is one
the cell can place), as ``tests/test_faults.py`` does. The lock and API parts keep the default
(physical) world."""


def _get(service: sl.Service, path: str) -> Any:
    r = httpx.get(f"{service.url}{sl.API}{path}", headers=sl.headers(sl.VIEWER), timeout=10)
    r.raise_for_status()
    return r.json()


def _post_job(service: sl.Service, count: int = 1) -> str:
    r = httpx.post(
        f"{service.url}{sl.API}/jobs",
        json={"produce": "any", "holder": "h1", "count": count},
        headers=sl.headers(sl.MES),
        timeout=10,
    )
    r.raise_for_status()
    return str(r.json()["id"])


def _kill_in(service: sl.Service, job_id: str, phase: str, after_seq: int, timeout_s: float = 90) -> bool:
    url = f"{service.ws_url}{sl.API}/ws/events?after_seq={after_seq}"
    with ws_connect(url, additional_headers=sl.headers(sl.VIEWER)) as ws:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                event = json.loads(ws.recv(timeout=5))
            except TimeoutError:
                continue
            data = event.get("data", {})
            if event.get("kind") == "phase" and data.get("job_id") == job_id and data.get("phase") == phase:
                service.kill9()
                return True
    return False


def _intact(job: dict[str, Any], phase: str) -> tuple[bool, str]:
    picks = job["picks"]
    if not picks:
        return False, "no record"
    last = picks[-1]
    phases = [p["phase"] for p in last["phases"]]
    # A re-look at wp1 moves to a corrected wp1 (approach again) and the holder look is taken only
    # when the cups are in view: both are optional steps of a pick (as tests/test_faults.py counts).
    steps = [p for i, p in enumerate(phases) if p != "look" and (i == 0 or p != phases[i - 1])]
    wanted = list(PHASES[: PHASES.index(phase) + 1])
    if steps not in (wanted, wanted[:-1]):
        return False, f"phases {phases}"
    released = "release" in phases
    if last["placed"] != released or (last["outcome"] == "placed") != released:
        return False, f"placed {last['placed']} outcome {last['outcome']} after {phases[-1]}"
    placed = sum(1 for p in picks if p["outcome"] in ("success", "placed"))
    if job["succeeded"] != placed or job["attempts"] != len(picks):
        return False, f"counts {job['succeeded']}/{job['attempts']} vs records {placed}/{len(picks)}"
    return True, "ok"


def bench_kills(tmp: Path, scale: float) -> dict[str, Any]:
    overrides = {
        "ROG_CELL_ROBOT__TIME_SCALE": str(scale),
        "ROG_CELL_VIEWER__ENABLED": "false",
        **RECOVERY_WORLD,
    }
    port = sl.free_port()
    service = sl.start(tmp, port=port, **overrides)
    tried: list[str] = []
    intact: list[str] = []
    problems: dict[str, str] = {}
    try:
        seq = _get(service, "/cell")["last_seq"]
        job = sl.run_cell(service, count=1)
        assert job is not None
        for phase in PHASES:
            if not _kill_in(service, job, phase, seq):
                problems[phase] = "phase never came"
                break
            tried.append(phase)
            service = sl.start(tmp, port=port, **overrides)
            stored = _get(service, f"/jobs/{job}")
            ok, why = _intact(stored, phase)
            if ok and _get(service, "/robot")["moving"]:
                ok, why = False, "the arm moves after the restart"
            if ok and _get(service, "/cell")["state"] != "Stopped":
                ok, why = False, "not Stopped after the restart"
            (intact.append(phase) if ok else problems.__setitem__(phase, why))
            seq = _get(service, "/cell")["last_seq"]
            if stored["status"] == "interrupted":
                r = httpx.post(
                    f"{service.url}{sl.API}/jobs/{job}/resume", headers=sl.headers(sl.MES), timeout=10
                )
                r.raise_for_status()
            else:  # placed before the kill: done, never placed again; the next phase gets a new job
                job = _post_job(service)
            sl.run_cell(service, count=None)
    finally:
        service.stop()
    return {"phases_tried": len(tried), "records_intact": len(intact), "phases": tried, "problems": problems}


def _mount(where: Path, size_mb: int) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(where)], capture_output=True
    )
    return r.returncode == 0


def _fill(disk: Path) -> Path:
    filler = disk / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        for size in (1 << 20, 4096, 1):
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"\0" * size)
    finally:
        os.close(fd)
    return filler


def bench_db_full(tmp: Path) -> dict[str, Any]:
    disk = tmp / "disk"
    if not _mount(disk, 32):
        return {"recovered": None, "note": "needs root and tmpfs to fill a real disk"}
    try:
        env = {"ROG_CELL_VIEWER__ENABLED": "false", **RECOVERY_WORLD}
        with sl.running(tmp, db_path=disk / "cell.db", **env) as service:
            sl.run_cell(service, count=1000)
            sl.wait(lambda: _get(service, "/cell")["phase"] is not None, 60, "a pick under way")
            filler = _fill(disk)
            t0 = time.monotonic()
            cell = sl.wait(lambda: (c := _get(service, "/cell"))["state"] == "Aborted" and c, 60, "Aborted")
            abort_s = time.monotonic() - t0
            reason = cell["reason"] or ""
            named = "full" in reason and "database" in reason
            cleared = sl.command(service, "clear")
            sl.wait(lambda: _get(service, "/cell")["state"] == "Stopped", 30, "Stopped")
            reset_refused = sl.command(service, "reset", confirm_put_down=True).status_code == 409
            filler.unlink()
            sl.wait(
                lambda: httpx.get(f"{service.url}{sl.API}/health/ready", timeout=10).json()["checks"][
                    "database"
                ]["ok"],
                60,
                "the store answers again",
            )
            job = sl.run_cell(service, count=1)
            done = sl.wait(
                lambda: (
                    (j := _get(service, f"/jobs/{job}"))["status"] not in ("queued", "running")
                    and j
                    or (_get(service, "/cell")["state"] == "Aborted" and {"status": "aborted"})
                ),
                300,
                "a job after the recovery",
            )
            return {
                "recovered": bool(
                    named and reset_refused and cleared.status_code == 200 and done["status"] == "succeeded"
                ),
                "reason": reason,
                "aborted_after_s": round(abort_s, 3),
                "reset_refused_while_full": reset_refused,
                "job_after": done["status"],
            }
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


_HOLD_STOP_SUM = 'rog_cell_stop_seconds_sum{kind="hold"}'


async def _hold_stop_s(http: httpx.AsyncClient) -> float:
    """The service's total time to standstill over every Hold so far, s (its metrics)."""
    text = (await http.get("/metrics", headers=sl.headers(sl.VIEWER))).text
    for line in text.splitlines():
        if line.startswith(_HOLD_STOP_SUM):
            return float(line.split()[-1])
    raise RuntimeError(f"{_HOLD_STOP_SUM} is not in the service's metrics")


async def _probe_during_lock(service: sl.Service, seconds: float) -> dict[str, list[float]]:
    """Answer times (ms) of the probes; ``hold_braking`` holds each Hold's own time to standstill
    (ms, the service's ``rog_cell_stop_seconds``), in the order of ``hold``."""
    out: dict[str, list[float]] = {
        "live": [],
        "cell": [],
        "post_job": [],
        "hold": [],
        "unhold": [],
        "hold_braking": [],
    }
    async with httpx.AsyncClient(base_url=service.url + sl.API, timeout=30) as http:
        loop = asyncio.get_running_loop()
        end = loop.time() + seconds
        next_hold = loop.time() + 1.0
        while loop.time() < end:
            for name, call in (
                ("live", lambda: http.get("/health/live")),
                ("cell", lambda: http.get("/cell", headers=sl.headers(sl.VIEWER))),
                (
                    "post_job",
                    lambda: http.post(
                        "/jobs",
                        json={"produce": "any", "holder": "h2", "count": 1},
                        headers=sl.headers(sl.MES),
                    ),
                ),
            ):
                t0 = time.perf_counter()
                r = await call()
                out[name].append((time.perf_counter() - t0) * 1e3 if r.status_code < 500 else float("inf"))
            if loop.time() >= next_hold:
                for name in ("hold", "unhold"):
                    before = await _hold_stop_s(http) if name == "hold" else 0.0
                    t0 = time.perf_counter()
                    r = await http.post(
                        "/cell/commands", json={"command": name}, headers=sl.headers(sl.OPERATOR)
                    )
                    out[name].append(
                        (time.perf_counter() - t0) * 1e3 if r.status_code == 200 else float("inf")
                    )
                    if name == "hold":
                        out["hold_braking"].append((await _hold_stop_s(http) - before) * 1e3)
                    await asyncio.sleep(0.3)
                next_hold = loop.time() + 2.0
            await asyncio.sleep(0.1)
    return out


def bench_lock(tmp: Path, seconds: float, baseline_s: float = 8.0) -> dict[str, Any]:
    with sl.running(tmp, ROG_CELL_VIEWER__ENABLED="false") as service:
        sl.run_cell(service, count=10_000)
        sl.wait(lambda: _get(service, "/cell")["phase"] is not None, 60, "a pick under way")
        clients = sl.StatusClients(service, 20, baseline_s + seconds + 2.0, settle_s=1.0)
        time.sleep(1.5)  # the clients are connected
        # The same probes without the lock first: a Hold or Stop answers once the arm has braked
        # to standstill (its braking time is in every answer, lock or not).
        baseline = asyncio.run(_probe_during_lock(service, baseline_s))
        outside = sqlite3.connect(service.db_path, isolation_level=None)
        outside.execute("BEGIN IMMEDIATE")
        t_lock = time.monotonic()
        try:
            probes = asyncio.run(_probe_during_lock(service, seconds))
        finally:
            outside.execute("COMMIT")
            outside.close()
        held_s = time.monotonic() - t_lock
        streams = clients.result()
        state = _get(service, "/cell")["state"]
        sl.wait(
            lambda: (
                httpx.get(f"{service.url}{sl.API}/health/ready", timeout=10).json()["checks"]["database"][
                    "details"
                ]["pending"]
                == 0
            ),
            60,
            "the store caught up",
        )
        last_seq = _get(service, "/cell")["last_seq"]
        conn = sqlite3.connect(service.db_path)
        n, lo, hi = conn.execute("SELECT COUNT(*), MIN(seq), MAX(seq) FROM events").fetchone()
        conn.close()
        lost = (last_seq - lo + 1) - n if hi is not None else last_seq
    for p in (probes, baseline):
        # A Hold answers once the arm stands still: what else it waited for is its answer less its
        # own braking (which depends on how fast the arm moved when it came, lock or not).
        p["hold_beyond_braking"] = [a - b for a, b in zip(p["hold"], p.pop("hold_braking"), strict=True)]
    worst = {k: round(max(v), 2) if v else None for k, v in probes.items()}
    worst_unlocked = {k: round(max(v), 2) if v else None for k, v in baseline.items()}
    gap_ms = max(g for _, g in streams) * 1e3 - 20.0  # beyond one 50 Hz period
    probed = ("live", "cell", "post_job", "unhold", "hold_beyond_braking")
    answers = [worst[k] for k in probed if worst[k] is not None]
    freeze = max([*answers, gap_ms])
    return {
        "lock_held_s": round(held_s, 2),
        "freeze_ms_max": round(freeze, 2),
        "worst_ms": worst,
        "worst_ms_unlocked": worst_unlocked,
        "status_gap_ms_max": round(gap_ms + 20.0, 2),
        "state_after": state,
        "records_lost": int(lost),
        "requests": {k: len(v) for k, v in probes.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kill-scale", type=float, default=5.0, help="sim time scale of the kill runs")
    ap.add_argument("--lock-seconds", type=float, default=20.0, help="how long the outside lock is held, s")
    ap.add_argument("--rate", type=float, default=200.0, help="job posts per second")
    ap.add_argument("--seconds", type=float, default=10.0, help="duration of the post phase, s")
    ap.add_argument("--clients", type=int, default=20, help="status-stream clients")
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: kill, full, lock, api")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for part in ("kill", "full", "lock", "api"):
            (tmp / part).mkdir()
        if "kill" not in skip:
            kills = bench_kills(tmp / "kill", args.kill_scale)
            intact, tried = kills["records_intact"], kills["phases_tried"]
            print(f"kill -9: {intact}/{tried} phases intact {kills['problems']}")
            out["kills_survived"] = kills
        if "full" not in skip:
            full = bench_db_full(tmp / "full")
            print(f"database full: {full}")
            out["db_full_recovered"] = full["recovered"]
            out["db_full"] = full
        if "lock" not in skip:
            lock = bench_lock(tmp / "lock", args.lock_seconds)
            held, freeze = lock["lock_held_s"], lock["freeze_ms_max"]
            print(f"database locked {held} s: freeze max {freeze} ms {lock['worst_ms']}")
            out["lock_freeze_ms_max"] = lock["freeze_ms_max"]
            out["lock"] = lock
        if "api" not in skip:
            api = sl.measure_api(tmp / "api", args.rate, args.seconds, args.clients)
            print(
                f"POST /jobs at {args.rate:g}/s with the cell running: p50 {api['post_job_p50_ms']} ms, "
                f"p99 {api['post_job_p99_ms']} ms, refused {api['post_job_refused']}; "
                f"status min {api['ws_rate_hz_min']} Hz; loop lag {api['loop_lag_ms']}"
            )
            out["loop_lag_ms_p99"] = api["loop_lag_ms"]["p99_ms"]
            out["post_job_p99_ms"] = api["post_job_p99_ms"]
            out["ws_rate_hz_min"] = api["ws_rate_hz_min"]
            out["api"] = api
    print(json.dumps(out))


if __name__ == "__main__":
    main()
