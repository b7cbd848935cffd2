"""Parameters screen: reads every live service's ``config`` queryable and edits it in a form.

Each service gets a section (its ``config/describe`` gives types, bounds, choices and
help); "Apply" sends only the changed fields as one JSON patch. The service validates
the whole patch; its error (naming the field) is shown inline under the section and
next to that field.
"""

from __future__ import annotations

import re

from rich.text import Text
from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, Select, Static, Switch

SKIP_SERVICES = ("tui", "test")
_FIELD_RE = re.compile(r"config '([^']+)'")


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", text)


def widget_id(service: str, name: str) -> str:
    """Id of a parameter's editor (its error label is ``ID-err``)."""
    return f"p-{_safe(service)}-{_safe(name)}"


def apply_id(service: str) -> str:
    return f"apply-{_safe(service)}"


def result_id(service: str) -> str:
    return f"result-{_safe(service)}"


def parse_value(text: str, type_name: str):
    """Form text -> value of the parameter's type; ValueError with a short reason."""
    text = text.strip()
    if type_name == "float":
        try:
            return float(text)
        except ValueError:
            raise ValueError("must be a number") from None
    if type_name == "int":
        try:
            return int(text)
        except ValueError:
            raise ValueError("must be a whole number") from None
    return text


def _set_error(label: Label, text: str) -> None:
    label.update(text)
    label.set_class(bool(text), "shown")


