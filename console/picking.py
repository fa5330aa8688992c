"""Start and goal, picked by clicking on the terrain.

The first click sets the start, the second the goal; a third click begins a new pair (it becomes
the start and clears the goal). Markers sit on the terrain surface; the request leaves z to the
server, which puts start and goal at the middle of its elevation layers (docs/CONVENTIONS.md).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import viser

from terrains import ElevationMap, GeoReference

from .raycast import intersect_heightfield

START_COLOR = (255, 255, 255)
"""Start marker colour."""

GOAL_COLOR = (220, 30, 30)
"""Goal marker colour."""

MARKER_SIZE = 0.005
"""Marker sphere radius as a fraction of the map's longer side: about 4 m on an 820 m map."""


@dataclass
class StartGoal:
    """The picked pair; either end is ``None`` until clicked. Guarded by :attr:`lock`."""

    start: np.ndarray | None = None
    """(3,) point on the terrain where the path starts."""
    goal: np.ndarray | None = None
    """(3,) point on the terrain where the path ends."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    """Clicks and plan requests come from different threads."""

    def pick(self, point: np.ndarray) -> str:
        """Take one click; returns which end it set (``"start"`` or ``"goal"``)."""
        with self.lock:
            if self.start is None or self.goal is not None:
                self.start, self.goal = point, None
                return "start"
            self.goal = point
            return "goal"

    def pair(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Both ends, or ``None`` while one is missing."""
        with self.lock:
            return None if self.start is None or self.goal is None else (self.start.copy(), self.goal.copy())

    def reset(self) -> None:
        with self.lock:
            self.start = self.goal = None


@dataclass
class Picker:
    """The click handler's state and its GUI."""

    picks: StartGoal
    """The current start and goal."""
    readout: viser.GuiMarkdownHandle
    """Shows the picked coordinates."""
    reset_button: viser.GuiButtonHandle
    """Clears start, goal and everything drawn for them."""
    zoom_button: viser.GuiButtonHandle
    """Moves the clicking browser's camera to frame start and goal."""


def describe(picks: StartGoal, geo: GeoReference | None = None) -> str:
    """The readout text for the current pair; with ``geo``, each end's latitude and longitude too."""
    def fmt(p: np.ndarray | None) -> str:
        if p is None:
            return "click the terrain"
        place = "" if geo is None else f" · {lat_lon(geo, p[0], p[1])}"
        return f"({p[0]:.1f}, {p[1]:.1f}) m{place}, ground {p[2]:.1f} m"

    with picks.lock:
        start, goal = picks.start, picks.goal
    text = f"**Start** {fmt(start)}  \n**Goal** {fmt(goal) if start is not None else '–'}"
    if start is not None and goal is not None:
        text += f"  \nDistance {np.linalg.norm(goal[:2] - start[:2]):.1f} m"
    return text


def lat_lon(geo: GeoReference, x: float, y: float) -> str:
    """``36.581234 N, 84.284377 W`` of a map point: six decimals, about 0.1 m."""
    lon, lat = (float(v) for v in geo.to_lonlat(x, y))
    return f"{abs(lat):.6f} {'N' if lat >= 0 else 'S'}, {abs(lon):.6f} {'E' if lon >= 0 else 'W'}"


def pair_camera(start: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position, look_at) of a camera south-west of and above the pair, framing both ends."""
    centre = 0.5 * (start + goal)
    reach = max(1.4 * float(np.linalg.norm(goal[:2] - start[:2])), 60.0)
    return centre + reach * np.array([-0.35, -0.6, 0.55]), centre


def add_picker(
    server: viser.ViserServer, emap: ElevationMap, *, on_change: Callable[[], None], on_reset: Callable[[], None],
    enabled: Callable[[], bool] = lambda: True,
) -> Picker:
    """Register the scene click handler and add the start/goal readout and reset button.

    ``on_change`` runs after each accepted click (e.g. to clear paths of the previous pair),
    ``on_reset`` after the reset button; clicks are ignored while ``enabled()`` is false (the
    observer panel has them).
    """
    picks = StartGoal()
    radius = MARKER_SIZE * max(emap.size_m)
    with server.gui.add_folder("Start and goal"):
        readout = server.gui.add_markdown(describe(picks, emap.geo))
        reset_button = server.gui.add_button("Reset start and goal", icon=viser.Icon.X)
        zoom_button = server.gui.add_button("Zoom to start and goal", icon=viser.Icon.ZOOM_IN)

    @server.scene.on_click()
    def _(event: viser.SceneClickEvent) -> None:
        if not enabled():
            return
        point = intersect_heightfield(emap, event.ray_origin, event.ray_direction)
        if point is None:
            return
        end = picks.pick(point)
        color = START_COLOR if end == "start" else GOAL_COLOR
        server.scene.add_icosphere(f"/picks/{end}", radius, color, position=tuple(point))
        if end == "start":
            server.scene.remove_by_name("/picks/goal")
        readout.content = describe(picks, emap.geo)
        on_change()

    @reset_button.on_click
    def _(_: viser.GuiEvent) -> None:
        picks.reset()
        server.scene.remove_by_name("/picks/start")
        server.scene.remove_by_name("/picks/goal")
        readout.content = describe(picks, emap.geo)
        on_reset()

    @zoom_button.on_click
    def _(event: viser.GuiEvent) -> None:
        pair = picks.pair()
        if pair is None or event.client is None:
            return
        position, look_at = pair_camera(*pair)
        with event.client.atomic():
            event.client.camera.position = tuple(position)
            event.client.camera.look_at = tuple(look_at)

    return Picker(picks, readout, reset_button, zoom_button)
