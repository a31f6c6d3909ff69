"""The dashboard and the 3-D page in a real browser: Playwright driving Debian's Chromium.

Each test runs the real service (uvicorn on a free loopback port, simulated cell time-scaled,
clouds shrunk for SwiftShader) and one headless Chromium per module (Debian's, started with the
flags below so that it makes no network calls of its own).
Screenshots are kept under ``test-artifacts/``. Skipped only when no Chromium binary is found.
"""

from __future__ import annotations

import re
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest

from rog_cell.cell.config import CellConfig, load_config
from rog_cell.web.local_server import free_port, local_server
from rog_cell.web.scene import WAYPOINTS, SceneNames

playwright_sync = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed")
expect = playwright_sync.expect

MES = "mes-token-0123456789abcdef"
OPERATOR = "operator-token-0123456789ab"
VIEWER = "viewer-token-0123456789abcd"
API = "/api/v1"
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_binary() -> str | None:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and Path(candidate).exists():
            return candidate
    return None


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    path = chromium_binary()
    if path is None:
        pytest.skip("no Chromium binary (/usr/bin/chromium); `make test` installs it with apt")
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=path, headless=True, args=CHROMIUM_FLAGS)  # fresh profile
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    pg = context.new_page()
    pg.set_default_timeout(20_000)
    try:
        yield pg
    finally:
        context.close()


def make_config(tmp_path: Path, **env: str) -> CellConfig:
    base = {
        "ROG_CELL_ROBOT__TIME_SCALE": "20",
        "ROG_CELL_PERCEPTION__SEGMENTER__BACKEND": "truth",
        "ROG_CELL_SIM__WORLD": "kinematic",
        "ROG_CELL_DATABASE__PATH": str(tmp_path / "cell.db"),
        "ROG_CELL_AUTH__TOKEN_FILE": str(tmp_path / "tokens.json"),
        "ROG_CELL_AUTH__MES_TOKENS": f"[{MES}]",
        "ROG_CELL_AUTH__OPERATOR_TOKENS": f"[{OPERATOR}]",
        "ROG_CELL_AUTH__VIEWER_TOKENS": f"[{VIEWER}]",
        "ROG_CELL_SERVER__LOG_LEVEL": "warning",
        "ROG_CELL_VIEWER__MAX_CLOUD_POINTS": "2000",
    }
    return load_config(env={**base, **env})


def api(url: str, method: str, path: str, token: str, body: Any = None) -> httpx.Response:
    return httpx.request(
        method, f"{url}{API}{path}", json=body, headers={"Authorization": f"Bearer {token}"}, timeout=10
    )


def wait_for(predicate: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {timeout_s} s")


def log_in(pg: Any, token: str, role: str) -> None:
    pg.fill("#token", token)
    pg.click("#login-button")
    expect(pg.locator(f'#roles li[data-role="{role}"]')).to_have_text(f"Logged in as {role}")


def screenshot(pg: Any, name: str) -> np.ndarray:
    """A PNG of the page via CDP (fast on SwiftShader), kept under ``test-artifacts/``."""
    import base64

    cdp = pg.context.new_cdp_session(pg)
    data = base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"])
    cdp.detach()
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / name).write_bytes(data)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    return img


