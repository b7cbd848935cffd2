"""Parameters screen with a fake bridge: one malformed config description does not empty the form."""

from __future__ import annotations

import asyncio

from textual.app import App

from tui.screens.params import ParamsScreen, apply_id, result_id, widget_id


class FakeBridge:
    def describe_config(self, service: str, timeout_s: float = 1.0) -> dict:
        if service == "bad":  # a value outside its choices, choices that are not a list
            return {"h": {"value": "zzz", "type": "str", "choices": ["x", "y"]}, "n": {"value": 1, "choices": 5}}
        return {"k": {"value": 1.0, "type": "float", "min": 0.0, "max": 5.0, "help": "a number"}, "junk": 3}

    def get_config(self, service: str, patch: dict | None = None, timeout_s: float = 2.0) -> dict:
        return {"k": patch["k"], "junk": 4}


class Host(App):
    def on_mount(self) -> None:
        self.push_screen(ParamsScreen(FakeBridge(), ["bad", "good"]))


async def _until(pilot, predicate, timeout_s: float = 5.0):
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        assert loop.time() < deadline, "timed out"
        await pilot.pause(0.02)


def test_malformed_description_shows_an_error_and_the_other_services_still_work():
    async def scenario():
        app = Host()
        async with app.run_test(size=(120, 40)) as pilot:
            screen = app.screen
            field = widget_id("good", "k")
            await _until(pilot, lambda: screen.query(f"#{field}"))
            assert "bad" not in screen.specs
            errors = " ".join(str(label.render()) for label in screen.query(".error"))
            assert "unusable config description" in errors
            screen.query_one(f"#{field}").value = "2.5"
            screen.apply("good")
            await _until(pilot, lambda: "applied" in str(screen.query_one(f"#{result_id('good')}").render()))
            assert screen.specs["good"]["k"]["value"] == 2.5
            assert not screen.query(f"#{apply_id('bad')}")
            assert app.return_code is None

    asyncio.run(scenario())
