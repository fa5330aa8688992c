"""The terrain in the page: a decimated, elevation-coloured mesh and the data-split overlays.

The console gets the full grid over the wire (``noe/terrain``) and keeps it for click picking;
the browser gets a copy decimated to :data:`MAX_BROWSER_FACES` triangles (docs/console.md: 32k triangles
draw at about 21 fps in software WebGL, a full 820 m grid at 1 fps). The training quarter and the
unseen region are translucent copies of the mesh's faces lifted a little above it, toggled from
the GUI, so the user can see whether a start/goal pair lies where the policies were trained.
The grid is decompressed no further than the shape the reply declares (:func:`received_terrain`).

viser reports clicks but not pointer moves, so the place a user reads off without clicking is the
view's centre: each browser gets a crosshair on the terrain where the ray from its camera through
its look-at point meets the full grid, and its lon/lat and ground height in the Terrain folder,
following the camera as it moves (:class:`ViewCentres`).
"""

from __future__ import annotations

import base64
import binascii
import threading
import zlib
from dataclasses import dataclass, field

import numpy as np
import viser

from server.messages import TerrainReply
from terrains import ElevationMap
from terrains.elevation_map import MAX_CELLS
from terrains.errors import NoeError
from terrains.geo import UNKNOWN_DATUM, GeoReference
from terrains.mesh import terrain_mesh

from .picking import lat_lon
from .raycast import intersect_heightfield

MAX_BROWSER_FACES = 32_000
"""Triangle budget of the terrain mesh sent to the browser."""

OVERLAY_LIFT_M = 0.6
"""How far the region overlays float above the terrain mesh, so they never z-fight with it."""

TRAIN_COLOR = (40, 110, 255)
"""Overlay colour of the training quarter."""

UNSEEN_COLOR = (255, 150, 30)
"""Overlay colour of the unseen (evaluation) region."""

CROSSHAIR_COLOR = (0, 235, 255)
"""Colour of the crosshair at the view's centre: cyan, which no path, overlay or marker uses."""

CROSSHAIR_SIZE = 0.03
"""Half-length of the crosshair's arms as a fraction of the camera's distance to it: the same size on
screen however near the camera is."""

CROSSHAIR_NODES = 17
"""Points along each arm, draped on the terrain."""


def received_terrain(reply: TerrainReply) -> ElevationMap:
    """The server's grid, inflated at most to its declared (ny, nx) float32 values: a reply whose
    data would inflate further (a zip bomb) or falls short is one line, and never in memory."""
    shape = reply.shape
    if len(shape) != 2 or not all(isinstance(n, int) and n >= 2 for n in shape) or shape[0] * shape[1] > MAX_CELLS:
        raise NoeError(f"the server's terrain declares the shape {shape[:3]}: not a grid of at most {MAX_CELLS} nodes")
    expected = 4 * shape[0] * shape[1]
    inflate = zlib.decompressobj()
    try:
        raw = inflate.decompress(base64.b64decode(reply.elevations_zlib_b64, validate=True), expected)
    except (binascii.Error, zlib.error) as exc:
        raise NoeError(f"the server's terrain is not readable: {exc}") from None
    if len(raw) != expected or not inflate.eof:
        raise NoeError(f"the server's terrain is not the {shape[0]} x {shape[1]} grid it declares")
    geo = None
    if reply.crs_wkt is not None and reply.origin is not None and len(reply.origin) == 2:
        geo = GeoReference(reply.crs_wkt, (reply.origin[0], reply.origin[1]), reply.vertical_datum or UNKNOWN_DATUM)
    return ElevationMap(np.frombuffer(raw, dtype="<f4").reshape(shape).astype(np.float32), reply.resolution_m, geo)


def scale_length_m(span_m: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) of about a fifth of ``span_m``, for the scale bar."""
    target = span_m / 5.0
    power = 10.0 ** np.floor(np.log10(target))
    return float(max(m * power for m in (1.0, 2.0, 5.0) if m * power <= target))


def _length(metres: float) -> str:
    return f"{metres / 1000:g} km" if metres >= 1000 else f"{metres:g} m"


def place_markdown(emap: ElevationMap) -> str:
    """The terrain's extent and, when geo-referenced, its CRS, bounds and vertical datum."""
    sx, sy = emap.size_m
    lines = [f"{sx:.0f} m x {sy:.0f} m at {emap.resolution_m:g} m, z {emap.z_min:.1f} to {emap.z_max:.1f} m"]
    if emap.geo is not None:
        w, s, e, n = emap.geo.bounds_lonlat(emap.size_m)
        lines += [f"CRS {emap.geo.crs_label} ({emap.geo.crs.name}), heights above {emap.geo.vertical_datum}",
                  f"lon {w:.5f} to {e:.5f}, lat {s:.5f} to {n:.5f}"]
    else:
        lines.append("No geo-reference: a local map (x east, y north of the south-west corner)")
    lines.append(f"Scale bar (south-west corner): {_length(scale_length_m(max(sx, sy)))}")
    return "  \n".join(lines)


