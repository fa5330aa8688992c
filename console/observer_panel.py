"""Observers in the page: click them onto the terrain, show what they see, mark what they see of each path.

- *Click places* switches the scene click between start/goal and observers; an observer stands on
  the clicked ground with its eye *Eye height* above it and sees as far as *Range* (0: no limit).
- *Show viewshed* covers, in red, the terrain where a target *Target height* above the ground is
  seen by at least one observer: the console computes it itself with :mod:`terrains.viewshed` from
  the grid the server sent (terrains is the layer under the server; nothing here imports models),
  one minimum-visible-height raster per observer, kept, so moving the slider only re-thresholds.
- Plans requested while observers stand carry them (``PlanRequest.observers``): the server plans
  the expert against them and measures every reply's exposure (the table's figures); the stretches
  they see of each drawn path are outlined in red, from :func:`terrains.path_exposure.path_exposure` —
  the same function, so the outline and the server's share agree.

Placing or clearing observers forgets the current plans, as a new start or goal does: their
exposure was for other observers.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import viser

from server.messages import ObserverSpec
from terrains import MAX_OBSERVERS, ElevationMap, NoeError, Observer, minimum_visible_height, path_exposure
from terrains.mesh import terrain_mesh

from .paths import PATH_THICKNESS_PX, polyline_segments
from .raycast import intersect_heightfield
from .terrain_panel import MAX_BROWSER_FACES, OVERLAY_LIFT_M

PLACE_PAIR, PLACE_OBSERVERS = "start and goal", "observers"
"""The two click modes."""

OBSERVER_COLOR = (150, 60, 200)
"""Observer markers: a purple mast from the ground to the eye."""

VIEWSHED_COLOR = (230, 40, 40)
"""The viewshed overlay, translucent."""

EXPOSED_COLOR = (235, 30, 30)
"""The outline of the stretches of a path that an observer sees."""

EXPOSED_DROP_M = 0.3
"""How far under its path the outline is drawn."""


@dataclass
class ObserverPanel:
    """The observers, their GUI and their viewshed overlay."""

    emap: ElevationMap
    """The server's terrain, full resolution."""
    mode: viser.GuiDropdownHandle
    """What a click on the terrain places."""
    eye_height: viser.GuiNumberHandle
    """Eye height above the ground of the next observer."""
    range_m: viser.GuiNumberHandle
    """Range of the next observer; 0: unlimited."""
    show_viewshed: viser.GuiCheckboxHandle
    """Toggles the viewshed overlay."""
    target_height: viser.GuiSliderHandle
    """Height above the ground the viewshed is drawn for."""
    readout: viser.GuiMarkdownHandle
    """The observers placed so far."""
    observers: list[Observer] = field(default_factory=list)
    """Placed observers, in order."""
    heights: dict[Observer, np.ndarray] = field(default_factory=dict)
    """Each observer's minimum visible height raster (ny, nx), computed once."""
    overlay: viser.MeshHandle | None = None
    """The drawn viewshed, if shown."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    """Clicks, GUI callbacks and plan threads run concurrently."""

    def placing_observers(self) -> bool:
        return self.mode.value == PLACE_OBSERVERS

    def specs(self) -> list[ObserverSpec] | None:
        """The observers for a plan request; ``None`` when there are none (an old client's request)."""
        with self.lock:
            return [ObserverSpec(o.x, o.y, o.height_m, o.range_m) for o in self.observers] or None

    def seen_from_any(self, target_height_m: float) -> np.ndarray:
        """(ny, nx) bool: nodes where a target that high above the ground is seen by some observer."""
        with self.lock:
            rasters = [self.heights[o] for o in self.observers]
        seen = np.zeros(self.emap.shape, dtype=bool)
        for raster in rasters:
            seen |= raster <= target_height_m
        return seen

    def exposed_segments(self, waypoints: list[list[float]]) -> np.ndarray:
        """(N, 2, 3) the segments of the densely sampled path that at least one observer sees."""
        with self.lock:
            observers = tuple(self.observers)
        if not observers or len(waypoints) < 2:
            return np.zeros((0, 2, 3))
        exposure = path_exposure(np.asarray(waypoints, dtype=np.float64), self.emap, observers)
        both = exposure.exposed[:-1] & exposure.exposed[1:]
        return polyline_segments(exposure.points, max_segments=len(exposure.points))[both]


def add_observer_panel(server: viser.ViserServer, emap: ElevationMap, *, on_change: Callable[[], None],
                       order: float | None = None) -> ObserverPanel:
    """Add the observer folder and its scene click handler; ``on_change`` runs when observers change."""
    with server.gui.add_folder("Observers", order=order):
        mode = server.gui.add_dropdown("Click places", (PLACE_PAIR, PLACE_OBSERVERS), initial_value=PLACE_PAIR)
        eye_height = server.gui.add_number("Eye height (m)", 2.0, min=0.0, max=100.0, step=0.5)
        range_m = server.gui.add_number("Range (m, 0: none)", 0.0, min=0.0, max=10_000.0, step=50.0)
        readout = server.gui.add_markdown(describe([]))
        clear = server.gui.add_button("Clear observers", icon=viser.Icon.X)
        show_viewshed = server.gui.add_checkbox("Show viewshed", initial_value=False)
        target_height = server.gui.add_slider("Target height (m)", min=0.0, max=30.0, step=0.5, initial_value=10.0)
    panel = ObserverPanel(emap, mode, eye_height, range_m, show_viewshed, target_height, readout)
    mesh = terrain_mesh(emap, max_faces=MAX_BROWSER_FACES)
    vertices = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.uint32)
    nodes = (np.rint(vertices[:, 1] / emap.resolution_m).astype(np.intp),
             np.rint(vertices[:, 0] / emap.resolution_m).astype(np.intp))  # the mesh keeps grid nodes

    def redraw() -> None:
        if panel.overlay is not None:
            panel.overlay.remove()
            panel.overlay = None
        if not show_viewshed.value or not panel.observers:
            return
        seen = panel.seen_from_any(float(target_height.value))[nodes]
        shown = seen[faces].all(axis=1)
        if shown.any():
            panel.overlay = server.scene.add_mesh_simple(
                "/observers/viewshed", vertices + np.array([0, 0, OVERLAY_LIFT_M], dtype=np.float32), faces[shown],
                color=VIEWSHED_COLOR, opacity=0.4, cast_shadow=False, receive_shadow=False)

    @server.scene.on_click()
    def _(event: viser.SceneClickEvent) -> None:
        if not panel.placing_observers():
            return
        point = intersect_heightfield(emap, event.ray_origin, event.ray_direction)
        if point is None:
            return
        try:
            observer = Observer(float(point[0]), float(point[1]), float(eye_height.value),
                                float(range_m.value) or None)
        except NoeError as exc:
            readout.content = f"{describe(panel.observers)}  \n**Not placed:** {exc}"
            return
        if len(panel.observers) >= MAX_OBSERVERS:
            readout.content = f"{describe(panel.observers)}  \n**At most {MAX_OBSERVERS} observers.**"
            return
        raster = minimum_visible_height(emap, observer)
        with panel.lock:
            panel.observers.append(observer)
            panel.heights[observer] = raster
            k = len(panel.observers) - 1
        draw_observer(server, f"/observers/{k}", emap, observer)
        readout.content = describe(panel.observers)
        on_change()
        redraw()

    @clear.on_click
    def _(_: viser.GuiEvent) -> None:
        with panel.lock:
            count = len(panel.observers)
            panel.observers.clear()
            panel.heights.clear()
        for k in range(count):
            server.scene.remove_by_name(f"/observers/{k}")
        readout.content = describe([])
        on_change()
        redraw()

    show_viewshed.on_update(lambda _: redraw())
    target_height.on_update(lambda _: redraw())
    return panel


