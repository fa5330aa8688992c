"""Download a planner's path as a mission file: QGroundControl .plan, MAVLink WPL, GeoJSON or KML.

The server makes the file (``noe/mission``: the path reduced to straight legs that stay in the
vehicle's band, checked before anything is written); the console only asks for it and hands it to
the browser that clicked. A path whose legs would leave the band comes back as the server's one-line
reason (where, and by how much), shown in the status line. On a terrain without geo-reference there
is no lon/lat to write, and the panel says so instead of offering the button.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import viser

from server.client import NoeClient
from server.messages import (
    ALTITUDE_REFERENCES,
    MISSION_FORMATS,
    MISSION_SUFFIXES,
    MissionPath,
    MissionRequest,
    Planner,
    PlanReply,
)
from terrains.errors import NoeError

from .planning_panel import PlanningPanel

FORMAT_LABELS = {"qgc": "QGroundControl .plan", "wpl": "MAVLink WPL", "geojson": "GeoJSON", "kml": "KML"}
"""How the format dropdown names each format."""


@dataclass
class MissionPanel:
    """The mission GUI."""

    planner: viser.GuiDropdownHandle
    """Whose path of the current pair to export."""
    format: viser.GuiDropdownHandle
    """Which file (labels of :data:`FORMAT_LABELS`)."""
    altitude: viser.GuiDropdownHandle
    """``amsl``, ``relative`` (to home) or ``terrain``."""
    button: viser.GuiButtonHandle
    """Asks the server and sends the file to the browser."""
    status: viser.GuiMarkdownHandle
    """What happened, or why there is no mission."""


def mission_file(client: NoeClient, reply: PlanReply, fmt: str, altitude: str) -> tuple[str, bytes]:
    """(file name, content) of ``reply``'s path as a mission in ``fmt``, made by the server."""
    request = MissionRequest.from_dict({"path": MissionPath.from_dict(reply.to_dict()).to_dict(), "format": fmt,
                                        "altitude": altitude})
    return f"noe-{reply.planner}-mission{MISSION_SUFFIXES[fmt]}", client.mission(request).encode()


def add_mission_panel(server: viser.ViserServer, client: NoeClient, planning: PlanningPanel,
                      planners: list[Planner], geo_referenced: bool) -> MissionPanel:
    """The Mission folder: planner, format, altitude and a Download button."""
    labels = {label: fmt for fmt, label in FORMAT_LABELS.items() if fmt in MISSION_FORMATS}
    with server.gui.add_folder("Mission"):
        planner = server.gui.add_dropdown("Path of", tuple(planners), initial_value=planners[0])
        fmt = server.gui.add_dropdown("Format", tuple(labels), initial_value=next(iter(labels)))
        altitude = server.gui.add_dropdown("Altitudes", ALTITUDE_REFERENCES, initial_value="amsl")
        button = server.gui.add_button("Download mission", icon=viser.Icon.DOWNLOAD, disabled=not geo_referenced)
        status = server.gui.add_markdown(
            "Plan, then download a planner's path for an autopilot or a GIS." if geo_referenced else
            "This terrain has no geo-reference (no CRS), so there is no lon/lat to write: import the DEM with "
            "`noe terrain import` and serve that.")

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        name = planner.value
        with planning.lock:
            reply = planning.replies.get(name)
        if reply is None or len(reply.waypoints) < 2:
            status.content = f"No {name} path for this pair yet: plan first."
            return
        chosen, reference = labels[fmt.value], altitude.value
        status.content = f"Asking the server for the {name} mission..."

        def fetch() -> None:
            try:
                filename, content = mission_file(client, reply, chosen, reference)
            except NoeError as exc:
                status.content = f"**No mission:** {exc}"
                return
            if event.client is not None:
                event.client.send_file_download(filename, content, save_immediately=True)
            status.content = f"Sent `{filename}` ({len(content):,} bytes)."

        threading.Thread(target=fetch, name="noe-mission", daemon=True).start()

    return MissionPanel(planner, fmt, altitude, button, status)
