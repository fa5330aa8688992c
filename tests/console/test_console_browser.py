"""The console in a real browser, against a real `noe serve` on a small terrain.

The server loads real but untrained ``lite`` policies (saved here the way training saves them),
so the policy views have real images, depth predictions and modes to show.

System Chromium driven by Playwright (never a downloaded browser), software WebGL. The page is
the console's own viser server, in this process, so a test can compare what the page shows with
the replies the console received from the server. Screenshots go to tests/artifacts/console/.
"""

from __future__ import annotations

import io
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from waiting import healthy, wait_for

from console.app import NoeConsole
from console.paths import PLANNER_COLORS, PLANNER_LABELS
from console.picking import pair_camera
from console.planning_panel import PlanningPanel
from console.policy_panel import enlarged
from console.terrain_panel import overview_camera
from models.config import PRESETS
from models.policy.checkpoint import save_untrained_checkpoint
from server.images import decode_images
from terrains import ElevationMap, GeoReference, save_terrain, terrain_id

pytestmark = pytest.mark.browser

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "tests" / "artifacts" / "console"
VIEWPORT = {"width": 1280, "height": 800}
EXPERT_TIME_S = 1.5




def ridge_terrain() -> ElevationMap:
    """200 m at 2 m: two hills and a ridge, so paths have something to go around or over; placed in
    UTM 33N (heights above EGM96), so the page shows lat/lon and offers missions."""
    x = np.arange(101) * 2.0
    X, Y = np.meshgrid(x, x)
    z = 0.03 * X + 28 * np.exp(-((X - 70) ** 2 + (Y - 120) ** 2) / (2 * 22**2))
    z += 20 * np.exp(-((X - 140) ** 2 + (Y - 60) ** 2) / (2 * 18**2))
    z += 12 * np.exp(-((X - 100) ** 2) / (2 * 8**2) - ((Y - 100) / 55) ** 4)
    return ElevationMap(z.astype(np.float32), 2.0, GeoReference("EPSG:32633", (500_000.0, 4_980_000.0), "EGM96"))


@pytest.fixture(scope="module")
def planning_server(tmp_path_factory, free_port):
    """`noe serve` as a subprocess on the ridge terrain with both policies; yields its zenoh endpoint."""
    root = tmp_path_factory.mktemp("console")
    emap = ridge_terrain()
    terrain = save_terrain(emap, root / "ridge.npz")
    policies = [arg for m in ("bc", "ours")
                for arg in (f"--{m}", str(save_untrained_checkpoint(root / f"{m}.pt", PRESETS["lite"], m, terrain_id(emap))))]
    endpoint, http_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    log = open(root / "serve.log", "w")  # noqa: SIM115 (closed below)
    process = subprocess.Popen(
        [sys.executable, "-m", "noe", "serve", "--terrain", str(terrain), "--listen", endpoint,
         "--http-port", str(http_port), *policies], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
    )
    try:
        wait_for(lambda: healthy(http_port) or process.poll() is not None, 240.0, "noe serve to be healthy")
        assert process.poll() is None, (root / "serve.log").read_text()[-2000:]
        yield endpoint
    finally:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        log.close()
        print("noe serve's log, last lines:\n" + "\n".join((root / "serve.log").read_text().splitlines()[-30:]))


@pytest.fixture(scope="module")
def console(planning_server, free_port):
    app = NoeConsole.connect(planning_server, port=free_port(), expert_time_s=EXPERT_TIME_S)
    yield app
    app.close()


@pytest.fixture(scope="module")
def page(browser, console):
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(console.url)
    page.wait_for_selector("canvas", timeout=60_000)
    wait_for(lambda: page.get_by_text("Reset start and goal").count() > 0, 60.0, "the GUI panel")
    time.sleep(3.0)  # let software WebGL draw the terrain mesh a few frames
    warning = page.locator(".mantine-Notification-root", has_text="Software WebGL rendering detected")
    if warning.count():  # viser's note about software WebGL would cover the screenshots' corner
        warning.locator("button").first.click(force=True)
    yield page
    page.close()


