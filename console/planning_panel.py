"""Plan the picked pair with one planner or all of them, and compare what comes back.

Each planner's request runs in its own background thread, so the page stays responsive and a
policy's answer (under a second) shows while the expert (seconds) is still searching.
Every reply carries the pair generation it was asked for: a reply for a pair the user has since
replaced or reset is dropped instead of being drawn over the new one. Every failure — an error
reply (a goal under a ridge), a server that is gone or never answers, or anything else the request
raises — goes to the status line and a notification, never a traceback, and the planner's row
stops saying *planning…*.

Policies are asked for a rollout to the goal (or the paper's single plan) with the chosen guard;
each policy request names its own ``request_id`` and the panel follows its progress
(``noe/plan/progress/<id>``): the table row counts the plans and the path grows as they come.
*Show raw policy waypoints* draws what the policy itself proposed beside the guarded path.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import viser

from server.client import NoeClient
from server.messages import (
    GUARD_NAMES,
    MODES,
    GoalPoint,
    Planner,
    PlanProgress,
    PlanReply,
    PlanRequest,
    StartPose,
)
from terrains.errors import NoeError

from .observer_panel import ObserverPanel, draw_exposed
from .paths import (
    PLANNER_COLORS,
    PLANNER_LABELS,
    RAW_THICKNESS_PX,
    comparison_markdown,
    draw_path,
    legend_markdown,
)
from .picking import StartGoal
from .policy_panel import lighter

ALL_PLANNERS = "all"
"""Dropdown entry that plans with every planner the server has loaded."""


@dataclass
class PlanningPanel:
    """The planning GUI and the replies for the current pair."""

    planner: viser.GuiDropdownHandle
    """Which planner (or all) the Plan button asks."""
    guard: viser.GuiDropdownHandle
    """The guard around the policies' plans (``map``, ``onboard``, ``none``)."""
    mode: viser.GuiDropdownHandle
    """``rollout`` (to the goal) or ``single`` (the paper's one plan) for the policies."""
    show_raw: viser.GuiCheckboxHandle
    """Draw each policy's raw waypoints beside its guarded path."""
    plan_button: viser.GuiButtonHandle
    """Sends the requests."""
    status: viser.GuiMarkdownHandle
    """What is happening, or the last error."""
    legend: viser.GuiMarkdownHandle
    """Colour of each planner's path."""
    table: viser.GuiMarkdownHandle
    """The comparison of the replies for the current pair."""
    replies: dict[str, PlanReply] = field(default_factory=dict)
    """Latest reply per planner for the current pair."""
    pending: set[str] = field(default_factory=set)
    """Planners whose reply for the current pair has not come yet."""
    lines: dict[str, viser.LineSegmentsHandle] = field(default_factory=dict)
    """Each planner's drawn path."""
    raw_lines: dict[str, viser.LineSegmentsHandle] = field(default_factory=dict)
    """Each policy's raw waypoints, drawn while :attr:`show_raw` is ticked."""
    progress: dict[str, str] = field(default_factory=dict)
    """A pending rollout's last progress, in words, for its table row."""
    partial: dict[str, list[list[float]]] = field(default_factory=dict)
    """A pending rollout's path so far, from its progress messages."""
    generation: int = 0
    """Bumped whenever the pair changes; replies for older generations are dropped."""
    notified: set[tuple[int, str]] = field(default_factory=set)
    """(generation, error) already notified: "all" refused for one reason notifies once."""
    lock: threading.Lock = field(default_factory=threading.Lock)
    """Guards the fields above (reply threads and GUI callbacks run concurrently)."""

    def clear(self) -> None:
        """Forget the current pair's plans and remove their paths."""
        with self.lock:
            self.generation += 1
            self.replies.clear()
            self.pending.clear()
            self.progress.clear()
            self.partial.clear()
            for line in [*self.lines.values(), *self.raw_lines.values()]:
                line.remove()
            self.lines.clear()
            self.raw_lines.clear()
            self.table.content = comparison_markdown({})

    def draw_raw(self, server: viser.ViserServer) -> None:
        """Show or hide the policies' raw waypoints, as :attr:`show_raw` says."""
        with self.lock:
            for line in self.raw_lines.values():
                line.remove()
            self.raw_lines.clear()
            if not self.show_raw.value:
                return
            for name, reply in self.replies.items():
                if reply.raw_waypoints and len(reply.raw_waypoints) >= 2:
                    self.raw_lines[name] = draw_path(server, f"/raw/{name}", reply.raw_waypoints,
                                                     lighter(PLANNER_COLORS[name], 0.6), thickness_px=RAW_THICKNESS_PX)


