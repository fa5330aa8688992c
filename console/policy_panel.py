"""What a student policy saw and predicted: its two camera images, its predicted depth beside
the rendered one, and its three candidate paths with their predicted collision costs.

The policy flies the mode with the lowest predicted cost (docs/method.md); the page draws every mode, the
chosen one as the planner's thick path and the others thin, and lists the costs with the chosen
row marked, so a user can see when the cost head picked a mode that dips into a hill.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import viser
from matplotlib import colormaps

from server.images import decode_images
from server.messages import PlanReply

from .paths import PLANNER_COLORS, PLANNER_LABELS, draw_path

MODE_THICKNESS_PX = 1.5
"""Screen-space line thickness of the modes that were not chosen."""

DISPLAY_WIDTH_PX = 256
"""Camera images (a few dozen pixels wide at ``lite``) are enlarged to this width for the GUI."""

DEPTH_COLORMAP = "turbo_r"
"""Near is red, far is blue, in both depth images."""


@dataclass
class PolicyView:
    """The GUI of one policy's last plan."""

    modes: viser.GuiMarkdownHandle
    """Table of the modes and their predicted costs."""
    rgb_forward: viser.GuiImageHandle
    """The forward camera image the policy saw."""
    rgb_tilted: viser.GuiImageHandle
    """The camera tilted 30 degrees down."""
    depth: viser.GuiImageHandle
    """Rendered depth (left) beside the predicted depth (right), one colour scale."""
    mode_lines: list[viser.LineSegmentsHandle] = field(default_factory=list)
    """The not-chosen modes drawn in the scene (the chosen one is the planner's path)."""

    def clear_modes(self) -> None:
        for line in self.mode_lines:
            line.remove()
        self.mode_lines.clear()


def enlarged(image: np.ndarray, min_width: int = DISPLAY_WIDTH_PX) -> np.ndarray:
    """``image`` repeated pixel by pixel to at least ``min_width``: the policy's own pixels, visible."""
    factor = max(1, -(-min_width // image.shape[1]))
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def depth_pair_image(truth_m: np.ndarray, predicted_m: np.ndarray, max_m: float) -> np.ndarray:
    """uint8 (H, 2W + gap, 3): ground-truth and predicted depth side by side, one colour scale."""
    cmap = colormaps[DEPTH_COLORMAP]
    scale = max(max_m, 1e-6)
    left = cmap(np.clip(truth_m / scale, 0.0, 1.0))[..., :3]
    right = cmap(np.clip(predicted_m / scale, 0.0, 1.0))[..., :3]
    gap = np.ones((truth_m.shape[0], max(2, truth_m.shape[1] // 16), 3))
    return (np.concatenate([left, gap, right], axis=1) * 255).astype(np.uint8)


def modes_markdown(reply: PlanReply) -> str:
    """The modes and predicted costs, the flown (lowest-cost) one in bold."""
    if not reply.mode_costs:
        return "No modes in this reply."
    lines = ["| mode | predicted cost | |", "| --- | --- | --- |"]
    for m, cost in enumerate(reply.mode_costs):
        chosen = m == reply.chosen_mode
        cell = f"**{cost:.3f}**" if chosen else f"{cost:.3f}"
        lines.append(f"| {m} | {cell} | {'flown' if chosen else ''} |")
    timing = ""
    if reply.render_ms is not None and reply.inference_ms is not None:
        timing = f"\n\nRender {reply.render_ms:.0f} ms, inference {reply.inference_ms:.1f} ms."
    return "\n".join(lines) + timing


def lighter(color: tuple[int, int, int], amount: float = 0.5) -> tuple[int, int, int]:
    """``color`` mixed with white: the not-chosen modes' colour."""
    r, g, b = (int(c + (255 - c) * amount) for c in color)
    return r, g, b


def add_policy_views(server: viser.ViserServer, policies: list[str]) -> dict[str, PolicyView]:
    """One folder per loaded policy, empty until its first plan arrives."""
    blank = np.full((32, 32, 3), 235, dtype=np.uint8)
    views = {}
    for policy in policies:
        with server.gui.add_folder(f"{PLANNER_LABELS[policy]}: what it saw", expand_by_default=False):
            views[policy] = PolicyView(
                modes=server.gui.add_markdown("Plan with this policy to see its modes."),
                rgb_forward=server.gui.add_image(blank, label="forward camera"),
                rgb_tilted=server.gui.add_image(blank, label="tilted camera (30° down)"),
                depth=server.gui.add_image(blank, label="depth: rendered | predicted"),
            )
    return views


def show_policy_reply(server: viser.ViserServer, view: PolicyView, reply: PlanReply) -> None:
    """Fill a policy's folder from its reply and draw its modes in the scene."""
    view.modes.content = modes_markdown(reply)
    if reply.images is not None:
        images = decode_images(reply.images)
        view.rgb_forward.image = enlarged(images["rgb_forward"])
        view.rgb_tilted.image = enlarged(images["rgb_tilted"])
        pair = depth_pair_image(images["depth"], images["predicted_depth"], reply.images.depth_max_m)
        view.depth.image = enlarged(pair, 2 * DISPLAY_WIDTH_PX)
    view.clear_modes()
    color = lighter(PLANNER_COLORS[reply.planner])
    start = np.asarray(reply.waypoints[0]) if reply.waypoints else None
    for m, mode in enumerate(reply.modes or []):
        if m == reply.chosen_mode:
            continue
        points = np.asarray(mode, dtype=np.float64)
        if start is not None:
            points = np.vstack([start, points])
        line = draw_path(server, f"/modes/{reply.planner}/{m}", points, color, thickness_px=MODE_THICKNESS_PX)
        view.mode_lines.append(line)