def screenshot(page, name: str) -> np.ndarray:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    png = page.screenshot(path=str(ARTIFACTS / f"{name}.png"))
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def click_canvas(page, fx: float, fy: float) -> None:
    box = page.locator("canvas").first.bounding_box()
    page.mouse.click(box["x"] + box["width"] * fx, box["y"] + box["height"] * fy)


def click_button(page, label: str) -> None:
    page.get_by_role("button", name=label, exact=True).click(force=True)


def pick_pair(page, console: NoeConsole, start_xy: tuple[float, float], goal_xy: tuple[float, float]) -> None:
    """Two canvas clicks; waits until the console has turned them into a start and a goal."""
    click_canvas(page, *start_xy)
    wait_for(lambda: console.picker.picks.start is not None and console.picker.picks.goal is None, 20.0,
             "the start click")
    click_canvas(page, *goal_xy)
    wait_for(lambda: console.picker.picks.pair() is not None, 20.0, "the goal click")


def wait_for_replies(panel: PlanningPanel, planners: list[str], timeout_s: float) -> None:
    wait_for(lambda: set(panel.replies) >= set(planners) and not panel.pending, timeout_s, "every plan reply")


def plan_and_wait(page, panel: PlanningPanel, planner: str, previous: object, timeout_s: float, what: str) -> None:
    """Click Plan and wait for ``planner``'s reply (:func:`wait_for_reply`). A click that never reaches
    the console (its handler marks the planner pending and writes the status line), or a request dropped
    before its reply (nothing pending any more: a late pair change from an earlier test's clicks
    bumped the pair's generation), is clicked again, twice at most."""
    for _ in range(3):
        panel.status.content = ""
        click_button(page, "Plan")
        try:
            wait_for(lambda: panel.status.content != "" or panel.pending or panel.replies.get(planner) not in (None, previous),
                     10.0, "the Plan click")
        except AssertionError:
            continue
        wait_for(lambda: panel.replies.get(planner) not in (None, previous) or not panel.pending
                 or panel.status.content.startswith(f"**{PLANNER_LABELS[planner]}**: "), timeout_s, what)
        if panel.replies.get(planner) in (None, previous) and not panel.status.content.startswith("**"):
            continue  # dropped: nothing pending and no reply
        return wait_for_reply(panel, planner, previous, timeout_s, what)
    raise AssertionError(f"{what}: three Plan clicks gave no reply")


def wait_for_reply(panel: PlanningPanel, planner: str, previous: object, timeout_s: float, what: str) -> None:
    """Wait until ``planner`` has a reply other than ``previous``; a request that failed instead ends
    the wait at once, with what the page says (its status line was emptied before the click)."""
    failed = f"**{PLANNER_LABELS[planner]}**: "
    wait_for(lambda: (panel.replies.get(planner) not in (None, previous) and not panel.pending)
             or panel.status.content.startswith(failed), timeout_s, what)
    assert not panel.status.content.startswith(failed), f"{what}: {panel.status.content}"


PAIR = ((0.42, 0.68), (0.56, 0.42))
"""Canvas fractions of the start and goal the planning tests click, in the overview camera."""


def overview(console: NoeConsole) -> None:
    """Every browser's camera back to the overview the tests click in."""
    position, look_at = overview_camera(console.terrain.emap)
    for client in console.server.get_clients().values():
        client.camera.position, client.camera.look_at = tuple(position), tuple(look_at)
    wait_for(lambda: all(np.allclose(c.camera.look_at, look_at, atol=0.5)
                         for c in console.server.get_clients().values()), 20.0, "the overview camera")


