"""The TUI's initial-pose key: `i`, type "x y θ°", enter -> a Pose on {ns}/initialpose."""

from __future__ import annotations

import math

import pytest

from schemas import Pose, keys
from tests.conftest import open_client_bus
from tests.helpers import Collector
from tests.integration.tui_support import run, until
from tui.app import make_app
from tui.screens.initial_pose import InitialPoseScreen, parse_pose_text

pytestmark = pytest.mark.integration


def test_parse_pose_text():
    assert parse_pose_text("1 2 90") == pytest.approx((1.0, 2.0, math.pi / 2))
    assert parse_pose_text("1, 2", 0.3) == pytest.approx((1.0, 2.0, 0.3))
    with pytest.raises(ValueError):
        parse_pose_text("1")


def test_initial_pose_key_publishes_initialpose(router, client):
    got = Collector(Pose)
    client.bus.subscribe(keys.INITIALPOSE, Pose, got)
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus)
        async with app.run_test(size=(120, 40)) as pilot:
            await pilot.press("i")
            assert isinstance(app.screen, InitialPoseScreen)
            await pilot.press(*"4 11 30", "enter")
            await until(pilot, lambda: got.items, 10.0, "initialpose on the bus")

    try:
        run(scenario())
    finally:
        tui_bus.close()
    p = got.items[-1]
    assert (p.x, p.y, p.theta) == pytest.approx((4.0, 11.0, math.radians(30)))
