"""Fly the picked pair on the server and watch the vehicle live.

The console subscribes once to every vehicle's poses and plans (``<prefix>/vehicle/*/...``), so
it also shows flights that other clients started. Pose callbacks only record the pose and move
the aircraft marker; a slow redraw thread (twice a second) redraws the flown track and the
altitude profile, so a 20 Hz pose stream never queues behind matplotlib. What it keeps is
bounded whoever flies: :data:`MAX_VEHICLES` vehicles (a new one drops the one seen first, a
finished one before a flying one, with its marker, track and plan) and :data:`MAX_TRACK_POSES`
positions each (past it every other one is dropped, so the track still spans the whole flight).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
import viser
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from server.client import NoeClient
from server.messages import (
    BackupLoiter,
    FlightRequest,
    GoalPoint,
    Planner,
    StartPose,
    VehiclePlan,
    VehiclePose,
)
from terrains import ElevationMap
from terrains.errors import NoeError
from terrains.polyline import arc_length

from .paths import PLANNER_LABELS, draw_path
from .picking import StartGoal

REDRAW_PERIOD_S = 0.5
"""How often the track and the altitude profile are redrawn while a flight is live."""

AIRCRAFT_SPAN_M = 8.0
"""Wingspan of the aircraft marker: large enough to see from the whole-map view."""

TRACK_COLOR = (200, 30, 200)
"""The flown track."""

BACKUP_COLOR = (0, 200, 230)
"""The verified backup loiter of a vehicle."""

INTERVENTION_COLOR = (230, 40, 40)
"""Where a vehicle had to fly its backup."""

MAX_MARKS = 100
"""Intervention marks kept per vehicle."""

MAX_VEHICLES = 16
"""Vehicles kept on the page."""

MAX_TRACK_POSES = 4000
"""Positions kept per vehicle (about 3 minutes at 20 Hz before the track is thinned)."""


@dataclass
class Track:
    """One vehicle's flight so far."""

    positions: list[np.ndarray] = field(default_factory=list)
    """World positions in the order of their ``seq``."""
    done: bool = False
    """The last pose has arrived."""
    reason: str = ""
    """Why the flight ended."""
    dirty: bool = True
    """New poses since the last redraw."""
    backup: BackupLoiter | None = None
    """The verified loiter the vehicle can fly now (the server's gatekeeper)."""
    interventions: list[np.ndarray] = field(default_factory=list)
    """Where the vehicle was each time it had to fly its backup."""


@dataclass
class FlightPanel:
    """The flight GUI and the state of every vehicle seen."""

    planner: viser.GuiDropdownHandle
    """Which planner flies."""
    time_scale: viser.GuiSliderHandle
    """Simulated seconds per wall-clock second."""
    fly_button: viser.GuiButtonHandle
    """Starts a flight of the picked pair."""
    status: viser.GuiMarkdownHandle
    """The flight's progress or error."""
    profile: viser.GuiImageHandle
    """Altitude of the last-updated vehicle and the terrain under it, against distance flown."""
    tracks: dict[str, Track] = field(default_factory=dict)
    """Every vehicle seen, by id."""
    aircraft: dict[str, viser.MeshHandle] = field(default_factory=dict)
    """Each vehicle's marker, moved by its poses."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    """Guards :attr:`tracks`."""
    stop: threading.Event = field(default_factory=threading.Event)
    """Ends the redraw thread."""


def record_pose(tracks: dict[str, Track], pose: VehiclePose) -> list[str]:
    """Add ``pose`` to its vehicle's track within the bounds; returns the vehicle ids dropped to make room."""
    dropped = []
    track = tracks.get(pose.vehicle_id)
    if track is None:
        while len(tracks) >= MAX_VEHICLES:
            oldest = next((vid for vid, t in tracks.items() if t.done), next(iter(tracks)))
            del tracks[oldest]
            dropped.append(oldest)
        track = tracks[pose.vehicle_id] = Track()
    track.positions.append(np.asarray(pose.position, dtype=np.float64))
    if len(track.positions) > MAX_TRACK_POSES:
        track.positions = [*track.positions[:-1:2], track.positions[-1]]
    track.done, track.reason, track.dirty = pose.done, pose.reason, True
    track.backup = pose.backup
    while len(track.interventions) < min(pose.interventions, MAX_MARKS):
        track.interventions.append(track.positions[-1])
    return dropped


def draw_safety(server: viser.ViserServer, vehicle_id: str, backup: BackupLoiter | None,
                interventions: list[np.ndarray]) -> None:
    """The vehicle's current backup loiter (a cyan circle) and where it had to fly one (red points)."""
    name = f"/vehicles/{vehicle_id}"
    if backup is None:
        server.scene.remove_by_name(f"{name}/backup")
    else:
        angle = np.linspace(0.0, 2.0 * np.pi, 97)
        circle = np.column_stack([backup.x + backup.radius_m * np.cos(angle), backup.y + backup.radius_m * np.sin(angle),
                                  np.full(len(angle), backup.z)])
        draw_path(server, f"{name}/backup", circle, BACKUP_COLOR, thickness_px=2.0)
    if interventions:
        server.scene.add_point_cloud(f"{name}/interventions", np.asarray(interventions, dtype=np.float32),
                                     colors=INTERVENTION_COLOR, point_size=1.5, point_shape="circle")