@pytest.fixture(autouse=True)
def fresh(page, console):
    """Each test starts from the page as it opens: clicks place start and goal, no observer, no pair,
    no path, the overview camera. So no test depends on another having run before it."""
    if console.observers.placing_observers():
        choose(page, "Click places", "start and goal")
        wait_for(lambda: not console.observers.placing_observers(), 20.0, "the start/goal click mode")
    if console.observers.observers:
        click_button(page, "Clear observers")
        wait_for(lambda: not console.observers.observers, 20.0, "the observers to clear")
    if console.picker.picks.start is not None or console.planning.lines:
        click_button(page, "Reset start and goal")
        wait_for(lambda: console.picker.picks.start is None and not console.planning.lines, 20.0, "the reset")
    position, look_at = overview_camera(console.terrain.emap)
    if not all(np.allclose(c.camera.look_at, look_at, atol=0.5) for c in console.server.get_clients().values()):
        overview(console)
        time.sleep(1.5)  # let software WebGL draw the new view before anything clicks in it


def plan_pair(page, console: NoeConsole) -> None:
    """Click :data:`PAIR`, press Plan (every planner), wait for every reply."""
    pick_pair(page, console, *PAIR)
    click_button(page, "Plan")
    wait_for_replies(console.planning, console.health.planners, 120.0)


def colour_pixels(image: np.ndarray, color: tuple[int, int, int], tolerance: int = 40) -> int:
    """Pixels of the scene (left of the GUI panel) within ``tolerance`` of ``color`` in every channel."""
    scene = image[:, :800].astype(int)
    return int((np.abs(scene - np.asarray(color)).max(axis=2) <= tolerance).sum())


