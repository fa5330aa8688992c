"""Planned paths in the scene, and the comparison table of their figures.

Each planner has one colour, used for its path, its legend entry and its row of the table. The
figures in the table are the server's (``PlanReply``), never recomputed here, so what the page
shows is what any other client of the server would get.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import viser
from numpy.typing import ArrayLike

from server.messages import PlanReply

PLANNER_COLORS: dict[str, tuple[int, int, int]] = {
    "expert": (230, 120, 20),
    "bc": (40, 110, 255),
    "ours": (20, 175, 70),
}
"""RGB of each planner's path, legend entry and table row."""

PLANNER_LABELS: dict[str, str] = {"expert": "Expert (RRT*)", "bc": "BC", "ours": "Ours"}
"""How each planner is named in the page."""

MAX_DRAWN_SEGMENTS = 2_000
"""Segments sent per path: the expert's 0.15 m samples thinned to this many keep the shape."""

PATH_THICKNESS_PX = 4.0
"""Screen-space line thickness of a path: the same on a 100 m map and an 820 m one."""


def polyline_segments(points: ArrayLike, max_segments: int = MAX_DRAWN_SEGMENTS) -> np.ndarray:
    """(N, 2, 3) consecutive segments through ``points`` (T, 3), thinned to ``max_segments``.

    Thinning keeps the first and last point, so the drawn path still joins start and goal.
    """
    xyz = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if len(xyz) - 1 > max_segments:
        keep = np.unique(np.linspace(0, len(xyz) - 1, max_segments + 1).round().astype(int))
        xyz = xyz[keep]
    if len(xyz) < 2:
        xyz = np.repeat(xyz, 2, axis=0)
    return np.stack([xyz[:-1], xyz[1:]], axis=1)


def draw_path(
    server: viser.ViserServer, name: str, points: ArrayLike, color: tuple[int, int, int],
    *, thickness_px: float = PATH_THICKNESS_PX,
) -> viser.LineSegmentsHandle:
    """Draw ``points`` (T, 3) as one polyline; drawing again under ``name`` replaces it."""
    return server.scene.add_line_segments(name, polyline_segments(points), color, thickness=thickness_px,
                                          thickness_units="screen")


def legend_markdown(planners: Sequence[str]) -> str:
    """A colour legend: one coloured square and name per planner."""
    items = []
    for planner in planners:
        r, g, b = PLANNER_COLORS[planner]
        items.append(f'<span style="color:rgb({r},{g},{b})">&#9632;</span> {PLANNER_LABELS[planner]}')
    return " &nbsp; ".join(items)


INFEASIBLE_COLOR = "#d62728"
"""Red: an answer the server's independent check did not pass."""

RAW_THICKNESS_PX = 1.5
"""Screen-space thickness of a policy's raw (unguarded) waypoints."""


def _number(value: float | None, digits: int = 1) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def feasible_cell(reply: PlanReply) -> str:
    """``yes``, or ``no`` in red (the reason is listed under the table)."""
    return "yes" if reply.feasible else f'<span style="color:{INFEASIBLE_COLOR}">**no**</span>'


def repairs_cell(reply: PlanReply) -> str:
    """What the guard changed, in a few words: plans changed of plans, mean height added."""
    r = reply.repairs
    if r is None:
        return "–"
    if r.plans_changed == 0:
        return f"none of {r.plans}"
    return f"{r.plans_changed} of {r.plans}, {r.mean_height_added_m:+.1f} m"


def comparison_markdown(replies: dict[str, PlanReply], pending: tuple[str, ...] = (),
                        progress: dict[str, str] | None = None) -> str:
    """The comparison panel: one row per planner with the server's figures, and why each
    infeasible answer is infeasible.

    ``pending`` planners get a row saying they are still planning (with ``progress[planner]`` when
    a rollout has reported some). When a reply measured exposure (the request named observers) a
    *seen* column gives its share of length seen and, in brackets, the mean number of observers
    seeing it.
    """
    seen = any(r.exposure is not None for r in replies.values())
    header = (
        "| planner | feasible | guard | changed | length | mean z | mean AGL | min clear | time |"
        + (" seen |" if seen else "") + "\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |" + (" --- |" if seen else "")
    )
    rows, reasons = [], []
    for planner in PLANNER_COLORS:
        if planner in replies:
            r = replies[planner]
            rows.append(
                f"| {PLANNER_LABELS[planner]} | {feasible_cell(r)} | {r.guard or '–'} | {repairs_cell(r)} "
                f"| {_number(r.length_m)} | {_number(r.mean_z_m)} | {_number(r.mean_agl_m)} "
                f"| {_number(r.min_clearance_m)} | {_number(r.planning_time_s, 2)} |"
                + (f" {_seen(r)} |" if seen else "")
            )
            if not r.feasible:
                reasons.append(f'<span style="color:{INFEASIBLE_COLOR}">**{PLANNER_LABELS[planner]}**: '
                               f"{r.reason or 'no reason given'}</span>")
        elif planner in pending:
            rows.append(f"| {PLANNER_LABELS[planner]} | {(progress or {}).get(planner, 'planning…')} "
                        "| | | | | | | |" + (" |" if seen else ""))
    if not rows:
        return "No plans yet: click a start and a goal, then plan."
    note = "; seen: share of length the observers see (mean observers seeing it)" if seen else ""
    note = f"Metres (z absolute, AGL above ground); time in seconds, server-side{note}."
    return "\n".join([header, *rows]) + "\n\n" + "  \n".join([*reasons, note])


def _seen(reply: PlanReply) -> str:
    e = reply.exposure
    if e is None or e.share is None:
        return "–"
    return f"{100 * e.share:.0f} % ({e.mean_observers:.1f})"
