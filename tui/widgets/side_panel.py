"""Side panel: pose, drive, safety, navigation, SLAM, device, services and per-key rates/ages."""

from __future__ import annotations

import math
import textwrap

from rich.table import Table
from rich.text import Text
from textual.containers import VerticalScroll
from textual.widgets import Static

from schemas import keys

from ..bridge import KeyStats

KEY_LABELS = {
    keys.SCAN: "scan", keys.POSE: "pose", keys.MAP: "map", keys.SIM_TRUTH: "truth", keys.CMD_VEL: "cmd_vel",
    keys.PATH: "path", keys.NAV_STATUS: "nav", keys.PLANNER_CELLS: "cells", keys.A1M8_STATUS: "a1m8",
}
EXPECTED_SERVICES = ("sim", "slam", "planner", "safety")
SAFETY_STYLE = {"ok": "green", "slowed": "bold yellow", "stopped": "bold red", "stale": "bold red"}
NAV_STYLE = {"idle": "dim", "navigating": "bold cyan", "reached": "bold green", "no_path": "bold red",
             "blocked": "bold yellow", "canceled": "yellow"}
EXPLORE_STYLE = {"idle": "dim", "exploring": "bold cyan", "returning": "cyan", "done": "bold green",
                 "stopped": "yellow", "failed": "bold red"}


PANEL_COLUMNS = 29  # text columns inside the 32-wide panel (border, padding, scrollbar)


def _deg(theta: float) -> float:
    return math.degrees(math.atan2(math.sin(theta), math.cos(theta)))


def _age(age_s: float | None) -> str:
    if age_s is None:
        return "—"
    if age_s < 10:
        return f"{age_s:.1f}s"
    if age_s < 600:
        return f"{age_s:.0f}s"
    return f"{age_s / 60:.0f}m"