def test_terrain_renders_in_the_browser(page):
    image = screenshot(page, "terrain")
    scene = image[200:700, 100:700]  # left of the GUI panel
    assert scene.std() > 8, "the scene area is blank"
    distinct = len(np.unique(scene.reshape(-1, 3) // 8, axis=0))
    assert distinct > 30, f"only {distinct} colours: the terrain mesh did not render"


def test_region_toggles_show_the_training_quarter(page, console):
    before = screenshot(page, "terrain")
    page.get_by_text("Show training quarter").click(force=True)
    wait_for(lambda: console.terrain.train_overlay.visible, 20.0, "the training-quarter overlay")
    time.sleep(1.5)
    shown = screenshot(page, "training-quarter")
    assert np.abs(shown.astype(int) - before.astype(int)).sum(axis=2).astype(bool).mean() > 0.01
    page.get_by_text("Show training quarter").click(force=True)
    wait_for(lambda: not console.terrain.train_overlay.visible, 20.0, "the overlay to hide")
    time.sleep(1.0)


def test_click_start_goal_plan_and_compare(page, console):
    before = screenshot(page, "before-plan")
    pick_pair(page, console, *PAIR)
    start, goal = console.picker.picks.pair()
    emap = console.terrain.emap
    for point in (start, goal):
        assert emap.contains(point[0], point[1])
        assert point[2] == pytest.approx(emap.elevation(point[0], point[1]), abs=1e-6)
    assert np.linalg.norm(goal[:2] - start[:2]) > 20.0
    planners = console.health.planners
    click_button(page, "Plan")
    wait_for_replies(console.planning, planners, 120.0)
    text = page.locator("body").inner_text()
    for name, reply in console.planning.replies.items():
        assert name in console.planning.lines, f"{name}'s path was not drawn"
        row = next(line for line in console.planning.table.content.splitlines()
                   if line.startswith(f"| {PLANNER_LABELS[name]} |"))
        assert f"{reply.length_m:.1f}" in row and f"{reply.planning_time_s:.2f}" in row
        wait_for(lambda r=reply: f"{r.length_m:.1f}" in page.locator("body").inner_text(), 20.0,
                 f"{name}'s length in the page")
    assert "Expert (RRT*)" in text
    time.sleep(1.5)  # let software WebGL draw the paths
    after = screenshot(page, "paths")
    # The paths are drawn in their planners' colours (shaded a little by the renderer). The untrained
    # policies' two paths lie close together and partly under the terrain: they are counted together.
    drawn = {name: colour_pixels(after, PLANNER_COLORS[name]) - colour_pixels(before, PLANNER_COLORS[name])
             for name in planners}
    assert drawn["expert"] > 100 and drawn["bc"] + drawn["ours"] > 30, drawn


def test_zoom_moves_the_browser_camera_to_the_pair(page, console):
    pick_pair(page, console, *PAIR)
    expected, look_at = pair_camera(*console.picker.picks.pair())
    click_button(page, "Zoom to start and goal")
    (browser_client,) = console.server.get_clients().values()
    wait_for(lambda: np.allclose(browser_client.camera.look_at, look_at, atol=0.5), 20.0, "the camera to move")
    np.testing.assert_allclose(browser_client.camera.position, expected, atol=0.5)
    time.sleep(1.5)
    screenshot(page, "paths-zoomed")
    if os.environ.get("NOE_UPDATE_DOCS_SCREENSHOT"):
        (REPO / "docs").mkdir(exist_ok=True)
        shutil.copy(ARTIFACTS / "paths-zoomed.png", REPO / "docs" / "console.png")


def test_policy_views_show_images_depth_and_modes(page, console):
    """After a plan, each policy's folder has its cameras, depth pair and mode costs."""
    plan_pair(page, console)
    for name, view in console.policies.items():
        reply = console.planning.replies[name]
        assert reply.modes is not None and len(reply.modes) == len(reply.mode_costs)
        assert "flown" in view.modes.content
        seen = decode_images(reply.images)["rgb_forward"]
        np.testing.assert_array_equal(view.rgb_forward.image, enlarged(seen))
        assert seen.std() > 1.0, f"{name}'s forward image is blank"
        assert view.depth.image.shape[1] > 2 * view.rgb_forward.image.shape[1] - 1
        assert len(view.mode_lines) == len(reply.modes) - 1
    # Open the folders bottom-up, so that no folder's opening animation moves the next title.
    for name in reversed(list(console.policies)):
        page.get_by_text(f"{PLANNER_LABELS[name]}: what it saw").click(force=True)
        cost = console.policies[name].modes.content.split("**")[1]
        wait_for(lambda c=cost: c in page.locator("body").inner_text(), 20.0, f"{name}'s flown mode cost")
        time.sleep(1.0)
    screenshot(page, "policy-views")


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the GUI dropdown ``label`` (a Mantine select)."""
    page.get_by_label(label).first.click(force=True)
    page.get_by_role("option", name=option, exact=True).click(force=True)


def test_observers_their_viewshed_and_what_they_see_of_the_paths(page, console):
    """Place an observer by clicking, show its viewshed, then plan: every reply measures exposure and
    the stretches the observer sees are outlined."""
    panel = console.observers
    pick_pair(page, console, *PAIR)
    pair_before = console.picker.picks.pair()
    choose(page, "Click places", "observers")
    wait_for(panel.placing_observers, 20.0, "the observer click mode")
    click_canvas(page, 0.49, 0.55)
    wait_for(lambda: len(panel.observers) == 1, 20.0, "the observer click")
    after = console.picker.picks.pair()  # the click placed an observer, not a start
    assert all(np.array_equal(a, b) for a, b in zip(after, pair_before, strict=True))
    observer = panel.observers[0]
    assert console.terrain.emap.contains(observer.x, observer.y) and observer.height_m == 2.0
    wait_for(lambda: "1 observer" in page.locator("body").inner_text(), 20.0, "the observer readout")
    before = screenshot(page, "observer")
    page.get_by_text("Show viewshed").click(force=True)
    wait_for(lambda: panel.overlay is not None, 30.0, "the viewshed overlay")
    time.sleep(1.5)
    shown = screenshot(page, "viewshed")
    assert np.abs(shown.astype(int) - before.astype(int)).sum(axis=2).astype(bool).mean() > 0.01
    seen = panel.seen_from_any(float(panel.target_height.value))
    assert 0.0 < seen.mean() < 1.0  # the ridge terrain hides part of the map
    choose(page, "Click places", "start and goal")
    wait_for(lambda: not panel.placing_observers(), 20.0, "the start/goal click mode")
    pick_pair(page, console, (0.42, 0.68), (0.56, 0.42))
    click_button(page, "Plan")
    wait_for_replies(console.planning, console.health.planners, 120.0)
    for name, reply in console.planning.replies.items():
        assert reply.exposure is not None and 0.0 <= reply.exposure.share <= 1.0, name
    exposed = [n for n, r in console.planning.replies.items() if len(panel.exposed_segments(r.waypoints))]

    def outlined() -> list[str]:
        return [name for name in console.planning.replies if f"{name} exposed" in console.planning.lines]

    # the outline of the last reply is drawn just after it arrives
    wait_for(lambda: outlined() == exposed, 20.0, "exposed stretches outlined")
    outlined = outlined()
    assert outlined == exposed, "exposed stretches are outlined"
    assert outlined, "the observer in the middle of the pair sees some path"
    wait_for(lambda: " %" in console.planning.table.content and "seen" in page.locator("body").inner_text(), 20.0,
             "the exposure column in the page")
    screenshot(page, "exposure")
    page.get_by_text("Show viewshed").click(force=True)
    wait_for(lambda: panel.overlay is None, 20.0, "the overlay to hide")
    click_button(page, "Clear observers")
    wait_for(lambda: not panel.observers and not console.planning.replies, 20.0, "observers and plans cleared")
    time.sleep(1.0)


def test_server_error_is_shown_in_the_page(page, console):
    """Start and goal on one spot: the server refuses, and the page says why (no traceback)."""
    click_canvas(page, 0.40, 0.50)
    wait_for(lambda: console.picker.picks.goal is None, 20.0, "the new start")
    click_canvas(page, 0.40, 0.50)
    wait_for(lambda: console.picker.picks.pair() is not None, 20.0, "the goal click")
    click_button(page, "Plan")
    wait_for(lambda: "nothing to plan" in page.locator("body").inner_text(), 30.0, "the error in the page")
    text = page.locator("body").inner_text()
    assert "Traceback" not in text
    screenshot(page, "error")


def test_two_tabs_see_the_same_plans(browser, page, console):
    """A second browser tab on the same console: the pair and plans made in the first show in both."""
    second = browser.new_page(viewport=VIEWPORT)
    try:
        second.goto(console.url)
        wait_for(lambda: second.get_by_text("Reset start and goal").count() > 0, 60.0, "the second tab's panel")
        wait_for(lambda: len(console.server.get_clients()) == 2, 20.0, "the second tab to connect")
        overview(console)
        time.sleep(1.5)
        plan_pair(page, console)
        for name, reply in console.planning.replies.items():
            for tab in (page, second):
                wait_for(lambda r=reply, t=tab: f"{r.length_m:.1f}" in t.locator("body").inner_text(), 20.0,
                         f"{name}'s length in both tabs")
        screenshot(second, "second-tab")
    finally:
        second.close()
    wait_for(lambda: len(console.server.get_clients()) == 1, 20.0, "the second tab to leave")


def test_fly_shows_the_vehicle_and_its_altitude_profile(page, console):
    pick_pair(page, console, (0.36, 0.58), (0.50, 0.44))
    click_button(page, "Fly")
    wait_for(lambda: any(t.done for t in console.flight.tracks.values()), 120.0, "the flight to finish")
    (track,) = [t for t in console.flight.tracks.values() if t.done]
    assert len(track.positions) > 5
    wait_for(lambda: "finished" in console.flight.status.content, 10.0, "the flight status")
    wait_for(lambda: "finished" in page.locator("body").inner_text(), 20.0, "the flight status in the page")
    screenshot(page, "flight")


def test_guard_choice_feasibility_raw_toggle_and_rollout_progress(page, console):
    """Order-independent: sets its own pair and choices and puts them back. Raw, the untrained
    policy's level prior runs into the 28 m hill at (70, 120): the page says *no* in red, and why;
    guarded it rolls out over the hill to the goal, its progress arriving plan by plan."""
    panel, emap = console.planning, console.terrain.emap
    panel.clear()
    console.picker.picks.reset()
    for x, y in ((30.0, 120.0), (170.0, 120.0)):
        console.picker.picks.pick(np.array([x, y, float(emap.elevation(x, y))]))
    progress = []
    subscriber = console.client.subscribe_progress("*", progress.append)
    try:
        panel.planner.value, panel.guard.value, panel.mode.value = "ours", "none", "single"
        plan_and_wait(page, panel, "ours", None, 120.0, "the raw plan")
        raw = panel.replies["ours"]
        assert not raw.feasible and "under the terrain" in raw.reason and raw.guard == "none"
        wait_for(lambda: "under the terrain" in page.locator("body").inner_text(), 20.0, "the reason in the page")
        colours = page.evaluate("() => [...document.querySelectorAll('span')]"
                                ".filter(s => s.textContent.trim() === 'no').map(s => getComputedStyle(s).color)")
        assert "rgb(214, 39, 40)" in colours  # feasible: no, in red (#d62728)
        screenshot(page, "raw-infeasible")

        panel.guard.value, panel.mode.value = "map", "rollout"
        plan_and_wait(page, panel, "ours", raw, 120.0, "the guarded rollout")
        guarded = panel.replies["ours"]
        assert guarded.feasible and guarded.reached_goal and guarded.guard == "map", guarded.reason
        assert guarded.repairs.plans_changed >= 1
        assert guarded.plans >= 2  # progress comes on its own key: its last message may follow the reply
        wait_for(lambda: [p.plans for p in progress if p.planner == "ours"][-1:] == [guarded.plans], 10.0,
                 "the last progress message")
        row = f"| Ours | yes | map | {guarded.repairs.plans_changed} of {guarded.repairs.plans}"
        wait_for(lambda: row in panel.table.content, 20.0, "the guarded row in the table")
        wait_for(lambda: f"{guarded.length_m:.1f}" in page.locator("body").inner_text(), 20.0, "the guarded row")
        time.sleep(1.0)
        before = screenshot(page, "guarded")
        page.get_by_text("Show raw policy waypoints").click(force=True)
        wait_for(lambda: "ours" in panel.raw_lines, 20.0, "the raw waypoints drawn")
        time.sleep(1.5)
        shown = screenshot(page, "guarded-and-raw")
        assert np.abs(shown.astype(int) - before.astype(int)).sum(axis=2).astype(bool).mean() > 0.0005
        page.get_by_text("Show raw policy waypoints").click(force=True)
        wait_for(lambda: not panel.raw_lines, 20.0, "the raw waypoints hidden")
    finally:
        console.client.unsubscribe(subscriber)
        panel.planner.value, panel.guard.value, panel.mode.value = panel.planner.options[0], "map", "rollout"
        panel.clear()
        console.picker.picks.reset()


def test_the_page_places_the_picks_and_downloads_a_mission(page, console, tmp_path):
    """Lat/lon in the pick readout and the CRS in the terrain panel; Download mission hands the browser
    the server's QGroundControl file for the expert's path."""
    import json

    plan_pair(page, console)
    text = page.locator("body").inner_text()
    assert " N, " in console.picker.readout.content and "EPSG:32633" in text and "Scale bar" in text
    choose(page, "Path of", "expert")
    with page.expect_download(timeout=60_000) as download:
        click_button(page, "Download mission")
    path = tmp_path / download.value.suggested_filename
    download.value.save_as(path)
    assert path.name == "noe-expert-mission.plan"
    plan = json.loads(path.read_text())
    items = plan["mission"]["items"]
    assert plan["fileType"] == "Plan" and len(items) >= 2 and all(i["command"] == 16 for i in items)
    end = console.planning.replies["expert"].waypoints[-1]
    lon, lat = console.terrain.emap.geo.to_lonlat(end[0], end[1])
    assert items[-1]["params"][4] == pytest.approx(float(lat), abs=1e-7)
    assert items[-1]["params"][5] == pytest.approx(float(lon), abs=1e-7)
    wait_for(lambda: "Sent `noe-expert-mission.plan`" in console.mission.status.content, 20.0, "the status line")
