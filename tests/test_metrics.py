"""Prometheus exposition at ``/api/v1/metrics`` (fetched with curl, as a scraper would) and the
loop-lag probe behind its gauge."""

from __future__ import annotations

import asyncio
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from rog_cell.cell.config import load_config
from rog_cell.server.loop_lag import LoopLagProbe
from rog_cell.web.local_server import local_server

MES = "mes-token-0123456789abcdef"
OPERATOR = "operator-token-0123456789ab"
VIEWER = "viewer-token-0123456789abcd"


def scrape(url: str, token: str) -> str:
    curl = shutil.which("curl")
    if curl is not None:
        out = subprocess.run(
            [curl, "-sS", "--fail", "-H", f"Authorization: Bearer {token}", f"{url}/api/v1/metrics"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
        return out.stdout
    r = httpx.get(f"{url}/api/v1/metrics", headers={"Authorization": f"Bearer {token}"}, timeout=10)
    r.raise_for_status()
    return r.text


def test_metrics_are_prometheus_text_with_the_histograms_and_gauges(tmp_path: Path) -> None:
    cfg = load_config(
        env={
            "ROG_CELL_ROBOT__TIME_SCALE": "30",
            "ROG_CELL_PERCEPTION__SEGMENTER__BACKEND": "truth",
            "ROG_CELL_SIM__WORLD": "kinematic",
            "ROG_CELL_VIEWER__ENABLED": "false",
            "ROG_CELL_DATABASE__PATH": str(tmp_path / "cell.db"),
            "ROG_CELL_AUTH__MES_TOKENS": f"[{MES}]",
            "ROG_CELL_AUTH__OPERATOR_TOKENS": f"[{OPERATOR}]",
            "ROG_CELL_AUTH__VIEWER_TOKENS": f"[{VIEWER}]",
            "ROG_CELL_SERVER__LOG_LEVEL": "warning",
        }
    )
    with local_server(cfg) as srv:
        http = httpx.Client(base_url=srv.url + "/api/v1", timeout=10)
        assert http.get("/metrics").status_code == 401  # a token is needed, as for every route
        op = {"Authorization": f"Bearer {OPERATOR}"}
        for command, state in (("reset", "Idle"), ("start", "Execute")):
            assert http.post("/cell/commands", json={"command": command}, headers=op).status_code == 200
            deadline = time.monotonic() + 10
            while http.get("/cell", headers=op).json()["state"] != state and time.monotonic() < deadline:
                time.sleep(0.05)
        body = {"produce": "any", "holder": "h1", "count": 1}
        job = http.post("/jobs", json=body, headers={"Authorization": f"Bearer {MES}"}).json()
        deadline = time.monotonic() + 40
        while http.get(f"/jobs/{job['id']}", headers=op).json()["status"] != "succeeded":
            assert time.monotonic() < deadline, "the job did not succeed"
            time.sleep(0.1)
        time.sleep(0.3)  # a few loop-lag samples

        text = scrape(srv.url, VIEWER)
        families = {f.name: f for f in text_string_to_metric_families(text)}
        for name in ("rog_cell_cycle_seconds", "rog_cell_perception_seconds", "rog_cell_planning_seconds"):
            fam = families[name]
            assert fam.type == "histogram", name
            samples = {s.name: s.value for s in fam.samples if not s.labels.get("le")}
            assert samples[f"{name}_count"] == 1.0, name
            assert samples[f"{name}_sum"] > 0.0, name
            buckets = [s for s in fam.samples if s.name.endswith("_bucket")]
            assert buckets[-1].labels["le"] == "+Inf" and buckets[-1].value == 1.0
        perception = families["rog_cell_perception_seconds"]
        mean_s = next(s.value for s in perception.samples if s.name.endswith("_sum"))
        assert 0.0 < mean_s < 5.0

        api = families["rog_cell_api_request_seconds"]
        assert api.type == "histogram"
        routes = {(s.labels["method"], s.labels["route"]) for s in api.samples if s.name.endswith("_count")}
        assert ("POST", "/api/v1/jobs") in routes and ("GET", "/api/v1/jobs/{job_id}") in routes
        assert not any(job["id"] in r for _, r in routes), "raw paths would explode the label set"

        picks = {
            s.labels["outcome"]: s.value
            for s in families["rog_cell_picks"].samples
            if s.name.endswith("_total")
        }
        assert picks["success"] == 1.0 and picks["grasp_missed"] == 0.0

        def gauge(name: str, **labels: str) -> float:
            return next(
                s.value
                for s in families[name].samples
                if all(s.labels.get(k) == v for k, v in labels.items())
            )

        assert (
            gauge("rog_cell_state", state="Execute") == 1.0 and gauge("rog_cell_state", state="Idle") == 0.0
        )
        assert gauge("rog_cell_packml_state") == 6.0
        assert gauge("rog_cell_robot_link_up") == 1.0
        assert gauge("rog_cell_queue_depth") == 0.0
        assert 0.0 <= gauge("rog_cell_loop_lag_seconds") < 1.0
        assert gauge("rog_cell_speed_override_percent") == 100.0
        assert "text/plain" in httpx.get(f"{srv.url}/api/v1/metrics", headers=op).headers["content-type"]
        stop = families["rog_cell_stop_seconds"]
        assert stop.type == "histogram"
        assert {s.labels["kind"]: s.value for s in stop.samples if s.name.endswith("_count")} == {
            "hold": 0.0,
            "stop": 0.0,
        }

        # A Hold while the arm moves: its time to standstill is observed, and it is part of the
        # Hold's answer (which comes once the arm stands still).
        job = http.post("/jobs", json=body, headers={"Authorization": f"Bearer {MES}"}).json()
        deadline = time.monotonic() + 20
        while http.get("/cell", headers=op).json()["phase"] not in ("approach", "transfer", "home"):
            assert time.monotonic() < deadline, "no motion began"
            time.sleep(0.005)
        t0 = time.perf_counter()
        assert http.post("/cell/commands", json={"command": "hold"}, headers=op).status_code == 200
        answer_s = time.perf_counter() - t0
        stop = {f.name: f for f in text_string_to_metric_families(scrape(srv.url, VIEWER))}[
            "rog_cell_stop_seconds"
        ]
        held = {
            s.name: s.value for s in stop.samples if s.labels.get("kind") == "hold" and "le" not in s.labels
        }
        assert held["rog_cell_stop_seconds_count"] == 1.0
        assert 0.0 < held["rog_cell_stop_seconds_sum"] <= answer_s
        assert http.post("/cell/commands", json={"command": "unhold"}, headers=op).status_code == 200
        deadline = time.monotonic() + 40
        while http.get(f"/jobs/{job['id']}", headers=op).json()["status"] != "succeeded":
            assert time.monotonic() < deadline, "the held job did not succeed"
            time.sleep(0.1)


def test_loop_lag_probe_sees_a_blocked_loop() -> None:
    async def run() -> tuple[float, float]:
        probe = LoopLagProbe(interval_s=0.01, window=50)
        probe.start()
        await asyncio.sleep(0.1)
        calm = probe.p99_s()
        for _ in range(3):
            time.sleep(0.06)  # a callback that holds the loop for 60 ms
            await asyncio.sleep(0.02)
        blocked = probe.max_s()
        await probe.close()
        return calm, blocked

    calm, blocked = asyncio.run(run())
    assert blocked >= 0.04
    assert calm < blocked


@pytest.mark.parametrize("samples,expected", [([], 0.0), ([0.001] * 99 + [0.5], 0.001)])
def test_loop_lag_p99_ignores_the_single_worst_of_a_hundred(samples: list[float], expected: float) -> None:
    probe = LoopLagProbe(window=100)
    for s in samples:
        probe.record(s)
    assert probe.p99_s() == pytest.approx(expected, abs=0.01)