def aircraft_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A flat delta wing with a fin, in the body frame (x forward, y left, z up): (V, 3), (F, 3)."""
    s = AIRCRAFT_SPAN_M / 2
    vertices = np.array(
        [[1.2 * s, 0, 0], [-0.6 * s, s, 0], [-0.6 * s, -s, 0], [-0.3 * s, 0, 0], [-0.6 * s, 0, 0.5 * s]],
        dtype=np.float32,
    )
    faces = np.array([[0, 1, 3], [0, 3, 2], [0, 4, 3], [0, 3, 4]], dtype=np.uint32)
    return vertices, faces


def altitude_profile_image(positions: np.ndarray, emap: ElevationMap, title: str) -> np.ndarray:
    """uint8 (H, W, 3) image: vehicle altitude and the terrain under it against distance flown."""
    distance = arc_length(positions, horizontal=True)
    ground = np.asarray(emap.elevation(positions[:, 0], positions[:, 1]), dtype=np.float64)
    fig = Figure(figsize=(4.0, 2.2), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.fill_between(distance, emap.z_min, ground, color="#8a7a5a", alpha=0.6, label="terrain")
    ax.plot(distance, positions[:, 2], color="#c81ec8", lw=1.5, label="vehicle")
    ax.set_xlabel("distance flown (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def add_flight_panel(
    server: viser.ViserServer, client: NoeClient, emap: ElevationMap, picks: StartGoal, planners: list[Planner],
    *, expert_time_s: float, guard: viser.GuiDropdownHandle,
) -> FlightPanel:
    """Add the Fly controls, subscribe to every vehicle, and start the redraw thread.

    ``expert_time_s`` is the budget of an expert-flown flight's one plan; a policy flight flies
    with the ``guard`` chosen in the Plan folder.
    """
    with server.gui.add_folder("Fly"):
        planner = server.gui.add_dropdown("Flown by", tuple(planners), initial_value=planners[-1])
        time_scale = server.gui.add_slider("Speed-up", min=1.0, max=10.0, step=1.0, initial_value=4.0)
        fly_button = server.gui.add_button("Fly", icon=viser.Icon.PLANE)
        status = server.gui.add_markdown("Pick a start and a goal, then fly.")
        profile = server.gui.add_image(np.full((32, 64, 3), 235, dtype=np.uint8), label="altitude profile")
    panel = FlightPanel(planner, time_scale, fly_button, status, profile)
    vertices, faces = aircraft_mesh()

    def on_pose(pose: VehiclePose) -> None:
        position = np.asarray(pose.position, dtype=np.float64)
        with panel.lock:
            for vehicle_id in record_pose(panel.tracks, pose):
                panel.aircraft.pop(vehicle_id, None)
                for part in ("aircraft", "track", "plan", "backup", "interventions"):
                    server.scene.remove_by_name(f"/vehicles/{vehicle_id}/{part}")
            marker = panel.aircraft.get(pose.vehicle_id)
            if marker is None:
                panel.aircraft[pose.vehicle_id] = server.scene.add_mesh_simple(
                    f"/vehicles/{pose.vehicle_id}/aircraft", vertices, faces, color=(250, 250, 250),
                    side="double", position=tuple(position), wxyz=np.asarray(pose.quaternion_wxyz),
                )
                return
        with server.atomic():
            marker.position = tuple(position)
            marker.wxyz = np.asarray(pose.quaternion_wxyz)

    def on_plan(message: VehiclePlan) -> None:
        if len(message.plan.waypoints) >= 2:
            draw_path(server, f"/vehicles/{message.vehicle_id}/plan", message.plan.waypoints, (255, 220, 0),
                      thickness_px=2.0)

    client.subscribe_poses("*", on_pose)
    client.subscribe_plans("*", on_plan)

    @fly_button.on_click
    def _(_: viser.GuiEvent) -> None:
        pair = picks.pair()
        if pair is None:
            status.content = "Pick both a start and a goal first."
            return
        start, goal = pair
        flown = next(p for p in planners if p == planner.value)
        request = FlightRequest(flown, StartPose(float(start[0]), float(start[1])),
                                GoalPoint(float(goal[0]), float(goal[1])), time_scale=float(time_scale.value),
                                timeout_s=expert_time_s if flown == "expert" else None,
                                guard=guard.value)
        try:
            vehicle_id = client.fly(request)
        except NoeError as exc:
            status.content = f"**Flight refused**: {exc}"
            return
        guarded = "" if planner.value == "expert" else f", guard {guard.value}"
        status.content = f"Vehicle `{vehicle_id}` flying with {PLANNER_LABELS[planner.value]}{guarded}…"

    threading.Thread(target=_redraw_loop, args=(server, emap, panel), name="noe-console-flights",
                     daemon=True).start()
    return panel


def _redraw_loop(server: viser.ViserServer, emap: ElevationMap, panel: FlightPanel) -> None:
    """Redraw each vehicle's track, and the profile of the latest-updated one, until stopped."""
    while not panel.stop.wait(REDRAW_PERIOD_S):
        with panel.lock:
            dirty = [(vid, np.array(t.positions), t.done, t.reason, t.backup, list(t.interventions))
                     for vid, t in panel.tracks.items() if t.dirty]
            for vid, *_ in dirty:
                panel.tracks[vid].dirty = False
        for vehicle_id, positions, done, reason, backup, interventions in dirty:
            draw_safety(server, vehicle_id, backup, interventions)
            if len(positions) >= 2:
                draw_path(server, f"/vehicles/{vehicle_id}/track", positions, TRACK_COLOR, thickness_px=3.0)
                title = f"vehicle {vehicle_id}" + (f": {reason}" if done else "")
                panel.profile.image = altitude_profile_image(positions, emap, title)
            if done:
                panel.status.content = f"Vehicle `{vehicle_id}` finished: {reason or 'done'} " \
                                       f"after {len(positions)} poses."