def add_scale_bar(server: viser.ViserServer, emap: ElevationMap) -> viser.LineSegmentsHandle:
    """A white bar of :func:`scale_length_m` along x near the south-west corner, labelled, just above the ground."""
    sx, sy = emap.size_m
    length = scale_length_m(max(sx, sy))
    x0, y0 = 0.04 * sx, 0.04 * sy
    xs = np.linspace(x0, x0 + length, 64)
    z = np.max(np.asarray(emap.elevation(xs, np.full_like(xs, y0)))) + 0.01 * max(sx, sy)
    points = np.array([[[x0, y0, z], [x0 + length, y0, z]]], dtype=np.float32)
    bar = server.scene.add_line_segments("/terrain/scale_bar", points, (255, 255, 255), thickness=4.0,
                                         thickness_units="screen")
    server.scene.add_label("/terrain/scale_bar/label", _length(length), position=(x0 + length / 2, y0, z))
    return bar


def view_centre(emap: ElevationMap, position: np.ndarray | tuple, look_at: np.ndarray | tuple) -> np.ndarray | None:
    """The terrain point at the centre of a view, (3,) metres: where the ray from the camera through
    its look-at point first meets the terrain; ``None`` where the centre is sky or off the map."""
    origin = np.asarray(position, dtype=np.float64)
    return intersect_heightfield(emap, origin, np.asarray(look_at, dtype=np.float64) - origin)


def centre_markdown(emap: ElevationMap, point: np.ndarray | None) -> str:
    """The readout of the view's centre: map x, y, lat/lon when geo-referenced, ground height."""
    if point is None:
        return "**View centre** (crosshair): off the map"
    place = "" if emap.geo is None else f" · {lat_lon(emap.geo, point[0], point[1])}"
    return f"**View centre** (crosshair): ({point[0]:.1f}, {point[1]:.1f}) m{place}, ground {point[2]:.1f} m"


def crosshair_segments(emap: ElevationMap, point: np.ndarray, arm_m: float) -> np.ndarray:
    """(N, 2, 3) segments of a cross of arms ``arm_m`` long along x and y, draped a little above the
    terrain, and a tick of the same length straight up from ``point``."""
    t = np.linspace(-arm_m, arm_m, CROSSHAIR_NODES)
    sx, sy = emap.size_m
    arms = []
    for dx, dy in ((1.0, 0.0), (0.0, 1.0)):
        x, y = np.clip(point[0] + dx * t, 0.0, sx), np.clip(point[1] + dy * t, 0.0, sy)
        line = np.column_stack([x, y, np.asarray(emap.elevation(x, y)) + 0.1 * arm_m])
        arms.append(np.stack([line[:-1], line[1:]], axis=1))
    tick = np.array([[point, point + np.array([0.0, 0.0, arm_m])]])
    return np.concatenate([*arms, tick]).astype(np.float32)


@dataclass
class ViewCentres:
    """Each browser's view centre (each has its own camera): a crosshair in its scene and a readout
    in its Terrain folder, redrawn from its newest camera whenever that moves."""

    emap: ElevationMap
    """The full-resolution terrain the centre ray is met with."""
    folder: viser.GuiFolderHandle
    """The Terrain folder, where each browser's readout goes."""
    initial: tuple[np.ndarray, np.ndarray]
    """(position, look_at) of the camera a browser opens with, for its first readout."""
    readouts: dict[int, viser.GuiMarkdownHandle] = field(default_factory=dict)
    """Each client's readout, by client id."""
    points: dict[int, np.ndarray | None] = field(default_factory=dict)
    """Each client's view centre as last shown (``None``: off the map)."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    """Camera updates arrive on a thread pool; one at a time, each from the camera's newest state."""

    def attach(self, client: viser.ClientHandle) -> None:
        """Give a newly connected browser its readout and crosshair, following its camera."""
        point = view_centre(self.emap, *self.initial)
        with self.lock:  # a folder is entered by one thread at a time
            with self.folder:
                readout = client.gui.add_markdown(centre_markdown(self.emap, point))
            self.readouts[client.client_id] = readout
            self._draw(client, point, self.initial[0])
        client.camera.on_update(self.follow)

    def follow(self, camera: viser.CameraHandle) -> None:
        """Redraw the readout and crosshair of the camera's browser from its newest state."""
        client = camera.client
        with self.lock:
            readout = self.readouts.get(client.client_id)
            if readout is None:
                return
            position = np.array(camera.position)
            point = view_centre(self.emap, position, camera.look_at)
            readout.content = centre_markdown(self.emap, point)
            self._draw(client, point, position)

    def _draw(self, client: viser.ClientHandle, point: np.ndarray | None, camera_position: np.ndarray) -> None:
        self.points[client.client_id] = point
        if point is None:
            client.scene.remove_by_name("/view_centre")
            return
        arm_m = CROSSHAIR_SIZE * max(float(np.linalg.norm(camera_position - point)), self.emap.resolution_m)
        segments = crosshair_segments(self.emap, point, arm_m)
        client.scene.add_line_segments("/view_centre", segments, CROSSHAIR_COLOR, thickness=4.0,
                                       thickness_units="screen")

    def detach(self, client: viser.ClientHandle) -> None:
        """Forget a browser that left."""
        with self.lock:
            self.readouts.pop(client.client_id, None)
            self.points.pop(client.client_id, None)