def test_dashboard_logs_in_runs_a_job_and_teaches_a_holder(tmp_path: Path, page: Any) -> None:
    with local_server(make_config(tmp_path)) as srv:
        page.goto(srv.url + "/")
        expect(page.locator("#app")).to_be_hidden()
        log_in(page, OPERATOR, "operator")
        expect(page.locator("#job-submit")).to_be_disabled()  # jobs need the MES role
        log_in(page, MES, "mes")
        expect(page.locator("#conn")).to_have_text("Live")
        expect(page.locator("#cell-state")).to_have_text("Stopped")
        expect(page.locator("#scene-frame")).to_have_attribute("src", "/viser/?hideViserLogo")

        # A change made elsewhere (another client) shows up live.
        assert api(srv.url, "POST", "/cell/commands", OPERATOR, {"command": "reset"}).status_code == 200
        expect(page.locator("#cell-state")).to_have_text("Idle")
        expect(page.locator('#commands button[data-command="reset"]')).to_be_hidden()
        page.click('#commands button[data-command="start"]')
        expect(page.locator("#cell-state")).to_have_text("Execute")

        # A job from the form, watched to completion, with its pick.
        page.select_option("#job-holder", "h1")
        page.fill("#job-count", "1")
        page.click("#job-submit")
        expect(page.locator("#message")).to_contain_text("queued")
        row = page.locator("#job-table tbody tr").first
        expect(row).to_have_attribute("data-status", "succeeded", timeout=60_000)
        job_id = row.get_attribute("data-job")
        job = api(srv.url, "GET", f"/jobs/{job_id}", VIEWER).json()
        assert job["status"] == "succeeded" and job["succeeded"] == 1
        pick = page.locator(f'#pick-table tbody tr[data-job="{job_id}"]').first
        expect(pick).to_have_attribute("data-outcome", "success")
        err = job["picks"][-1]["truth"]["normal_err_deg"]
        expect(pick.locator(".normal-err")).to_have_text(f"{err:.1f}°")
        expect(pick.locator(".phases")).to_contain_text("observe")
        expect(page.locator("#cell-counters")).to_have_text("1 ok / 1 processed")

        # The embedded 3-D scene loads (lazily, once scrolled near): let it finish first, so that
        # its many asset requests do not queue the teach request behind them.
        page.locator("#scene-frame").scroll_into_view_if_needed()
        expect(page.frame_locator("#scene-frame").locator("canvas").first).to_be_visible(timeout=30_000)

        # Teach a holder once the cell is stopped.
        page.click('#commands button[data-command="stop"]')
        expect(page.locator("#cell-state")).to_have_text("Stopped")
        page.click('#holder-table tr[data-holder="h2"] button.teach')
        expect(page.locator("#message")).to_contain_text("Holder h2 taught at")
        expect(page.locator('#holder-table tr[data-holder="h2"] .holder-source')).to_have_text("taught")
        stored = srv.service.holders.get("h2")
        q_now = np.asarray(srv.service.cell.robot.state().q)
        assert stored.source == "taught" and np.allclose(stored.joints_rad, q_now)
        screenshot(page, "dashboard.png")


def test_dashboard_explains_refusals_and_reconnects_after_a_restart(tmp_path: Path, page: Any) -> None:
    cfg = make_config(tmp_path)
    port = free_port()
    with local_server(cfg, port) as srv:
        page.goto(srv.url + "/")
        log_in(page, OPERATOR, "operator")
        expect(page.locator("#conn")).to_have_text("Live")
        page.evaluate("window.rogcell.sendCommand('start')")  # a stale button: refused by the cell
        message = page.locator("#message")
        expect(message).to_contain_text("Refused (state Stopped)")
        expect(message).to_contain_text("Allowed now: reset, abort")
        expect(message).to_have_class(re.compile("message-error"))
        page.fill("#teach-id", "h9")
        page.click("#teach-new")
        expect(message).to_contain_text("h9")
        log_in(page, VIEWER, "viewer")
        # A log-in restarts the streams: the page is not "Live" until the new ones are open.
        expect(page.locator("#conn")).to_have_text("Live")
        last = srv.service.events.last_seq
        wait_for(lambda: page.evaluate("window.rogcell.state.lastSeq") == last, 10, "events seen")
        seq_before = last
    expect(page.locator("#conn")).to_contain_text("Connection lost", timeout=10_000)
    expect(page.locator("#conn")).to_contain_text("reconnecting in")
    with local_server(cfg, port) as srv:
        expect(page.locator("#conn")).to_have_text("Live", timeout=30_000)
        assert api(srv.url, "POST", "/cell/commands", OPERATOR, {"command": "reset"}).status_code == 200
        expect(page.locator("#cell-state")).to_have_text("Idle")
        last = srv.service.events.last_seq
        wait_for(lambda: page.evaluate("window.rogcell.state.lastSeq") >= last, 10, "events caught up")
        seqs = page.evaluate("window.rogcell.state.seqs")
        # Resumed with after_seq: nothing lost across the restart (the old service's "stopped"
        # event and the new one's "started" were replayed), nothing repeated.
        after = [s for s in seqs if s > seq_before]
        assert after == list(range(seq_before + 1, last + 1))


