"""The service against a real uvicorn server on loopback, with the simulated cell time-scaled.

Each test starts its own server (its own database under ``tmp_path``) in a background thread;
HTTP goes through httpx and WebSockets through the ``websockets`` client, as an MES would.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
import websockets

from rog_cell.cell.config import load_config
from rog_cell.cell.kinematics import fk_flange, load_fr5_model
from rog_cell.server.app import create_app

MES = "mes-token-0123456789abcdef"
OPERATOR = "operator-token-0123456789ab"
VIEWER = "viewer-token-0123456789abcd"
API = "/api/v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@dataclass
class Server:
    url: str
    ws_url: str
    http: httpx.Client
    app: Any

    def get(self, path: str, token: str = VIEWER, **kw: Any) -> httpx.Response:
        headers = {**auth(token), **kw.pop("headers", {})}
        return self.http.get(API + path, headers=headers, **kw)

    def post(self, path: str, body: Any = None, token: str = OPERATOR, **kw: Any) -> httpx.Response:
        headers = {**auth(token), **kw.pop("headers", {})}
        return self.http.post(API + path, json=body, headers=headers, **kw)

    def command(self, command: str) -> httpx.Response:
        return self.post("/cell/commands", {"command": command})

    def wait_state(self, state: str, timeout_s: float = 10.0) -> dict[str, Any]:
        return wait_for(lambda: (c := self.get("/cell").json())["state"] == state and c, timeout_s)

    def run_cell(self) -> None:
        assert self.command("reset").status_code == 200
        self.wait_state("Idle")
        assert self.command("start").status_code == 200
        self.wait_state("Execute")

    def wait_job(self, job_id: str, timeout_s: float = 30.0) -> dict[str, Any]:
        def done() -> dict[str, Any] | bool:
            job = self.get(f"/jobs/{job_id}").json()
            return job if job["status"] not in ("queued", "running") else False

        return wait_for(done, timeout_s)

    def service(self) -> Any:
        return self.app.state.service


def wait_for(predicate: Callable[[], Any], timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.03)
    raise AssertionError(f"condition not met within {timeout_s} s")


def make_config(tmp_path: Path, **env: str) -> Any:
    base = {
        "ROG_CELL_ROBOT__TIME_SCALE": "30",
        "ROG_CELL_PERCEPTION__SEGMENTER__BACKEND": "truth",
        "ROG_CELL_SIM__WORLD": "kinematic",
        "ROG_CELL_DATABASE__PATH": str(tmp_path / "cell.db"),
        "ROG_CELL_AUTH__MES_TOKENS": f"[{MES}]",
        "ROG_CELL_AUTH__OPERATOR_TOKENS": f"[{OPERATOR}]",
        "ROG_CELL_AUTH__VIEWER_TOKENS": f"[{VIEWER}]",
        "ROG_CELL_AUTH__TOKEN_FILE": str(tmp_path / "tokens.json"),
        "ROG_CELL_SERVER__LOG_LEVEL": "warning",
    }
    return load_config(env={**base, **env})


@pytest.fixture
def start_server(tmp_path: Path) -> Iterator[Callable[..., Server]]:
    """Start a uvicorn server (in a thread) with env overrides; stopped after the test."""
    running: list[tuple[uvicorn.Server, threading.Thread, httpx.Client]] = []

    def start(**env: str) -> Server:
        cfg = make_config(tmp_path, **env)
        port = free_port()
        app = create_app(cfg)
        server = uvicorn.Server(
            uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
        )
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        wait_for(lambda: server.started, 30.0)
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0)
        running.append((server, thread, http))
        return Server(f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}{API}", http, app)

    yield start
    for server, thread, http in running:
        http.close()
        server.should_exit = True
        thread.join(timeout=30)
        if thread.is_alive():  # say where it hangs
            frame = sys._current_frames().get(thread.ident or 0)
            where = "".join(traceback.format_stack(frame)) if frame is not None else "?"
            raise AssertionError(f"server did not shut down; its thread is at:\n{where}")


@pytest.fixture
def srv(start_server: Callable[..., Server]) -> Server:
    return start_server()


# -- roles ------------------------------------------------------------------------------------


def test_every_route_with_roles_checks_them_before_the_body(tmp_path: Path) -> None:
    """A route that declares roles but is not an :class:`AuthFirstRoute` would skip the check."""
    from fastapi.routing import APIRoute

    from rog_cell.server.deps import AuthFirstRoute

    def walk(routes: list[Any]) -> Iterator[Any]:
        for route in routes:
            inner = getattr(route, "original_router", None)  # an included router (FastAPI ≥ 0.16x)
            yield from walk(inner.routes) if inner is not None else [route]

    app = create_app(make_config(tmp_path))
    declared = [
        r for r in walk(app.routes) if isinstance(r, APIRoute) and (r.openapi_extra or {}).get("x-roles")
    ]
    assert len(declared) > 20
    unchecked = [r.path for r in declared if not isinstance(r, AuthFirstRoute)]
    assert unchecked == []


def test_a_viewer_may_not_export_a_backup(srv: Server) -> None:
    r = srv.get("/backup", VIEWER)
    assert r.status_code == 403, r.text
    assert "operator" in r.json()["detail"]


# -- jobs ------------------------------------------------------------------------------------


class TestJobsRunAndAreRecorded:
    def test_posted_job_runs_and_its_picks_are_recorded(self, srv: Server) -> None:
        srv.run_cell()
        r = srv.post("/jobs", {"produce": "any", "holder": "h1", "count": 1, "external_ref": "mes-42"}, MES)
        assert r.status_code == 201, r.text
        job = r.json()
        assert job["status"] == "queued" and job["external_ref"] == "mes-42"
        assert r.headers["location"] == f"/jobs/{job['id']}"
        done = srv.wait_job(job["id"])
        why = (done["reason"], [(p["outcome"], p["reason"]) for p in done["picks"]])
        assert done["status"] == "succeeded", why
        assert done["succeeded"] == 1 and done["remaining"] == 0
        assert [p["outcome"] for p in done["picks"]] == ["success"]
        pick = done["picks"][0]
        assert pick["score"]["holder"] == "h1" and pick["cycle_s"] > 0
        cell = srv.get("/cell").json()
        assert cell["counters"]["processed"] == 1 and cell["counters"]["succeeded"] == 1
        metrics = srv.get("/metrics").text
        assert 'rog_cell_picks_total{outcome="success"} 1.0' in metrics
        assert "rog_cell_cycle_seconds_count 1.0" in metrics
        listed = srv.get("/jobs", params={"status": "succeeded"}).json()
        assert listed["count"] == 1 and listed["data"][0]["id"] == job["id"]
        assert srv.get("/jobs", params={"status": "queued"}).json()["count"] == 0

    def test_idempotent_retry_returns_the_same_job(self, srv: Server) -> None:
        body = {"produce": "tomato", "holder": "h2", "count": 3}
        key = {"Idempotency-Key": "order-7781"}
        first = srv.post("/jobs", body, MES, headers=key)
        again = srv.post("/jobs", body, MES, headers=key)
        assert first.status_code == 201 and again.status_code == 200
        assert again.json()["id"] == first.json()["id"]
        other = srv.post("/jobs", {**body, "count": 4}, MES, headers=key)
        assert other.status_code == 422
        assert other.headers["content-type"].startswith("application/problem+json")
        assert other.json()["field"] == "Idempotency-Key"
        assert srv.get("/jobs").json()["count"] == 1

    def test_listing_filters_and_pages(self, srv: Server) -> None:
        for i in range(5):
            srv.post("/jobs", {"produce": "onion" if i % 2 else "tomato", "holder": "h1", "count": 1}, MES)
        onions = srv.get("/jobs", params={"produce": "onion"}).json()
        assert onions["count"] == 2 and all(j["produce"] == "onion" for j in onions["data"])
        page = srv.get("/jobs", params={"limit": 2, "offset": 2}).json()
        assert page["count"] == 5 and len(page["data"]) == 2

    def test_unknown_holder_and_missing_job(self, srv: Server) -> None:
        r = srv.post("/jobs", {"produce": "any", "holder": "nope", "count": 1}, MES)
        assert r.status_code == 422 and r.json()["field"] == "holder"
        assert srv.get("/jobs/doesnotexist").status_code == 404
        assert srv.post("/jobs/doesnotexist/cancel", token=MES).status_code == 404

    def test_cancel_mid_job_stops_the_robot_then_sets_the_produce_down(
        self, start_server: Callable[..., Server]
    ) -> None:
        srv = start_server(ROG_CELL_ROBOT__TIME_SCALE="5")
        srv.run_cell()
        job = srv.post("/jobs", {"produce": "any", "holder": "h1", "count": 1}, MES).json()
        carrying = {"lift", "reorient", "transfer"}  # the gripper holds the produce
        wait_for(
            lambda: srv.get("/cell").json()["phase"] in carrying and srv.get("/robot").json()["moving"], 30
        )
        controller = srv.service().cell.controller
        r = srv.post(f"/jobs/{job['id']}/cancel", token=MES)
        assert r.status_code == 200 and r.json()["status"] == "cancelled"
        assert srv.get("/cell").json()["job_id"] is None
        # The cancelled job's produce is set down on the table spot by planned motions; then the
        # arm waits at the observation pose for the next job.
        observe = srv.service().cell.planner.q_observe
        wait_for(
            lambda: (
                not controller.holding_produce
                and np.allclose(srv.get("/robot").json()["joints_rad"], observe, atol=1e-6)
                and not srv.get("/robot").json()["moving"]
            ),
            30,
        )
        q0 = srv.get("/robot").json()["joints_rad"]
        time.sleep(0.3)
        assert srv.get("/robot").json()["joints_rad"] == q0  # nothing moves by itself
        picks = srv.get(f"/jobs/{job['id']}").json()["picks"]
        assert [p["outcome"] for p in picks] == ["interrupted"] and "table" in picks[0]["reason"]
        again = srv.post(f"/jobs/{job['id']}/cancel", token=MES)
        assert again.status_code == 409


# -- cell, auth, errors ----------------------------------------------------------------------


class TestCellCommandsAndRefusals:
    def test_refused_command_names_state_and_allowed(self, srv: Server) -> None:
        r = srv.command("start")
        assert r.status_code == 409
        body = r.json()
        assert body["state"] == "Stopped" and body["allowed"] == ["reset", "abort"]
        assert srv.command("reset").status_code == 200
        assert srv.wait_state("Idle")["allowed"] == ["start", "stop", "abort"]

    def test_manual_motion_refused_while_the_cell_executes(self, srv: Server) -> None:
        srv.run_cell()
        r = srv.post("/robot/jog", {"kind": "joint", "joint": 1, "delta_rad": 0.05})
        assert r.status_code == 409 and r.json()["state"] == "Execute"
        assert srv.post("/holders/hx/teach", {}).status_code == 409


class TestAuth:
    def test_tokens_and_roles(self, srv: Server) -> None:
        assert srv.http.get(f"{API}/cell").status_code == 401
        assert srv.http.get(f"{API}/cell").headers["www-authenticate"] == "Bearer"
        assert srv.get("/cell", token="not-a-token-at-all-xxxx").status_code == 401
        assert srv.get("/cell", token=VIEWER).status_code == 200
        job = {"produce": "any", "holder": "h1", "count": 1}
        assert srv.post("/jobs", job, VIEWER).status_code == 403
        assert srv.post("/jobs", job, OPERATOR).status_code == 403
        assert srv.post("/cell/commands", {"command": "reset"}, MES).status_code == 403
        assert (
            srv.post("/robot/jog", {"kind": "joint", "joint": 1, "delta_rad": 0.01}, VIEWER).status_code
            == 403
        )
        assert srv.http.get(f"{API}/health").status_code == 200

    def test_websockets_need_a_token(self, srv: Server) -> None:
        async def go() -> None:
            with pytest.raises(websockets.InvalidStatus):
                async with websockets.connect(f"{srv.ws_url}/ws/status"):
                    pass
            async with websockets.connect(f"{srv.ws_url}/ws/status", additional_headers=auth(VIEWER)) as ws:
                assert json.loads(await ws.recv())["type"] == "status"

        asyncio.run(go())


class TestBadInputIsA4xx:
    def test_nan_unknown_fields_malformed_and_oversized(self, srv: Server) -> None:
        headers = {**auth(MES), "Content-Type": "application/json"}
        url = f"{API}/jobs"
        nan = srv.http.post(
            url, content=b'{"produce":"any","holder":"h1","count":1,"priority":NaN}', headers=headers
        )
        assert nan.status_code == 422 and nan.json()["field"] == "priority"
        extra = srv.post("/jobs", {"produce": "any", "holder": "h1", "count": 1, "colour": "red"}, MES)
        assert extra.status_code == 422 and extra.json()["field"] == "colour"
        broken = srv.http.post(url, content=b'{"produce": "any", ', headers=headers)
        assert broken.status_code in (400, 422)
        big = srv.http.post(url, content=b'{"x": "' + b"a" * 200_000 + b'"}', headers=headers)
        assert big.status_code == 413
        pose = {"kind": "xyz_rpy", "position_m": [0.1, -0.4, float("inf")], "rpy_deg": [180, 0, 0]}
        inf = srv.http.put(
            f"{API}/holders/h9",
            content=json.dumps({"flange_pose": pose}).encode(),
            headers={**auth(OPERATOR), "Content-Type": "application/json"},
        )
        assert inf.status_code == 422 and inf.json()["field"].startswith("flange_pose")
        for r in (nan, extra, big, inf):
            assert r.headers["content-type"].startswith("application/problem+json")

    def test_holder_pose_is_validated_against_workspace_and_ik(self, srv: Server) -> None:
        far = {"flange_pose": {"kind": "xyz_rpy", "position_m": [2.0, 0.0, 0.3], "rpy_deg": [180, 0, 0]}}
        r = srv.http.put(f"{API}/holders/h9", json=far, headers=auth(OPERATOR))
        assert r.status_code == 422 and r.json()["field"] == "flange_pose"
        ok = {
            "flange_pose": {"kind": "quat", "position_m": [0.1, -0.4, 0.21], "quaternion_wxyz": [0, 1, 0, 0]}
        }
        r = srv.http.put(f"{API}/holders/h9", json=ok, headers=auth(OPERATOR))
        assert r.status_code == 200, r.text
        assert r.json()["source"] == "explicit" and r.json()["joints_rad"] is None
        assert np.allclose(r.json()["flange_pose"]["position_m"], [0.1, -0.4, 0.21])
        srv.post("/jobs", {"produce": "any", "holder": "h9", "count": 1}, MES)
        assert srv.http.delete(f"{API}/holders/h9", headers=auth(OPERATOR)).status_code == 409
        assert srv.http.delete(f"{API}/holders/h2", headers=auth(OPERATOR)).status_code == 204
        assert srv.get("/holders/h2").status_code == 404


# -- teaching --------------------------------------------------------------------------------


class TestTeachAfterJogging:
    def test_teach_a_holder_after_jogging_and_place_into_it(self, srv: Server) -> None:
        move = {
            "kind": "flange_pose",
            "flange_pose": {"kind": "xyz_rpy", "position_m": [0.10, -0.40, 0.24], "rpy_deg": [180, 0, 0]},
            "speed_pct": 25,
        }
        r = srv.post("/robot/move", move)
        assert r.status_code == 200 and r.json()["completed"], r.text
        r = srv.post("/robot/jog", {"kind": "cartesian", "axis": "z", "delta": -0.03, "speed_pct": 25})
        assert r.status_code == 200 and r.json()["completed"], r.text
        assert np.allclose(r.json()["flange_pose"]["position_m"], [0.10, -0.40, 0.21], atol=1e-4)
        too_far = srv.post("/robot/jog", {"kind": "cartesian", "axis": "x", "delta": 0.5})
        assert too_far.status_code == 422 and too_far.json()["field"] == "delta"
        too_fast = srv.post("/robot/jog", {"kind": "joint", "joint": 6, "delta_rad": 0.1, "speed_pct": 90})
        assert too_fast.status_code == 422 and too_fast.json()["field"] == "speed_pct"

        robot = srv.get("/robot").json()
        taught = srv.post("/holders/h3/teach", {"radius_m": 0.03})
        assert taught.status_code == 200, taught.text
        h3 = taught.json()
        assert h3["source"] == "taught" and h3["joints_rad"] == robot["joints_rad"]
        model = load_fr5_model()
        T = fk_flange(model, np.asarray(h3["joints_rad"]))
        assert np.allclose(np.asarray(h3["flange_pose"]["matrix_rows"]), T, atol=1e-9)

        srv.run_cell()
        job = srv.post("/jobs", {"produce": "any", "holder": "h3", "count": 1}, MES).json()
        done = srv.wait_job(job["id"])
        assert done["status"] == "succeeded", done
        assert done["picks"][-1]["score"]["holder"] == "h3"
        assert done["picks"][-1]["score"]["success"] is True


# -- streams ---------------------------------------------------------------------------------


class TestStreams:
    def test_status_stream_rate_and_content(self, start_server: Callable[..., Server]) -> None:
        srv = start_server(ROG_CELL_SERVER__STATUS_RATE_HZ="50")

        async def go() -> list[dict[str, Any]]:
            async with websockets.connect(f"{srv.ws_url}/ws/status", additional_headers=auth(VIEWER)) as ws:
                await ws.recv()
                messages = []
                t0 = time.monotonic()
                while time.monotonic() - t0 < 1.0:
                    messages.append(json.loads(await ws.recv()))
                return messages

        messages = asyncio.run(go())
        assert 35 <= len(messages) <= 60, len(messages)
        seqs = [m["seq"] for m in messages]
        assert seqs == sorted(seqs)
        m = messages[-1]
        assert m["state"] == "Stopped" and m["phase"] is None and len(m["joints_rad"]) == 6
        assert m["dropped"] == 0 and m["moving"] is False
        assert wait_for(lambda: srv.service().status.client_count == 0, 5.0) is not None

    def test_events_replay_after_reconnect(self, srv: Server) -> None:
        async def read(after_seq: int | None, n: int) -> list[dict[str, Any]]:
            query = f"?after_seq={after_seq}" if after_seq is not None else ""
            async with websockets.connect(
                f"{srv.ws_url}/ws/events{query}", additional_headers=auth(VIEWER)
            ) as ws:
                return [json.loads(await asyncio.wait_for(ws.recv(), 5.0)) for _ in range(n)]

        first = asyncio.run(read(0, 2))
        assert [e["seq"] for e in first] == [1, 2]
        last = first[-1]["seq"]
        srv.command("reset")
        srv.wait_state("Idle")
        srv.post("/jobs", {"produce": "any", "holder": "h1", "count": 1}, MES)
        missed = asyncio.run(read(last, 3))
        seqs = [e["seq"] for e in missed]
        assert seqs == list(range(last + 1, last + 4))
        states = [e["data"].get("state") for e in missed if e["kind"] == "state"]
        assert states[:2] == ["Resetting", "Idle"]
        assert any(e["kind"] == "job" and e["data"]["status"] == "queued" for e in missed)
        rest = srv.get("/events", params={"after_seq": last}).json()
        assert [e["seq"] for e in rest["data"]] == seqs


class TestStartupSafety:
    def test_non_loopback_bind_needs_configured_tokens(self, tmp_path: Path) -> None:
        from rog_cell.cell.errors import ConfigError
        from rog_cell.server.auth import check_safe_to_start, ensure_token_file, load_tokens

        bare = load_config(env={"ROG_CELL_AUTH__TOKEN_FILE": str(tmp_path / "t" / "tokens.json")})
        with pytest.raises(ConfigError, match="not loopback"):
            check_safe_to_start(bare, "0.0.0.0")
        check_safe_to_start(bare, "127.0.0.1")
        check_safe_to_start(make_config(tmp_path), "0.0.0.0")
        found = ensure_token_file(bare)
        assert found is not None and found[1] is True
        path = found[0]
        assert path.stat().st_mode & 0o777 == 0o600
        tokens = json.loads(path.read_text())
        assert set(tokens) == {"mes", "operator", "viewer"}
        assert ensure_token_file(bare) == (path, False)
        registry = load_tokens(bare)
        assert registry.authenticate(tokens["operator"]).role.value == "operator"
        assert registry.authenticate("x" * 30) is None


# -- hardening: auth first, strict bodies, edges -----------------------------------------------


class TestAuthComesFirstAndEdgesAreTight:
    def test_no_token_is_401_whatever_the_body_and_a_wrong_role_403(self, srv: Server) -> None:
        url = f"{API}/jobs"
        broken = {"Content-Type": "application/json"}
        r = srv.http.post(url, content=b'{"produce": "any", ', headers=broken)
        assert r.status_code == 401 and r.json()["field"] == "Authorization"
        r = srv.http.post(url, content=b'{"produce": "any", ', headers={**broken, **auth(VIEWER)})
        assert r.status_code == 403
        r = srv.http.post(url, content=b'{"produce": "any", ', headers={**broken, **auth(MES)})
        assert r.status_code in (400, 422)

    def test_405_names_every_method_of_the_path(self, srv: Server) -> None:
        r = srv.http.patch(f"{API}/holders/h1", headers=auth(OPERATOR), json={})
        assert r.status_code == 405
        assert r.headers["allow"] == "DELETE, GET, PUT"
        r = srv.http.delete(f"{API}/jobs", headers=auth(MES))
        assert r.status_code == 405 and r.headers["allow"] == "GET, POST"

    def test_angles_are_bounded_and_calibration_bodies_strict(self, srv: Server) -> None:
        pose = {"kind": "xyz_rpy", "position_m": [0.1, -0.4, 0.21], "rpy_deg": [1e308, 0, 0]}
        r = srv.http.put(f"{API}/holders/h9", json={"flange_pose": pose}, headers=auth(OPERATOR))
        assert r.status_code == 422 and r.json()["field"] == "flange_pose.xyz_rpy.rpy_deg.0"
        assert srv.get("/holders/h9").status_code == 404  # nothing stored
        r = srv.post("/calibration/sessions", {"squares_x": 7, "colour": "red"})
        assert r.status_code == 422 and r.json()["field"] == "colour"

    def test_a_server_error_carries_no_internal_text(self, srv: Server) -> None:
        async def broken(**_: Any) -> Any:
            raise RuntimeError("secret internal detail /var/lib/x")

        srv.service().jobs.list = broken
        r = srv.get("/jobs", headers={"X-Request-ID": "req-42"})
        assert r.status_code == 500 and r.headers["x-request-id"] == "req-42"
        body = r.json()
        assert "secret" not in r.text and "RuntimeError" not in r.text
        assert body["request_id"] == "req-42" and "req-42" in body["detail"]

    def test_the_bounded_queue_answers_429_with_retry_after(
        self, start_server: Callable[..., Server]
    ) -> None:
        srv = start_server(ROG_CELL_SERVER__MAX_QUEUED_JOBS="2")
        job = {"produce": "any", "holder": "h1", "count": 1}
        assert [srv.post("/jobs", job, MES).status_code for _ in range(2)] == [201, 201]
        r = srv.post("/jobs", job, MES)
        assert r.status_code == 429 and int(r.headers["retry-after"]) > 0
        assert r.json()["reason"] == "queue_full"
        assert srv.get("/jobs").json()["count"] == 2

    def test_a_holder_is_not_edited_while_the_running_job_places_into_it(self, srv: Server) -> None:
        srv.run_cell()
        job = srv.post("/jobs", {"produce": "any", "holder": "h2", "count": 3}, MES).json()
        wait_for(lambda: srv.get(f"/jobs/{job['id']}").json()["status"] == "running", 20)
        pose = {"kind": "xyz_rpy", "position_m": [0.4, -0.37, 0.21], "rpy_deg": [180, 0, 0]}
        r = srv.http.put(f"{API}/holders/h2", json={"flange_pose": pose}, headers=auth(OPERATOR))
        assert r.status_code == 409 and r.json()["reason"] == "holder_in_use"
        assert srv.http.delete(f"{API}/holders/h2", headers=auth(OPERATOR)).status_code == 409
        pose["position_m"] = [0.3, -0.37, 0.21]
        r = srv.http.put(f"{API}/holders/h1", json={"flange_pose": pose}, headers=auth(OPERATOR))
        assert r.status_code == 200, r.text  # another holder may change


class TestHealth:
    def test_live_stays_up_through_an_e_stop_and_ready_says_why_not(self, srv: Server) -> None:
        live = srv.http.get(f"{API}/health/live")
        assert live.status_code == 200 and live.json()["status"] == "alive"
        ready = wait_for(lambda: (r := srv.http.get(f"{API}/health/ready")).status_code == 200 and r, 10)
        body = ready.json()
        assert body["status"] == "ok"
        assert set(body["checks"]) >= {"database", "robot_link", "state_stream", "robot", "cell_task", "loop"}
        assert body["checks"]["loop"]["details"]["samples"] > 0
        srv.service().cell.robot.inject_fault("protective_stop")  # the e-stop of the simulated arm
        ready = srv.http.get(f"{API}/health/ready")
        assert ready.status_code == 503 and ready.json()["status"] == "degraded"
        checks = ready.json()["checks"]
        assert checks["robot"]["ok"] is False and "protective stop" in checks["robot"]["details"]["fault"]
        assert checks["database"]["ok"] is True
        assert srv.http.get(f"{API}/health/live").status_code == 200
        assert srv.http.get(f"{API}/health").json()["status"] == "ok"

    def test_a_dead_cell_task_is_aborted_restarted_and_reported(self, srv: Server) -> None:
        controller = srv.service().cell.controller

        async def _boom() -> None:
            raise RuntimeError("the unexpected")

        loop = srv.service().status._task.get_loop()  # the server's loop

        def kill_task() -> None:
            controller._task.cancel()  # the supervisor ignores a cancellation...
            controller._spawn_run = controller._spawn_run  # (unchanged)
            task = loop.create_task(_boom())
            controller._task = task
            task.add_done_callback(controller._run_ended)

        loop.call_soon_threadsafe(kill_task)
        cell = wait_for(lambda: (c := srv.get("/cell").json())["state"] == "Aborted" and c, 10)
        assert "the unexpected" in cell["reason"]
        ready = srv.http.get(f"{API}/health/ready").json()
        assert ready["checks"]["cell_task"]["ok"] is False
        assert ready["checks"]["cell_task"]["details"]["alive"] is True  # restarted
        assert srv.command("clear").status_code == 200
        srv.wait_state("Stopped")


class TestBrowserSessions:
    def test_cookie_session_opens_the_scene_and_the_streams_but_never_a_url_token(self, srv: Server) -> None:
        assert srv.http.get("/viser/").status_code == 401
        r = srv.post("/auth/session", token=VIEWER)
        assert r.status_code == 201
        cookie = r.headers["set-cookie"]
        assert "HttpOnly" in cookie and "SameSite=strict" in cookie and "Path=/" in cookie
        sid = r.cookies["rogcell_session"]
        assert VIEWER not in cookie
        page = srv.http.get("/viser/", cookies={"rogcell_session": sid})
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        jar = {"Cookie": f"rogcell_session={sid}"}
        origin = {"Origin": srv.url}

        async def go() -> None:
            async with websockets.connect(
                f"{srv.ws_url}/ws/status", additional_headers={**jar, **origin}
            ) as ws:
                assert json.loads(await ws.recv())["type"] == "status"
            for refused in (
                {"url": f"{srv.ws_url}/ws/status?token={VIEWER}", "headers": {}},
                {"url": f"{srv.ws_url}/ws/status", "headers": {**jar, "Origin": "http://evil.example"}},
                {"url": f"{srv.ws_url}/ws/status", "headers": {"Cookie": "rogcell_session=forged"}},
            ):
                with pytest.raises(websockets.InvalidStatus):
                    async with websockets.connect(refused["url"], additional_headers=refused["headers"]):
                        pass

        asyncio.run(go())
        assert (
            srv.http.delete(
                f"{API}/auth/session", headers=auth(VIEWER), cookies={"rogcell_session": sid}
            ).status_code
            == 204
        )
        assert srv.http.get("/viser/", cookies={"rogcell_session": sid}).status_code == 401

    def test_unknown_hosts_and_oversized_or_nested_messages_are_refused(self, srv: Server) -> None:
        r = srv.http.get(f"{API}/health", headers={"Host": "rebound.example.com"})
        assert r.status_code == 400 and r.json()["field"] == "Host"

        async def go() -> tuple[int | None, int | None]:
            async with websockets.connect(f"{srv.ws_url}/ws/status", additional_headers=auth(VIEWER)) as ws:
                await ws.recv()
                await ws.send("x" * 200_000)
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    while True:
                        await asyncio.wait_for(ws.recv(), 5.0)
                big = closed.value.rcvd.code if closed.value.rcvd else None
            async with websockets.connect(f"{srv.ws_url}/ws/events", additional_headers=auth(VIEWER)) as ws:
                await ws.send("[" * 100_000 + "]" * 100_000)
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    while True:
                        await asyncio.wait_for(ws.recv(), 5.0)
                nested = closed.value.rcvd.code if closed.value.rcvd else None
            return big, nested

        async def bounded() -> tuple[int | None, int | None]:
            async with asyncio.timeout(30.0):  # a socket the server never closes fails, not hangs
                return await go()

        big, nested = asyncio.run(bounded())
        assert big == 1009 and nested == 1009
        assert srv.http.get(f"{API}/health/live").status_code == 200
