"""Save the SLAM map: asks for a map name and calls ``{ns}/slam/save`` (SLAM writes NAME.pgm, .yaml
and .slam in its maps directory; a name, not a path)."""

from __future__ import annotations

import time

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, Static


def default_map_path() -> str:
    return time.strftime("slam-%Y%m%d-%H%M%S")


class SaveMapScreen(ModalScreen[str | None]):
    """Dismisses with the reply text on success, None when closed."""

    BINDINGS = [Binding("escape", "close", "close")]

    def __init__(self, save) -> None:
        """``save(path) -> str`` runs on a worker thread; raises ValueError with the service's reason."""
        super().__init__()
        self._save = save

    def compose(self) -> ComposeResult:
        with Vertical(id="save-box", classes="dialog"):
            yield Static("[b]Save the SLAM map[/b]: a name (SLAM writes NAME.pgm/.yaml/.slam in its maps directory)",
                         classes="title")
            yield Input(value=default_map_path(), id="save-path")
            yield Label("", id="save-result", markup=False)
            with Horizontal(classes="buttons"):
                yield Button("Save", id="save-ok", variant="primary")
                yield Button("Close", id="save-close")

    @on(Input.Submitted, "#save-path")
    @on(Button.Pressed, "#save-ok")
    def do_save(self) -> None:
        path = self.query_one("#save-path", Input).value.strip()
        if not path:
            self._show("type a name", error=True)
            return
        self._show(f"saving to {path} ...")
        self._run(path)

    @on(Button.Pressed, "#save-close")
    def action_close(self) -> None:
        self.dismiss(None)

    @work(thread=True, exclusive=True, exit_on_error=False)
    def _run(self, path: str) -> None:
        try:
            reply = self._save(path)
        except Exception as exc:  # ValueError from the service, or no SLAM answering
            self.app.call_from_thread(self._show, str(exc), True)
            return
        self.app.call_from_thread(self._show, f"saved: {reply}", False)

    def _show(self, text: str, error: bool = False) -> None:
        if not self.is_mounted:  # closed before SLAM answered
            return
        label = self.query_one("#save-result", Label)
        label.update(text)
        label.set_class(error, "error")
        label.set_class(not error, "ok")