@dataclass
class TerrainPanel:
    """Handles of the terrain's scene nodes and its GUI toggles."""

    emap: ElevationMap
    """The full-resolution terrain, as received from the server (used for picking)."""
    mesh: viser.GlbHandle
    """The decimated terrain mesh."""
    train_overlay: viser.MeshHandle
    """Translucent cover of the training quarter."""
    unseen_overlay: viser.MeshHandle
    """Translucent cover of the unseen region."""
    show_train: viser.GuiCheckboxHandle
    """Toggles :attr:`train_overlay`."""
    show_unseen: viser.GuiCheckboxHandle
    """Toggles :attr:`unseen_overlay`."""
    view_centres: ViewCentres
    """Each browser's crosshair and readout of the place at its view's centre."""


def in_rects(points_xy: np.ndarray, rects: list[list[float]]) -> np.ndarray:
    """Whether each (x, y) lies in any of the boxes ``(x_min, y_min, x_max, y_max)``."""
    x, y = points_xy[:, 0], points_xy[:, 1]
    inside = np.zeros(len(points_xy), dtype=bool)
    for x0, y0, x1, y1 in rects:
        inside |= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    return inside


def add_terrain_panel(
    server: viser.ViserServer, emap: ElevationMap, train_rects: list[list[float]], unseen_rects: list[list[float]]
) -> TerrainPanel:
    """Draw the terrain and its region overlays, and add the overlay toggles to the GUI.

    A face belongs to a region when its centre does; a face on the boundary goes to the
    training quarter (the two overlays never overlap).
    """
    mesh = terrain_mesh(emap, max_faces=MAX_BROWSER_FACES)
    handle = server.scene.add_mesh_trimesh("/terrain/mesh", mesh, cast_shadow=False, receive_shadow=False)
    centres = mesh.triangles_center[:, :2]
    train_mask = in_rects(centres, train_rects)
    unseen_mask = in_rects(centres, unseen_rects) & ~train_mask
    lifted = np.asarray(mesh.vertices, dtype=np.float32) + np.array([0.0, 0.0, OVERLAY_LIFT_M], dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.uint32)
    overlays = {}
    for name, mask, color in (("train", train_mask, TRAIN_COLOR), ("unseen", unseen_mask, UNSEEN_COLOR)):
        overlays[name] = server.scene.add_mesh_simple(
            f"/terrain/{name}", lifted, faces[mask] if mask.any() else faces[:1], color=color,
            opacity=0.35, cast_shadow=False, receive_shadow=False, visible=False,
        )
    add_scale_bar(server, emap)
    with server.gui.add_folder("Terrain") as folder:
        server.gui.add_markdown(place_markdown(emap) + "  \nBlue: training quarter. Orange: unseen region (evaluation).")
        show_train = server.gui.add_checkbox("Show training quarter", initial_value=False)
        show_unseen = server.gui.add_checkbox("Show unseen region", initial_value=False)
    show_train.on_update(lambda _: setattr(overlays["train"], "visible", show_train.value))
    show_unseen.on_update(lambda _: setattr(overlays["unseen"], "visible", show_unseen.value))
    initial = (np.array(server.initial_camera.position), np.array(server.initial_camera.look_at))
    centres = ViewCentres(emap, folder, initial)
    server.on_client_disconnect(centres.detach)
    server.on_client_connect(centres.attach)
    return TerrainPanel(emap, handle, overlays["train"], overlays["unseen"], show_train, show_unseen, centres)


def overview_camera(emap: ElevationMap) -> tuple[np.ndarray, np.ndarray]:
    """(position, look_at) of a camera that sees the whole map from the south-west, high up."""
    sx, sy = emap.size_m
    centre = np.array([sx / 2, sy / 2, emap.z_mean])
    span = max(sx, sy)
    position = centre + np.array([-0.45 * span, -0.75 * span, 0.85 * span])
    return position, centre