def draw_observer(server: viser.ViserServer, name: str, emap: ElevationMap, observer: Observer) -> None:
    """A mast from the ground to the eye, with a ball at the eye (at least 2 m tall, so it shows)."""
    eye = observer.eye(emap)
    ground = eye - [0.0, 0.0, observer.height_m]
    top = ground + [0.0, 0.0, max(observer.height_m, 2.0)]
    server.scene.add_line_segments(name, np.array([[ground, top]], dtype=np.float32), OBSERVER_COLOR,
                                   thickness=6.0, thickness_units="screen")
    server.scene.add_icosphere(f"{name}/eye", 0.004 * max(emap.size_m), OBSERVER_COLOR, position=tuple(top))


def draw_exposed(server: viser.ViserServer, name: str, segments: np.ndarray) -> viser.LineSegmentsHandle:
    """Outline exposed segments: 2.5 times as thick as the path and a little under it, so that the
    path's own colour shows inside the red from above."""
    lowered = segments.astype(np.float32) - np.array([0.0, 0.0, EXPOSED_DROP_M], dtype=np.float32)
    return server.scene.add_line_segments(name, lowered, EXPOSED_COLOR, thickness=2.5 * PATH_THICKNESS_PX,
                                          thickness_units="screen")


def describe(observers: list[Observer]) -> str:
    """The readout: how many observers, and where."""
    if not observers:
        return "No observers. Choose *Click places: observers*, then click the terrain."
    items = [f"{k}: ({o.x:.0f}, {o.y:.0f}), eye {o.height_m:g} m" + ("" if o.range_m is None else f", range {o.range_m:g} m")
             for k, o in enumerate(observers)]
    return f"**{len(observers)} observer{'s' if len(observers) > 1 else ''}**  \n" + "  \n".join(items)
