"""tui/goal_check.py: the reason a goal cannot work, from the SLAM map's classes."""

from __future__ import annotations

import numpy as np

from tui import render
from tui.goal_check import goal_problem
from tui.state import UiState
from tui.widgets.side_panel import PANEL_COLUMNS, format_state
from schemas import NavStatus


def room() -> np.ndarray:
    """10 m x 10 m at 0.1 m: free room, walls round it, a closed 1 m box at (6..7, 6..7) with unknown
    inside, an unknown strip at the top (y > 9) and an occupied pillar at (2, 8)."""
    c = np.full((100, 100), render.FREE, np.uint8)
    c[0, :] = c[-1, :] = c[:, 0] = c[:, -1] = render.OCCUPIED
    c[60:71, 60:71] = render.OCCUPIED
    c[61:70, 61:70] = render.UNKNOWN
    c[90:99, 1:99] = render.UNKNOWN
    c[80, 20] = render.OCCUPIED
    return c


def test_free_goal_is_fine():
    assert goal_problem(room(), 0.1, 0.0, 0.0, (3.0, 3.0), (1.0, 1.0)) is None


def test_goal_on_a_wall_and_inside_a_closed_box_say_inside_an_obstacle():
    assert "inside an obstacle" in goal_problem(room(), 0.1, 0.0, 0.0, (2.05, 8.05), (1.0, 1.0))
    assert "inside an obstacle" in goal_problem(room(), 0.1, 0.0, 0.0, (6.5, 6.5), (1.0, 1.0))


def test_goal_outside_and_in_unknown():
    assert "outside the map" in goal_problem(room(), 0.1, 0.0, 0.0, (-3.0, -3.0))
    assert "unexplored" in goal_problem(room(), 0.1, 0.0, 0.0, (5.0, 9.5), (1.0, 1.0))


def test_goal_walled_off_from_the_robot():
    c = room()
    c[:, 50] = render.OCCUPIED  # a wall splits the room
    assert "walled off" in goal_problem(c, 0.1, 0.0, 0.0, (8.0, 2.0), (1.0, 1.0))


def test_side_panel_lines_fit_with_long_goal_and_many_replans():
    state = UiState(nav=NavStatus(stamp=0.0, state="navigating", goal={"x": -10.0, "y": -12.5}, remaining_m=3.0,
                                  replans=279, message=""))
    lines = format_state(state, {}, 0.0).plain.splitlines()
    goal_lines = [line for line in lines if "goal" in line or "replans" in line]
    assert goal_lines and all(len(line) <= PANEL_COLUMNS for line in goal_lines), goal_lines
    assert any("replans 279" in line for line in lines)


def test_side_panel_flags_shared_keys():
    text = format_state(UiState(shared_keys={"scan": 2}), {}, 0.0).plain
    assert "PUBLISHERS" in text and "scan: 2 sources" in text


def test_save_reply_is_told_in_words():
    import json

    from tui.screens.save_map import describe_save_reply

    text = describe_save_reply(json.dumps({"pgm": "/m/office.pgm", "yaml": "/m/office.yaml", "width": 400,
                                           "height": 300}).encode())
    assert text == "office.pgm + office.yaml (400 x 300 cells) in /m"
    assert describe_save_reply(b"plain text") == "plain text"


def test_previous_goals_remaining_is_not_shown_for_a_new_goal():
    from tui.state import RemainingWatch

    def nav(x, remaining):
        return NavStatus(stamp=0.0, state="navigating", goal={"x": x, "y": 0.0}, remaining_m=remaining, replans=1,
                         message="")

    watch = RemainingWatch()
    first = nav(1.0, 4.0)
    assert not watch.stale(first, None)
    second = nav(5.0, 4.0)  # new goal, the planner still reports the old goal's 4.0 m
    assert watch.stale(second, first)
    state = UiState(nav=second, remaining_stale=True)
    assert "… m left" in format_state(state, {}, 0.0).plain
    assert not watch.stale(nav(5.0, 7.5), second)  # its own figure arrived
    assert not watch.stale(nav(5.0, 4.0), nav(5.0, 7.5))  # same goal: a real 4.0 m is shown
