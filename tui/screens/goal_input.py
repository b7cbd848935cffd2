"""Goal input: type "x y" (metres, map frame) and optionally a heading in degrees."""

from __future__ import annotations

import math

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, Static

from schemas import Goal


def parse_goal(text: str) -> Goal:
    """ "x y" or "x y theta_deg" (commas allowed) -> Goal; ValueError with a readable reason."""
    parts = text.replace(",", " ").split()
    if len(parts) not in (2, 3):
        raise ValueError("type two or three numbers: x y [θ°]")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"not a number in {text.strip()!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise ValueError("numbers must be finite")
    theta = math.radians(values[2]) if len(values) == 3 else None
    return Goal(x=values[0], y=values[1], theta=theta)


class GoalInputScreen(ModalScreen[Goal | None]):
    """Returns the Goal typed (or None on escape)."""

    BINDINGS = [Binding("escape", "cancel", "cancel")]

    def __init__(self, initial: str = "") -> None:
        super().__init__()
        self.initial = initial

    def compose(self) -> ComposeResult:
        with Vertical(id="goal-box", classes="dialog"):
            yield Static("[b]Goal[/b] in the map frame: x y [θ°]   (enter sends, esc cancels)", classes="title")
            yield Input(value=self.initial, placeholder="e.g. 2.5 1.0  or  2.5 1.0 90", id="goal-text")
            yield Label("", id="goal-error", classes="error", markup=False)

    @on(Input.Submitted, "#goal-text")
    def submit(self, event: Input.Submitted) -> None:
        try:
            goal = parse_goal(event.value)
        except ValueError as exc:
            self.query_one("#goal-error", Label).update(str(exc))
            return
        self.dismiss(goal)

    def action_cancel(self) -> None:
        self.dismiss(None)
