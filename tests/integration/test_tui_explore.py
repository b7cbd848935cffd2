"""The TUI's E key against a real `lasernav explore` on a real router: start, status in the panel, stop."""

from __future__ import annotations

import pytest

from schemas import ExploreStatus, keys
from tests.conftest import open_client_bus
from tests.helpers import Collector, wait_for
from tests.integration.tui_support import run, until
from tui.app import TuiOptions, make_app
from tui.widgets.side_panel import format_state

pytestmark = pytest.mark.integration


def test_explore_key_starts_and_stops_and_the_panel_shows_it(router, services, client):
    status = Collector(ExploreStatus)
    client.bus.subscribe(keys.EXPLORE_STATUS, ExploreStatus, status)
    cancels = []
    client.bus.subscribe_raw(keys.GOAL_CANCEL, cancels.append)
    services.start("explore")
    wait_for(lambda: "explore" in client.bus.alive_services(timeout_s=0.5), 30.0, what="explore liveliness")
    tui_bus = open_client_bus(router, name="tui")

    async def scenario():
        app = make_app(tui_bus, TuiOptions())
        async with app.run_test(size=(120, 40)) as pilot:
            await until(pilot, lambda: app.ui.explore is not None, 15.0, "the latched explore status")
            assert app.ui.explore.state == "idle"
            await pilot.press("E")
            await until(pilot, lambda: app.ui.explore.state == "exploring", 15.0, "exploring")
            text = format_state(app.ui, {}, 0.0).plain
            assert "EXPLORE exploring" in text and "waiting for" in text  # no map, no pose yet
            await pilot.press("E")
            await until(pilot, lambda: app.ui.explore.state == "stopped", 15.0, "stopped")
            await until(pilot, lambda: cancels, 5.0, "a goal cancel")

    try:
        run(scenario())
    finally:
        tui_bus.close()
    # the test's own subscriber hears it too (it may lag the TUI's)
    wait_for(lambda: status.last is not None and status.last.state == "stopped", 10.0,
             what="stopped as the last explore status")
