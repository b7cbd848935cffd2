"""The TUI's exploration pieces: side-panel block, the E key and its help row."""

from schemas import ExploreStatus, keys
from tui.app import LasernavApp
from tui.bridge import EVENTS, LATE_JOIN
from tui.screens.help import HELP_ROWS
from tui.state import UiState
from tui.widgets.side_panel import format_state


def test_side_panel_shows_the_exploration():
    ui = UiState(explore=ExploreStatus(stamp=1.0, state="exploring", frontiers=7, explored_m2=123.45,
                                       distance_m=42.25, message="frontier at (1.00, 2.00)"))
    text = format_state(ui, {}, 0.0).plain
    for needle in ("EXPLORE exploring", "7 frontiers", "123.5 m²", "driven 42.2 m", "frontier at (1.00, 2.00)"):
        assert needle in text, needle
    assert "EXPLORE" not in format_state(UiState(), {}, 0.0).plain


def test_explore_key_status_subscription_and_help():
    assert any(b.key == "E" and b.action == "explore" for b in LasernavApp.BINDINGS)
    assert any(key == "E" for key, _what in HELP_ROWS)
    assert EVENTS[keys.EXPLORE_STATUS] is ExploreStatus and keys.EXPLORE_STATUS in LATE_JOIN