def add_planning_panel(
    server: viser.ViserServer, client: NoeClient, picks: StartGoal, planners: list[Planner], *,
    expert_time_s: float, on_reply: Callable[[PlanReply], None], observers: ObserverPanel | None = None,
) -> PlanningPanel:
    """Add the planner choice, the Plan button, the legend and the comparison table.

    ``planners`` are those the server's health lists; ``on_reply`` gets every reply that is
    drawn (the policy views use it); requests carry the ``observers`` placed, if any.
    """
    with server.gui.add_folder("Plan"):
        options = ([ALL_PLANNERS] if len(planners) > 1 else []) + planners
        planner = server.gui.add_dropdown("Planner", tuple(options), initial_value=options[0])
        guard = server.gui.add_dropdown("Guard", GUARD_NAMES, initial_value="map")
        mode = server.gui.add_dropdown("Policy mode", MODES, initial_value="rollout")
        show_raw = server.gui.add_checkbox("Show raw policy waypoints", initial_value=False)
        plan_button = server.gui.add_button("Plan", icon=viser.Icon.ROUTE)
        status = server.gui.add_markdown("Click a start and a goal on the terrain.")
        legend = server.gui.add_markdown(legend_markdown(planners))
        table = server.gui.add_markdown(comparison_markdown({}))
    panel = PlanningPanel(planner, guard, mode, show_raw, plan_button, status, legend, table)

    @show_raw.on_update
    def _(_: viser.GuiEvent) -> None:
        panel.draw_raw(server)

    @plan_button.on_click
    def _(_: viser.GuiEvent) -> None:
        pair = picks.pair()
        if pair is None:
            status.content = "Pick both a start and a goal first (two clicks on the terrain)."
            return
        chosen = planners if planner.value == ALL_PLANNERS else [p for p in planners if p == planner.value]
        with panel.lock:
            generation = panel.generation
            panel.pending.update(chosen)
            table.content = comparison_markdown(panel.replies, tuple(panel.pending))
        status.content = f"Planning with {', '.join(PLANNER_LABELS[p] for p in chosen)}…"
        start, goal = pair
        for name in chosen:
            policy = name != "expert"
            request = PlanRequest(
                name, StartPose(float(start[0]), float(start[1])), GoalPoint(float(goal[0]), float(goal[1])),
                timeout_s=expert_time_s if name == "expert" else None, include_images=policy,
                observers=None if observers is None else observers.specs(),
                mode=mode.value if policy else None, guard=guard.value,
                request_id=f"console-{uuid.uuid4().hex[:12]}" if policy else None,
            )
            threading.Thread(
                target=_plan_in_background, args=(server, client, panel, request, generation, on_reply, observers),
                name=f"noe-console-plan-{name}", daemon=True,
            ).start()

    return panel


def _plan_in_background(
    server: viser.ViserServer, client: NoeClient, panel: PlanningPanel, request: PlanRequest,
    generation: int, on_reply: Callable[[PlanReply], None], observers: ObserverPanel | None = None,
) -> None:
    """One request: ask the server (following a rollout's progress), then draw and tabulate the
    answer (or show its error)."""
    name = request.planner
    subscriber = None
    if request.request_id is not None:
        subscriber = client.subscribe_progress(
            request.request_id, lambda p: _show_progress(server, panel, p, generation))
    try:
        reply = client.plan(request)
    except Exception as exc:  # noqa: BLE001 (whatever failed, the page must say so and stop waiting)
        message = str(exc) if isinstance(exc, NoeError) else f"{type(exc).__name__}: {exc}"
        _show_failure(server, panel, name, generation, message)
        return
    finally:
        if subscriber is not None:
            client.unsubscribe(subscriber)
    exposed = observers.exposed_segments(reply.waypoints) if observers is not None and reply.exposure else None
    with panel.lock:
        if generation != panel.generation:
            return
        panel.pending.discard(name)
        panel.progress.pop(name, None)
        panel.partial.pop(name, None)
        panel.replies[name] = reply
        if len(reply.waypoints) >= 2:
            panel.lines[name] = draw_path(server, f"/paths/{name}", reply.waypoints, PLANNER_COLORS[name])
        if exposed is not None and len(exposed):
            panel.lines[f"{name} exposed"] = draw_exposed(server, f"/paths/{name}-exposed", exposed)
        panel.table.content = comparison_markdown(panel.replies, tuple(panel.pending), panel.progress)
        done = not panel.pending
    panel.draw_raw(server)
    if not reply.feasible:
        panel.status.content = f"**{PLANNER_LABELS[name]}** is not feasible: {reply.reason or 'no reason given'}"
    elif done:
        panel.status.content = "Done. Figures are the server's."
    on_reply(reply)


def _show_failure(server: viser.ViserServer, panel: PlanningPanel, name: str, generation: int, message: str) -> None:
    """A request that got no plan: off the pending list, into the status line, and one notification
    per pair and message (``all`` refused for one reason notifies once)."""
    with panel.lock:
        if generation != panel.generation:
            return
        panel.pending.discard(name)
        panel.progress.pop(name, None)
        if panel.partial.pop(name, None) is not None and name in panel.lines:  # a rollout's path so far
            panel.lines.pop(name).remove()
        panel.table.content = comparison_markdown(panel.replies, tuple(panel.pending), panel.progress)
        first = (generation, message) not in panel.notified
        panel.notified.add((generation, message))
    panel.status.content = f"**{PLANNER_LABELS[name]}**: {message}"
    if first:
        for client_handle in server.get_clients().values():
            client_handle.add_notification("The server could not plan", message, color="red",
                                           auto_close_seconds=8.0)


def _show_progress(server: viser.ViserServer, panel: PlanningPanel, progress: PlanProgress, generation: int) -> None:
    """A rollout reported a plan: count it in the table and draw the path so far."""
    name = progress.planner
    with panel.lock:
        if generation != panel.generation or name not in panel.pending:
            return
        path = panel.partial.setdefault(name, [])
        path.extend(progress.waypoints)
        panel.progress[name] = f"plan {progress.plans}, {progress.remaining_m:.0f} m to go…"
        panel.table.content = comparison_markdown(panel.replies, tuple(panel.pending), panel.progress)
        if len(path) >= 2:
            panel.lines[name] = draw_path(server, f"/paths/{name}", np.asarray(path), PLANNER_COLORS[name])
