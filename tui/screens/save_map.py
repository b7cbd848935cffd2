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


CLOSE_AFTER_SAVE_S = 2.0  # the dialog shows the result this long, then closes (the notification stays)


def describe_save_reply(payload: bytes) -> str:
    """SLAM's JSON save reply -> 'NAME.pgm + NAME.yaml (W x H cells) in DIR'; other text as it is."""
    import json
    import os

    try:
        body = json.loads(payload)
    except (ValueError, UnicodeDecodeError):
        return payload.decode("utf-8", "replace")[:200]
    if not isinstance(body, dict) or not isinstance(body.get("pgm"), str):
        return json.dumps(body)[:200]
    files = [os.path.basename(body[k]) for k in ("pgm", "yaml", "state", "slam") if isinstance(body.get(k), str)]
    size = f" ({body['width']} x {body['height']} cells)" if "width" in body and "height" in body else ""
    return f"{' + '.join(files)}{size} in {os.path.dirname(body['pgm']) or '.'}"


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
        self.app.call_from_thread(self._saved, reply)

    def _saved(self, reply: str) -> None:
        """Success: the readable answer in the dialog and as a notification, then the dialog closes."""
        self._show(f"saved: {reply}", False)
        if self.is_mounted:
            self.app.notify(f"map saved: {reply}", title="SLAM", timeout=8)
            self.set_timer(CLOSE_AFTER_SAVE_S, lambda: self._close_after_save(reply))

    def _close_after_save(self, reply: str) -> None:
        if self.is_mounted and self.app.screen is self:
            self.dismiss(reply)  # not awaited: called from a timer

    def _show(self, text: str, error: bool = False) -> None:
        if not self.is_mounted:  # closed before SLAM answered
            return
        label = self.query_one("#save-result", Label)
        label.update(text)
        label.set_class(error, "error")
        label.set_class(not error, "ok")