def test_a_log_in_while_the_service_is_down_retries_until_it_is_back(tmp_path: Path, page: Any) -> None:
    # A log-in restarts the page's streams; one that finds the service gone (it restarted in
    # between) keeps trying rather than leaving the page without streams.
    cfg = make_config(tmp_path)
    port = free_port()
    with local_server(cfg, port) as srv:
        page.goto(srv.url + "/")
        log_in(page, VIEWER, "viewer")
        expect(page.locator("#conn")).to_have_text("Live")
    expect(page.locator("#conn")).to_contain_text("Connection lost", timeout=10_000)
    page.evaluate("window.rogcell.start()")  # what a log-in does once the token is known
    conn = page.locator("#conn")
    expect(conn).to_contain_text("Not connected: the service is not reachable")
    expect(conn).to_contain_text("retrying in")
    assert page.evaluate("Object.keys(window.rogcell.state.streams).length") == 0
    with local_server(cfg, port) as srv:
        expect(conn).to_have_text("Live", timeout=30_000)
        expect(page.locator("#cell-state")).to_have_text("Stopped")
        # One status stream, not one per try.
        time.sleep(1.0)
        assert srv.service.status.client_count == 1


def test_scene_page_shows_the_cloud_normal_and_waypoints(tmp_path: Path, page: Any) -> None:
    # Slower than the other tests' simulated time, so the executed path (sampled at the viewer's
    # robot rate of wall time) has enough samples to compare with the plan. No second look from
    # wp1: a replan there would leave the approach already flown off the plan that is drawn.
    cfg = make_config(
        tmp_path, ROG_CELL_ROBOT__TIME_SCALE="5", ROG_CELL_PLANNING__CLOSED_LOOP__RELOOK="false"
    )
    with local_server(cfg) as srv:
        for command in ("reset", "start"):
            assert api(srv.url, "POST", "/cell/commands", OPERATOR, {"command": command}).status_code == 200
            time.sleep(0.3)
        job = api(srv.url, "POST", "/jobs", MES, {"produce": "any", "holder": "h1", "count": 1}).json()
        wait_for(
            lambda: api(srv.url, "GET", f"/jobs/{job['id']}", VIEWER).json()["status"] == "succeeded",
            60,
            "job succeeded",
        )
        scene = srv.scene
        wait_for(scene.caught_up, 5, "scene caught up")

        # The 3-D page needs a session: a browser that has not logged in gets a 401.
        page.goto(srv.url + "/")
        log_in(page, VIEWER, "viewer")
        page.goto(srv.url + "/viser/?hideViserLogo")
        page.wait_for_selector("canvas", state="visible")
        expect(page.get_by_text("Connected").first).to_be_visible()
        expect(page.get_by_text("State:").first).to_be_visible()
        expect(page.locator("body")).to_contain_text("Execute")
        wait_for(lambda: scene.panel.client_count == 1, 5, "browser registered with the scene")

        # What the browser was sent: the cloud, the normal arrow and the waypoint frames.
        h = scene.handles
        assert h[SceneNames.CLOUD].visible and 100 < h[SceneNames.CLOUD].points.shape[0] <= 2000
        assert h[SceneNames.NORMAL].visible and h[SceneNames.NORMAL_TRUTH].visible
        first = [wp for wp in WAYPOINTS if not wp.endswith("_2")]
        assert all(h[SceneNames.waypoint(wp)].visible for wp in first)
        # The second grasp's waypoints show together, and only when the pick went through a cradle.
        second = {h[SceneNames.waypoint(wp)].visible for wp in WAYPOINTS if wp.endswith("_2")}
        assert len(second) == 1
        assert h[SceneNames.PATH].visible
        # The chosen produce's body and root points in two colours, the executed path beside the plan.
        body, root = h[SceneNames.BODY_POINTS], h[SceneNames.ROOT_POINTS]
        assert body.visible and body.points.shape[0] > 50
        assert tuple(body.colors[0]) != tuple(root.colors[0])
        executed, planned = h[SceneNames.EXECUTED_PATH], h[SceneNames.PATH]
        assert executed.visible and executed.points.shape[0] >= 10
        p_exec = executed.points[:, 0, :].astype(np.float64)  # (N, 3): each segment's start
        a, b = planned.points[:, 0, :].astype(np.float64), planned.points[:, 1, :].astype(np.float64)
        ab = b - a
        t = np.clip(
            np.einsum("nmk,mk->nm", p_exec[:, None, :] - a[None], ab) / np.maximum((ab**2).sum(1), 1e-12),
            0,
            1,
        )
        gaps = np.linalg.norm(p_exec[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2).min(axis=1)
        assert np.median(gaps) < 0.01, f"the executed path is {np.median(gaps) * 1000:.0f} mm off the plan"

        # Framed on the table and the holders: the 8 cm normal arrow is large on an 800 px view.
        cam = scene.server.initial_camera
        distance = float(np.linalg.norm(np.asarray(cam.position) - np.asarray(cam.look_at)))
        f_px = 400.0 / np.tan(float(cam.fov) / 2.0)
        assert 0.08 * f_px / distance > 40.0, f"camera {distance:.2f} m away"
        table = srv.service.config.planning.table
        assert np.linalg.norm(np.asarray(cam.look_at)[:2] - np.asarray(table.center_m)) < 0.3

        time.sleep(2.0)  # SwiftShader draws ~3 frames per second
        img = screenshot(page, "scene.png")
        view = img[160:780, 330:930]  # the 3-D view, clear of the software-WebGL toast and the panel
        assert view.std() > 15.0, "the 3-D view looks blank"
        colours = np.unique((view // 16).reshape(-1, 3), axis=0)
        assert len(colours) > 40, f"only {len(colours)} colour bins in the 3-D view"

        # The side panel's commands need an operator token.
        stop = page.get_by_role("button", name="Stop", exact=True)
        expect(stop).to_be_disabled()
        token = page.locator("xpath=//*[normalize-space(text())='Token']/following::input[1]")
        token.fill(VIEWER)
        page.get_by_role("button", name="Unlock").click()
        expect(page.locator("body")).to_contain_text("Role 'viewer' is read-only")
        expect(stop).to_be_disabled()
        token.fill(OPERATOR)
        page.get_by_role("button", name="Unlock").click()
        expect(page.locator("body")).to_contain_text("commands unlocked")
        expect(stop).to_be_enabled()
        stop.click()
        wait_for(lambda: srv.service.cell.controller.state.value == "Stopped", 10, "stopped from the panel")
        expect(page.get_by_text("State: Stopped").first).to_be_visible()


def run_one_pick(url: str) -> dict[str, Any]:
    for command, state in (("reset", "Idle"), ("start", "Execute")):
        assert api(url, "POST", "/cell/commands", OPERATOR, {"command": command}).status_code == 200
        wait_for(lambda s=state: api(url, "GET", "/cell", VIEWER).json()["state"] == s, 10, state)
    job = api(url, "POST", "/jobs", MES, {"produce": "any", "holder": "h1", "count": 1}).json()
    return wait_for(
        lambda: (j := api(url, "GET", f"/jobs/{job['id']}", VIEWER).json())["status"] == "succeeded" and j,
        60,
        "job succeeded",
    )


def colour_pixels(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 40) -> int:
    return int(np.all(np.abs(img.astype(int) - np.array(bgr)) <= tol, axis=2).sum())


def test_dashboard_shows_the_annotated_frame_a_readable_pick_table_and_charts(
    tmp_path: Path, page: Any
) -> None:
    from rog_cell.web.observation import BODY_BGR, GRASP_BGR, NORMAL_BGR

    with local_server(make_config(tmp_path, ROG_CELL_VIEWER__ENABLED="false")) as srv:
        assert api(srv.url, "GET", "/cell/observation", VIEWER).status_code == 404  # nothing captured yet
        page.goto(srv.url + "/")
        log_in(page, OPERATOR, "operator")
        expect(page.locator("#conn")).to_have_text("Live")
        job = run_one_pick(srv.url)

        # The last observation, annotated: what the API serves is what the page shows.
        img = page.locator("#observation-img")
        expect(img).to_be_visible(timeout=20_000)
        wait_for(
            lambda: page.evaluate("document.getElementById('observation-img').naturalWidth") == 848,
            10,
            "image",
        )
        served = api(srv.url, "GET", "/cell/observation", VIEWER)
        assert served.headers["content-type"] == "image/jpeg"
        frame = cv2.imdecode(np.frombuffer(served.content, np.uint8), cv2.IMREAD_COLOR)
        assert frame.shape == (480, 848, 3)
        assert colour_pixels(frame, NORMAL_BGR) > 40, "no root normal arrow drawn"
        assert colour_pixels(frame, GRASP_BGR) > 20, "no grasp drawn"
        assert colour_pixels(frame, BODY_BGR, 30) > 40, "no body outline drawn"

        # The pick table at 1280x800: one row per attempt, phases as chips on one line each,
        # nothing squeezed to a word per line, nothing scrolled off to the side.
        row = page.locator(f'#pick-table tbody tr[data-job="{job["id"]}"]').first
        expect(row).to_have_attribute("data-outcome", "success")
        chips = row.locator(".phase-chips li")
        assert chips.count() == len(job["picks"][0]["phases"])
        heights = chips.evaluate_all("els => els.map(e => e.getBoundingClientRect().height)")
        assert max(heights) < 24, f"a phase chip wraps: {heights}"
        widths = page.evaluate(
            """() => { const t = document.getElementById('pick-table');
                 const cells = [...t.tBodies[0].rows[0].cells].map(c => c.getBoundingClientRect().width);
                 const box = t.parentElement;
                 return {cells, scroll: box.scrollWidth, client: box.clientWidth}; }"""
        )
        assert widths["scroll"] <= widths["client"] + 1, f"the pick table overflows at 1280 px: {widths}"
        assert widths["cells"][6] >= 200, f"the phases column is crushed: {widths['cells']}"
        row_height = row.evaluate("e => e.getBoundingClientRect().height")
        assert row_height < 90, f"a pick row is {row_height} px tall"

        # The per-pick view: its picture, plan, phases and reason.
        row.click()
        detail = page.locator("#pick-detail")
        expect(detail).to_be_visible()
        expect(page.locator("#pick-detail-title")).to_contain_text("success")
        expect(page.locator("#pick-detail-reason")).to_have_text(job["picks"][0]["reason"])
        expect(page.locator("#pick-detail-plan")).to_contain_text("Holder")
        expect(page.locator("#pick-detail-phases")).to_contain_text("observe")
        wait_for(
            lambda: page.evaluate("document.getElementById('pick-detail-img').naturalWidth") == 848,
            10,
            "pick image",
        )
        stored = api(srv.url, "GET", f"/jobs/{job['id']}/picks/1/image", VIEWER)
        assert stored.status_code == 200 and stored.headers["content-type"] == "image/jpeg"

        # Charts over the last hour.
        expect(page.locator("#chart-success rect.bar")).to_have_count(1)
        assert page.locator("#chart-success rect.bar").first.get_attribute("data-rate") == "1.000"
        expect(page.locator("#chart-cycle circle.dot")).to_have_count(1)
        expect(page.locator("#chart-summary")).to_contain_text("1/1 picks succeeded")
        screenshot(page, "dashboard-1280x800.png")


def test_fault_banner_offers_the_recovery_commands_on_a_tablet(tmp_path: Path, browser: Any) -> None:
    context = browser.new_context(viewport={"width": 820, "height": 1180}, has_touch=True)
    pg = context.new_page()
    pg.set_default_timeout(20_000)
    try:
        with local_server(make_config(tmp_path, ROG_CELL_VIEWER__ENABLED="false")) as srv:
            pg.goto(srv.url + "/")
            log_in(pg, OPERATOR, "operator")
            expect(pg.locator("#conn")).to_have_text("Live")
            banner = pg.locator("#fault-banner")
            expect(banner).to_be_hidden()
            assert api(srv.url, "POST", "/cell/commands", OPERATOR, {"command": "abort"}).status_code == 200
            expect(banner).to_be_visible()
            expect(banner).to_have_attribute("data-state", "Aborted")
            expect(pg.locator("#fault-title")).to_contain_text("Fault")
            expect(pg.locator("#fault-reason")).to_contain_text("abort command")
            expect(pg.locator("#fault-help")).to_contain_text("Clear")
            clear = pg.locator('#fault-actions button[data-command="clear"]')
            expect(clear).to_be_enabled()

            # The tablet layout: one column, nothing wider than the screen, touch-sized buttons.
            layout = pg.evaluate(
                """() => ({
                  scroll: document.documentElement.scrollWidth, width: window.innerWidth,
                  lefts: [...document.querySelectorAll('main > section')].filter(s => s.offsetParent)
                           .map(s => Math.round(s.getBoundingClientRect().left)),
                  button: document.querySelector('#fault-actions button').getBoundingClientRect().height })"""
            )
            assert layout["scroll"] <= layout["width"], f"the page is wider than the tablet: {layout}"
            assert len(set(layout["lefts"])) == 1, f"not one column: {layout['lefts']}"
            assert layout["button"] >= 40
            screenshot(pg, "dashboard-tablet-fault.png")

            clear.click()
            expect(pg.locator("#cell-state")).to_have_text("Stopped")
            expect(banner).to_be_hidden()
    finally:
        context.close()
