"""The save dialog (Textual pilot): a readable result, a notification, and it closes by itself."""

from __future__ import annotations

import asyncio

from textual.app import App

from tui.screens.save_map import SaveMapScreen


class Host(App):
    def __init__(self, save) -> None:
        super().__init__()
        self.save = save
        self.result = "not closed"

    def on_mount(self) -> None:
        def closed(reply):
            self.result = reply

        self.push_screen(SaveMapScreen(self.save), closed)


async def _until(pilot, predicate, timeout_s: float = 10.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        assert loop.time() < deadline, "timed out"
        await pilot.pause(0.05)


def test_success_notifies_in_words_and_closes():
    names = []

    def save(name: str) -> str:  # what the app's save does, minus the bus: SLAM's reply in words
        names.append(name)
        return f"{name}.pgm + {name}.yaml (400 x 300 cells) in /maps"

    async def scenario():
        app = Host(save)
        async with app.run_test(size=(100, 30)) as pilot:
            await _until(pilot, lambda: isinstance(app.screen, SaveMapScreen))
            app.screen.query_one("#save-path").value = "office"
            app.screen.query_one("#save-ok").press()
            await _until(pilot, lambda: app.result != "not closed")
            assert not isinstance(app.screen, SaveMapScreen)
            assert names == ["office"]
            assert any("map saved: office.pgm + office.yaml" in n.message for n in app._notifications)

    asyncio.run(scenario())


def test_failure_stays_open_with_the_reason():
    def save(name: str) -> str:
        raise ValueError("slam/save: the name must not contain '/'")

    async def scenario():
        app = Host(save)
        async with app.run_test(size=(100, 30)) as pilot:
            await _until(pilot, lambda: isinstance(app.screen, SaveMapScreen))
            app.screen.query_one("#save-path").value = "../x"
            app.screen.query_one("#save-ok").press()
            await _until(pilot, lambda: "must not contain" in str(app.screen.query_one("#save-result").render()))
            assert isinstance(app.screen, SaveMapScreen) and app.result == "not closed"

    asyncio.run(scenario())
