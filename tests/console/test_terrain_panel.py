"""The place at the view's centre: the crosshair's point, its lon/lat readout, and in a real browser the
readout following the camera as the server and then the user's own drag move it."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pytest
import viser
from PIL import Image
from pyproj import Transformer
from waiting import wait_for

from console.terrain_panel import (
    CROSSHAIR_NODES,
    add_terrain_panel,
    centre_markdown,
    crosshair_segments,
    overview_camera,
    view_centre,
)
from terrains import ElevationMap, GeoReference

ORIGIN = (500_000.0, 4_980_000.0)
TO_LONLAT = Transformer.from_crs("EPSG:32633", "EPSG:4326", always_xy=True)
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "console"
READOUT = re.compile(r"View centre \(crosshair\): \(([-\d.]+), ([-\d.]+)\) m · ([\d.]+) N, ([\d.]+) E, ground ([-\d.]+) m")


def hill() -> ElevationMap:
    """200 m at 2 m: one hill on a slope, placed in UTM 33N near 45 N, 15 E."""
    x = np.arange(101) * 2.0
    X, Y = np.meshgrid(x, x)
    z = 0.05 * X + 30.0 * np.exp(-((X - 120) ** 2 + (Y - 110) ** 2) / (2 * 25**2))
    return ElevationMap(z.astype(np.float32), 2.0, GeoReference("EPSG:32633", ORIGIN, "EGM96"))


def lonlat_of(x: float, y: float) -> tuple[float, float]:
    """pyproj straight from the terrain's CRS, not through the map's GeoReference."""
    lon, lat = TO_LONLAT.transform(ORIGIN[0] + x, ORIGIN[1] + y)
    return float(lon), float(lat)


def first_ground(emap: ElevationMap, position: np.ndarray, look_at: np.ndarray) -> np.ndarray:
    """The centre ray's first point under the terrain, by sampling it every centimetre (not the raycast)."""
    d = (look_at - position) / np.linalg.norm(look_at - position)
    t = np.arange(0.0, 2000.0, 0.01)
    p = position + t[:, None] * d
    inside = (p[:, 0] >= 0) & (p[:, 0] <= 200) & (p[:, 1] >= 0) & (p[:, 1] <= 200)
    below = inside & (p[:, 2] <= np.asarray(emap.elevation(np.clip(p[:, 0], 0, 200), np.clip(p[:, 1], 0, 200))))
    return p[int(np.argmax(below))]


def test_the_view_centre_is_where_the_centre_ray_meets_the_ground() -> None:
    emap = hill()
    point = view_centre(emap, (40.0, 20.0, 90.0), (40.0, 80.0, float(emap.elevation(40.0, 80.0))))
    np.testing.assert_allclose(point[:2], (40.0, 80.0), atol=1e-6)
    assert view_centre(emap, (40.0, 20.0, 90.0), (40.0, 80.0, 200.0)) is None  # the sky
    assert view_centre(emap, (40.0, -20.0, 90.0), (40.0, -80.0, 0.0)) is None  # off the map
    lon, lat = lonlat_of(*point[:2])
    text = centre_markdown(emap, point)
    assert f"{lat:.6f} N, {lon:.6f} E, ground {point[2]:.1f} m" in text and READOUT.search(text.replace("**", ""))
    assert "off the map" in centre_markdown(emap, None)
    assert " N, " not in centre_markdown(ElevationMap(emap.elevations, 2.0), point)
    segments = crosshair_segments(emap, point, 3.0)
    assert segments.shape == (2 * (CROSSHAIR_NODES - 1) + 1, 2, 3)
    arms = segments[:-1].reshape(-1, 3)
    assert (arms[:, 2] > np.asarray(emap.elevation(arms[:, 0], arms[:, 1]))).all()  # draped above the ground


def page_readout(page) -> tuple[float, float, float, float] | None:
    """(x, y, lat, lon) as the page shows them, or None while it shows none."""
    found = READOUT.search(page.inner_text("body"))
    return None if found is None else tuple(float(found.group(k)) for k in (1, 2, 3, 4))  # type: ignore[return-value]


def shows(page, lon: float, lat: float) -> bool:
    readout = page_readout(page)
    return readout is not None and abs(readout[2] - lat) < 2e-6 and abs(readout[3] - lon) < 2e-6


def shows_the_camera_centre(page, emap: ElevationMap, client: viser.ClientHandle) -> bool:
    """The page reads out the place the browser's camera now points at (found here independently)."""
    hit = first_ground(emap, np.array(client.camera.position), np.array(client.camera.look_at))
    readout = page_readout(page)
    return shows(page, *lonlat_of(hit[0], hit[1])) and readout is not None and \
        np.hypot(readout[0] - hit[0], readout[1] - hit[1]) < 0.15


@pytest.mark.browser
def test_the_readout_follows_the_camera_in_the_browser(browser, free_port) -> None:
    emap = hill()
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    page = None
    try:
        server.scene.set_up_direction("+z")
        position, look_at = overview_camera(emap)
        server.initial_camera.position, server.initial_camera.look_at = tuple(position), tuple(look_at)
        panel = add_terrain_panel(server, emap, [], [])
        page = browser.new_page(viewport={"width": 960, "height": 600})  # software WebGL: fewer pixels, faster frames
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        page.wait_for_selector("canvas", timeout=60_000)
        wait_for(lambda: len(panel.view_centres.readouts) == 1, 30.0, "the browser's readout")
        client = next(iter(server.get_clients().values()))
        wait_for(lambda: page_readout(page) is not None, 30.0, "the readout in the page")

        # the server points the view at a known place on the slope: the page names its lon/lat
        ground = float(emap.elevation(60.0, 140.0))
        with client.atomic():
            client.camera.position = (60.0, 60.0, ground + 90.0)
            client.camera.look_at = (60.0, 140.0, ground)
        lon, lat = lonlat_of(60.0, 140.0)
        wait_for(lambda: shows(page, lon, lat), 30.0, "the readout at the view the server set")

        # the user pans with a right-button drag: the centre moves, the readout follows it
        box = page.locator("canvas").first.bounding_box()
        cx, cy = box["x"] + 0.4 * box["width"], box["y"] + 0.5 * box["height"]
        page.mouse.move(cx, cy)
        page.mouse.down(button="right")
        page.mouse.move(cx - 140, cy + 50)  # one step: each mouse event waits for a software frame
        page.mouse.up(button="right")
        wait_for(lambda: not np.allclose(client.camera.look_at, (60.0, 140.0, ground), atol=2.0), 20.0, "the pan")
        # the controls ease out over several frames: wait until the page shows where the camera ends up
        wait_for(lambda: shows_the_camera_centre(page, emap, client), 60.0, "the readout at the place the drag moved to")
        x, y, _, _ = page_readout(page)
        assert np.hypot(x - 60.0, y - 140.0) > 10.0

        # the crosshair is drawn at the centre of the canvas
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        image = np.asarray(Image.open(io.BytesIO(page.screenshot(path=str(ARTIFACTS / "view_centre.png"))))
                           .convert("RGB")).astype(int)
        mx, my = int(box["x"] + box["width"] / 2), int(box["y"] + box["height"] / 2)
        around = image[my - 60 : my + 60, mx - 60 : mx + 60]
        assert ((around[..., 2] - around[..., 0]) > 60).sum() > 20  # its cyan, where terrain has red over blue
    finally:
        if page is not None:
            page.close()
        server.stop()
