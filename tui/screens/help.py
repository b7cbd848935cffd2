"""Help screen: every key of the map screen."""

from __future__ import annotations

from rich.table import Table
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

HELP_ROWS: tuple[tuple[str, str], ...] = (
    ("↑ / ↓", "drive forward / back (hold: key-repeat keeps driving)"),
    ("← / →", "strafe left / right (omni base) or turn (diff base)"),
    ("a / d", "rotate left (CCW) / right"),
    ("space, k", "stop now"),
    ("q / z", "all speeds ×1.1 / ÷1.1"),
    ("w / x", "linear speed ×1.1 / ÷1.1"),
    ("e / c", "angular speed ×1.1 / ÷1.1"),
    ("click", "send a goal there (distance tool: place a point)"),
    ("g", "type a goal: x y [θ°]"),
    ("X", "cancel the goal"),
    ("i", "set the robot's pose by hand: x y [θ°] (SLAM initialpose, e.g. after a kidnap)"),
    ("E", "start / stop autonomous exploration (lasernav explore)"),
    ("m", "distance tool on/off (two clicks -> metres)"),
    ("+ / -, wheel", "zoom in / out"),
    ("H J K L, drag", "pan (vim directions), mouse drag"),
    ("f", "follow the robot"),
    ("0", "fit the map"),
    ("t", "true map and true pose overlay (simulator)"),
    ("o", "planner cell grid overlay"),
    ("s", "scan points on/off"),
    ("p", "parameters of the live services"),
    ("ctrl+s", "save the SLAM map"),
    ("?", "this help"),
    ("ctrl+q", "quit"),
)


def help_table() -> Table:
    table = Table(box=None, padding=(0, 2), show_header=False)
    table.add_column(style="bold #8ab4f8", no_wrap=True)
    table.add_column()
    for key, what in HELP_ROWS:
        table.add_row(key, what)
    return table


class HelpScreen(ModalScreen[None]):
    BINDINGS = [Binding("escape,question_mark,q", "app.pop_screen", "close")]

    def compose(self) -> ComposeResult:
        with VerticalScroll(id="help-box", classes="dialog"):
            yield Static("[b]lasernav keys[/b]  (esc closes)", classes="title")
            yield Static(help_table())
