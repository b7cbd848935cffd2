"""Initial pose (RViz's "2D Pose Estimate"): type "x y [θ°]" in the map frame; the TUI publishes it
on ``{ns}/initialpose`` and SLAM verifies it around that pose, then tracks from there."""

from __future__ import annotations

import math

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, Static

from .goal_input import parse_goal


def parse_pose_text(text: str, default_theta_rad: float = 0.0) -> tuple[float, float, float]:
    """ "x y" or "x y theta_deg" -> (x [m], y [m], theta [rad]); ValueError with a readable reason."""
    goal = parse_goal(text)
    theta = goal.theta if goal.theta is not None else default_theta_rad
    return goal.x, goal.y, math.atan2(math.sin(theta), math.cos(theta))


class InitialPoseScreen(ModalScreen[tuple[float, float, float] | None]):
    """Returns (x, y, theta) typed, or None on escape."""

    BINDINGS = [Binding("escape", "cancel", "cancel")]

    def __init__(self, initial: str = "", default_theta_rad: float = 0.0) -> None:
        super().__init__()
        self.initial = initial
        self.default_theta_rad = default_theta_rad

    def compose(self) -> ComposeResult:
        with Vertical(id="pose-box", classes="dialog"):
            yield Static("[b]Initial pose[/b] of the robot, map frame: x y [θ°]   (enter sets, esc cancels)",
                         classes="title")
            yield Input(value=self.initial, placeholder="e.g. 2.0 1.5 90", id="pose-text")
            yield Label("", id="pose-error", classes="error", markup=False)

    @on(Input.Submitted, "#pose-text")
    def submit(self, event: Input.Submitted) -> None:
        try:
            pose = parse_pose_text(event.value, self.default_theta_rad)
        except ValueError as exc:
            self.query_one("#pose-error", Label).update(str(exc))
            return
        self.dismiss(pose)

    def action_cancel(self) -> None:
        self.dismiss(None)