class ParamsScreen(ModalScreen[None]):
    BINDINGS = [Binding("escape", "close", "close")]

    def __init__(self, bridge, services: list[str]) -> None:
        super().__init__()
        self.bridge = bridge
        self.services = [s for s in sorted(services) if s not in SKIP_SERVICES]
        self.specs: dict[str, dict] = {}

    def compose(self) -> ComposeResult:
        with Vertical(id="params-box", classes="dialog"):
            yield Static("[b]Parameters[/b] of the live services   (esc closes)", classes="title")
            yield Label("reading configs ...", id="params-status")
            yield VerticalScroll(id="params-form")

    def on_mount(self) -> None:
        self._load()

    @work(thread=True, exclusive=True, group="params-load", exit_on_error=False)
    def _load(self) -> None:
        from concurrent.futures import ThreadPoolExecutor

        def one(service: str) -> dict | None:
            try:
                return self.bridge.describe_config(service, timeout_s=1.5)
            except Exception as exc:  # noqa: BLE001 - a dead service, a bad reply: show and go on
                return {"__error__": str(exc)}

        with ThreadPoolExecutor(max_workers=max(1, min(8, len(self.services)))) as pool:
            answers = list(pool.map(one, self.services))  # in parallel: a silent service costs one timeout
        specs = {service: spec for service, spec in zip(self.services, answers) if spec}
        self.app.call_from_thread(self._build, specs)

    def _build(self, specs: dict[str, dict]) -> None:
        if not self.is_mounted:  # closed before the services answered
            return
        self.specs = {s: v for s, v in specs.items() if "__error__" not in v}
        form = self.query_one("#params-form", VerticalScroll)
        status = self.query_one("#params-status", Label)
        if not specs:
            status.update("no live service answers on its config queryable")
            return
        for service, spec in specs.items():
            try:
                section = self._section(service, spec)
            except Exception as exc:  # noqa: BLE001 - a malformed describe reply: say so, build the others
                self.specs.pop(service, None)
                section = Vertical(Static(Text(service, style="bold"), classes="param-service"),
                                   Label(f"unusable config description: {type(exc).__name__}: {exc}",
                                         classes="error", markup=False), classes="param-section")
            form.mount(section)
        status.update(f"{len(self.specs)} service(s); edit and press Apply")

    def _section(self, service: str, spec: dict) -> Vertical:
        """One service's form section (raises on a malformed description)."""
        children = [Static(Text(service, style="bold"), classes="param-service")]
        if "__error__" in spec:
            children.append(Label(spec["__error__"], classes="error", markup=False))
            return Vertical(*children, classes="param-section")
        for name, p in spec.items():
            if not isinstance(p, dict):
                continue
            wid = widget_id(service, name)
            value = p.get("value")
            kind = p.get("type", type(value).__name__)
            if kind == "bool":
                editor = Switch(value=bool(value), id=wid)
            elif p.get("choices"):
                editor = Select([(Text(str(c)), c) for c in p["choices"]], value=value, allow_blank=False, id=wid)
            else:
                editor = Input(value=str(value), id=wid)
            bounds = ""
            if p.get("min") is not None or p.get("max") is not None:
                lo = "" if p.get("min") is None else p["min"]
                hi = "" if p.get("max") is None else p["max"]
                bounds = f" [{lo}..{hi}]"
            if p.get("unit"):
                bounds += f" {p['unit']}"
            if p.get("read_only"):
                bounds += " (read-only: safety limit)"
                editor.disabled = True
            children.append(Horizontal(
                Label(name, classes="param-name", markup=False), editor,
                Label(f"{p.get('help', '')}{bounds}", classes="param-help", markup=False),
                classes="param-row"))
            children.append(Label("", id=wid + "-err", classes="error param-err", markup=False))
        children.append(Horizontal(Button("Apply", id=apply_id(service), variant="primary"),
                                   Label("", id=result_id(service), markup=False),
                                   classes="buttons"))
        return Vertical(*children, classes="param-section", id=f"sec-{_safe(service)}")

    def _service_of_button(self, button_id: str) -> str | None:
        for service in self.specs:
            if apply_id(service) == button_id:
                return service
        return None

    @on(Button.Pressed)
    def apply_pressed(self, event: Button.Pressed) -> None:
        service = self._service_of_button(event.button.id or "")
        if service is not None:
            self.apply(service)

    def collect_patch(self, service: str) -> dict | None:
        """Changed fields of a section; None (errors shown) if a field does not parse."""
        patch = {}
        ok = True
        for name, p in self.specs[service].items():
            wid = widget_id(service, name)
            widgets = self.query(f"#{wid}")
            if not widgets:
                continue
            editor = widgets.first()
            err = self.query_one(f"#{wid}-err", Label)
            _set_error(err, "")
            kind = p.get("type", "")
            if isinstance(editor, Switch):
                value = editor.value
            elif isinstance(editor, Select):
                value = editor.value
            else:
                try:
                    value = parse_value(editor.value, kind)
                except ValueError as exc:
                    _set_error(err, f"{name}: {exc}")
                    ok = False
                    continue
            if value != p.get("value"):
                patch[name] = value
        return patch if ok else None

    def apply(self, service: str) -> None:
        result = self.query_one(f"#{result_id(service)}", Label)
        patch = self.collect_patch(service)
        if patch is None:
            result.update("fix the fields marked above")
            result.set_class(True, "error")
            return
        if not patch:
            result.update("nothing changed")
            result.set_class(False, "error")
            return
        result.update("applying ...")
        result.set_class(False, "error")
        self._send(service, patch)

    @work(thread=True, group="params-apply", exit_on_error=False)
    def _send(self, service: str, patch: dict) -> None:
        try:
            values = self.bridge.get_config(service, patch, timeout_s=2.0)
        except Exception as exc:  # noqa: BLE001 - the service refused: show its reason inline
            self.app.call_from_thread(self._applied, service, None, str(exc))
            return
        if values is None:
            self.app.call_from_thread(self._applied, service, None, f"{service} did not answer")
            return
        self.app.call_from_thread(self._applied, service, values, "")

    def _applied(self, service: str, values: dict | None, error: str) -> None:
        if not self.is_mounted:
            return
        result = self.query_one(f"#{result_id(service)}", Label)
        if values is None:
            result.update(error)
            result.set_class(True, "error")
            m = _FIELD_RE.search(error)
            if m and m.group(1) in self.specs.get(service, {}):
                _set_error(self.query_one(f"#{widget_id(service, m.group(1))}-err", Label), error)
            return
        for name, value in values.items():
            if isinstance(self.specs.get(service, {}).get(name), dict):
                self.specs[service][name]["value"] = value
        result.update("applied ✓")
        result.set_class(False, "error")

    def action_close(self) -> None:
        self.dismiss(None)
