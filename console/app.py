"""The console: one viser page, built from its panels, speaking to ``noe serve`` over zenoh.

    from console.app import NoeConsole
    console = NoeConsole.connect("tcp/127.0.0.1:7447", port=8080)   # returns once the page is up
    ...
    console.close()

It asks the server for its health (which planners are loaded) and its terrain grid at start-up,
then draws the terrain, and adds the panels: start and goal, observers, plan and compare, fly,
what each policy saw, and missions to download. Nothing here imports ``models``: a planner missing from the server's health is
simply not offered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from server.client import NoeClient
from server.messages import PLANNERS, Health, Planner, PlanReply, TerrainReply
from terrains.errors import NoeError

from .flight_panel import FlightPanel, add_flight_panel
from .mission_panel import MissionPanel, add_mission_panel
from .observer_panel import ObserverPanel, add_observer_panel
from .page_access import open_page
from .picking import Picker, add_picker
from .planning_panel import PlanningPanel, add_planning_panel
from .policy_panel import PolicyView, add_policy_views, show_policy_reply
from .terrain_panel import TerrainPanel, add_terrain_panel, overview_camera, received_terrain

DEFAULT_EXPERT_TIME_S = 10.0
"""Expert budget per console request: long enough for a good path, short enough to wait for."""


@dataclass
class NoeConsole:
    """A running console: the viser server, the server client and the panels' handles."""

    server: viser.ViserServer
    """The page."""
    client: NoeClient
    """The planning server's client (one zenoh session)."""
    health: Health
    """The server's health at start-up."""
    terrain: TerrainPanel
    """The terrain mesh and overlays."""
    picker: Picker
    """Start and goal."""
    planning: PlanningPanel
    """Plan and compare."""
    policies: dict[str, PolicyView]
    """What each loaded policy saw, by name."""
    flight: FlightPanel
    """Fly and watch."""
    observers: ObserverPanel
    """Observers, their viewshed and what they see of each path."""
    mission: MissionPanel
    """Download a planner's path as a mission file."""

    @classmethod
    def connect(
        cls, endpoint: str = "tcp/127.0.0.1:7447", prefix: str = "noe", *, host: str = "127.0.0.1",
        port: int = 8080, expert_time_s: float = DEFAULT_EXPERT_TIME_S, token: str | None = None,
        zenoh_config: str = "",
    ) -> NoeConsole:
        """Connect to the planning server, fetch its terrain and open the page. With a ``token``, the
        server is sent it and the page asks for it (:mod:`console.page_access`); ``zenoh_config``
        names a zenoh config file (TLS) for the session to the server."""
        if not expert_time_s > 0:
            raise NoeError(f"expert time budget must be positive, got {expert_time_s}")
        client = NoeClient(endpoint, prefix, token=token, zenoh_config=zenoh_config)
        try:
            health = client.health()
            planners = [p for p in PLANNERS if p in health.planners]
            if not planners:
                raise NoeError(f"the server at {endpoint} has no planner loaded ({health.missing})")
            reply = client.terrain()
            return cls._open_page(client, health, planners, reply, host=host, port=port,
                                  expert_time_s=expert_time_s, token=token)
        except BaseException:
            client.close()
            raise

    @classmethod
    def _open_page(
        cls, client: NoeClient, health: Health, planners: list[Planner], reply: TerrainReply, *, host: str,
        port: int, expert_time_s: float, token: str | None,
    ) -> NoeConsole:
        """Start the viser server and build the panels, in the order they appear in the GUI."""
        emap = received_terrain(reply)
        server = open_page(host, port, token, label="noe console", verbose=False)
        server.scene.set_up_direction("+z")
        position, look_at = overview_camera(emap)
        server.initial_camera.position = tuple(position)
        server.initial_camera.look_at = tuple(look_at)
        server.initial_camera.far = 10.0 * float(np.linalg.norm(position - look_at))  # the default clips big maps
        server.gui.configure_theme(control_width="large")
        server.gui.add_markdown(f"**noe** · terrain `{reply.terrain_id}` · planners: {', '.join(planners)}")
        policies: dict[str, PolicyView] = {}
        panels: list[PlanningPanel] = []

        def on_reply(plan: PlanReply) -> None:
            if plan.planner in policies:
                show_policy_reply(server, policies[plan.planner], plan)

        def clear_plans() -> None:
            for panel in panels:
                panel.clear()
            for view in policies.values():
                view.clear_modes()

        observers: list[ObserverPanel] = []
        picker = add_picker(server, emap, on_change=clear_plans, on_reset=clear_plans,
                            enabled=lambda: not observers[0].placing_observers())
        observers.append(add_observer_panel(server, emap, on_change=clear_plans))
        panels.append(add_planning_panel(server, client, picker.picks, planners, expert_time_s=expert_time_s,
                                         on_reply=on_reply, observers=observers[0]))
        flight = add_flight_panel(server, client, emap, picker.picks, planners, expert_time_s=expert_time_s,
                                  guard=panels[0].guard)
        policies.update(add_policy_views(server, [p for p in planners if p != "expert"]))
        mission = add_mission_panel(server, client, panels[0], planners, emap.geo is not None)
        terrain = add_terrain_panel(server, emap, reply.train_rects, reply.unseen_rects)
        return cls(server, client, health, terrain, picker, panels[0], policies, flight, observers[0], mission)

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def close(self) -> None:
        """Stop the redraw thread, the page and the zenoh session."""
        self.flight.stop.set()
        self.server.stop()
        self.client.close()