def format_state(state, stats: dict[str, KeyStats], now_s: float) -> Text:
    """Everything but the key table, as Rich Text; lines fit the 29-column panel."""
    t = Text()
    hs = "bold #8ab4f8"

    if state.pose is not None:
        p = state.pose
        t.append("POSE ", style=hs)
        t.append(f"{p.x:6.2f} {p.y:6.2f} {_deg(p.theta):5.0f}°\n")
        t.append(f" score {p.score:.2f}  update {p.update_ms:.1f} ms\n")
    elif state.truth is None:
        t.append("POSE ", style=hs)
        t.append("none yet\n", style="dim")
    if state.truth is not None:
        tr = state.truth
        t.append("TRUE ", style="bold #ffd600")
        t.append(f"{tr.x:6.2f} {tr.y:6.2f} {_deg(tr.theta):5.0f}°\n", style="#ffd600")
        err = f"err {math.hypot(state.pose.x - tr.x, state.pose.y - tr.y):.2f} m  " if state.pose is not None else ""
        t.append(f" {err}")
        t.append(f"collisions {tr.collisions}\n", style="bold red" if tr.collisions else "")

    t.append("DRIVE ", style=hs)
    t.append(f"{state.kinematics} {state.linear_mps:.2f}m/s {state.angular_radps:.2f}r/s\n")
    vx, vy, wz = state.teleop_cmd
    t.append(f" cmd vx{vx:+.2f} vy{vy:+.2f} wz{wz:+.2f}\n",
             style="bold green" if (vx or vy or wz) else "dim")
    if state.cmd is not None and state.cmd.source != "teleop":
        c = state.cmd
        t.append(f" {c.source[:3]} vx{c.vx:+.2f} vy{c.vy:+.2f} wz{c.wz:+.2f}\n")

    safety = getattr(state, "safety", None)
    if safety is not None:
        t.append("SAFE ", style=hs)
        t.append(safety.state, style=SAFETY_STYLE.get(safety.state, ""))
        t.append(f" {safety.source[:8] or '-'}")
        t.append(f" {safety.nearest_m:.2f}m\n" if 0 <= safety.nearest_m < 100 else "\n")
        if safety.state != "ok" and safety.message:
            for line in textwrap.wrap(safety.message, 27)[:3]:
                t.append(f" {line}\n", style="italic")

    t.append("NAV ", style=hs)
    if state.nav is None:
        t.append("no planner status\n", style="dim")
    else:
        n = state.nav
        t.append(f"{n.state}", style=NAV_STYLE.get(n.state, ""))
        if n.state == "navigating":
            t.append(" … m left" if getattr(state, "remaining_stale", False) else f" {n.remaining_m:.2f} m left")
        t.append("\n")
        goal = f" goal ({n.goal.get('x', 0.0):.2f}, {n.goal.get('y', 0.0):.2f})" if n.goal else ""
        replans = f" replans {n.replans}"
        if goal and len(goal) + len(replans) > PANEL_COLUMNS:  # e.g. (-10.00, -12.50) replans 279
            t.append(goal + "\n")
            goal = ""
        t.append(goal)
        t.append(replans + "\n", style="dim")
        if n.message:
            t.append(f" {n.message[:80]}\n", style="italic")
    if state.path is not None and len(state.path.points):
        pa = state.path
        t.append(f" path {pa.length_m:.2f} m {len(pa.points)} pts {pa.plan_ms:.0f} ms\n", style="#2f8fff")

    if state.explore is not None:
        ex = state.explore
        t.append("EXPLORE ", style=hs)
        t.append(f"{ex.state}\n", style=EXPLORE_STYLE.get(ex.state, ""))
        t.append(f" {ex.frontiers} frontiers {ex.explored_m2:.1f} m²\n driven {ex.distance_m:.1f} m\n")
        if ex.message:
            t.append(f" {ex.message[:80]}\n", style="italic")

    if state.device is not None:
        d = state.device
        style = {0: "green", 1: "yellow"}.get(d.health, "red")
        t.append("A1M8 ", style=hs)
        t.append(f"{d.state} {d.port}\n", style=style)
        t.append(f" {d.model} fw {d.firmware} health {d.health}\n scans {d.scans} bad bytes {d.bad_bytes}\n")
        if d.message:
            t.append(f" {d.message[:80]}\n", style="italic")

    shared = getattr(state, "shared_keys", None)
    if shared:
        t.append("! 2+ PUBLISHERS\n", style="bold red")
        for name, count in shared.items():
            t.append(f" {name[:18]}: {count} sources\n", style="red")
        t.append(" another stack joined?\n", style="red")

    t.append("ALIVE", style=hs)
    names = sorted(set(state.alive) | set(state.gone) | set(EXPECTED_SERVICES))
    for name in names:
        if name in state.alive:
            t.append(f" ●{name}", style="green")
        elif name in state.gone:
            t.append(f" ✗{name}", style="bold red")
        else:
            t.append(f" ○{name}", style="dim")
    t.append("\n")

    t.append("VIEW ", style=hs)
    t.append(f"{state.m_per_px * 100:.1f}cm/px {state.mode}{' follow' if state.follow else ''}\n")
    extras = list(state.overlays)
    if state.map_size is not None:
        extras.append(f"map {state.map_size[0]}×{state.map_size[1]}")
    if extras:
        t.append(f" {' '.join(extras)}\n", style="dim")
    if state.measure_m is not None:
        t.append(f" distance {state.measure_m:.2f} m\n", style="bold #00e5ff")
    if state.last_warning:
        t.append(f"! {state.last_warning[:120]}\n", style="yellow")
    t.rstrip()
    return t


def format_keys(stats: dict[str, KeyStats], now_s: float) -> Table:
    table = Table(box=None, padding=(0, 1), show_edge=False, expand=False, header_style="bold #8ab4f8")
    table.add_column("key")
    table.add_column("Hz", justify="right")
    table.add_column("age", justify="right")
    for key, label in KEY_LABELS.items():
        s = stats.get(key)
        if s is None:
            continue
        age = s.age_s(now_s)
        style = "dim" if age is None else ("yellow" if age > 3.0 else "")
        table.add_row(label, f"{s.rate_hz(now_s):.1f}", _age(age), style=style)
    return table


class SidePanel(VerticalScroll, can_focus=False):
    """Scrollable (mouse wheel) but never focused, so the arrow keys always drive."""

    DEFAULT_CSS = """
    SidePanel { width: 32; }
    SidePanel > Static { width: 1fr; }
    """

    def compose(self):
        yield Static(id="panel-state")
        yield Static(id="panel-keys")

    def show(self, state, stats: dict[str, KeyStats], now_s: float) -> None:
        state_w = self.query("#panel-state")
        keys_w = self.query("#panel-keys")
        if not state_w or not keys_w:  # not composed yet
            return
        state_w.first(Static).update(format_state(state, stats, now_s))
        keys_w.first(Static).update(format_keys(stats, now_s))
