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


class LimitsBridge(FakeBridge):
    def describe_config(self, service: str, timeout_s: float = 1.0) -> dict:
        return {"max_vx_mps": {"value": 0.5, "type": "float", "min": 0.0, "max": 2.0, "unit": "m/s",
                               "read_only": True, "help": "|vx| limit"},
                "noise_m": {"value": 0.01, "type": "float", "min": 0.0, "max": 0.2, "unit": "m", "help": "noise"}}


def test_ranges_units_and_read_only_limits_are_shown():
    class LimitsHost(App):
        def on_mount(self) -> None:
            self.push_screen(ParamsScreen(LimitsBridge(), ["sim"]))

    async def scenario():
        app = LimitsHost()
        async with app.run_test(size=(140, 40)) as pilot:
            screen = app.screen
            await _until(pilot, lambda: screen.query(f"#{widget_id('sim', 'noise_m')}"))
            helps = " ".join(str(label.render()) for label in screen.query(".param-help"))
            assert "[0.0..2.0] m/s (read-only: safety limit)" in helps and "[0.0..0.2] m" in helps
            assert screen.query_one(f"#{widget_id('sim', 'max_vx_mps')}").disabled
            assert not screen.query_one(f"#{widget_id('sim', 'noise_m')}").disabled

    asyncio.run(scenario())
