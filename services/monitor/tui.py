"""The terminal monitor's screen, drawn with rich from a MonitorModel (no zenoh here)."""
from __future__ import annotations

from rich.console import Group
from rich.table import Table
from rich.text import Text

from services.monitor.model import MonitorModel

STATE_STYLE = {"alive": "green", "late": "yellow", "silent": "red"}
PHASE_STYLE = {"treat": "bold magenta", "done": "bold green", "aborted": "bold red", "paused": "bold yellow"}


def _f(v, fmt: str = "{:.1f}", none: str = "-") -> str:
    return none if v is None else fmt.format(v)


def services_table(model: MonitorModel) -> Table:
    t = Table(title="services (heartbeats)", title_justify="left", expand=False)
    rows = model.health()
    # a narrow terminal squeezes the numbers, never the names and states (a cut "con…" is unreadable)
    names = max([len(name) for name, _, _ in rows] + [len("service")])
    for col, just, width in (("service", "left", names), ("state", "left", len("silent")), ("pid", "right", None),
                             ("uptime s", "right", None), ("rejected", "right", None)):
        t.add_column(col, justify=just, no_wrap=width is not None, min_width=width)
    for name, state, h in rows:
        t.add_row(name, Text(state, style=STATE_STYLE[state]), str(h.heartbeat.pid),
                  f"{h.heartbeat.uptime_s:.0f}", str(h.heartbeat.rejected))
    if not rows:
        t.add_row("(none heard yet)", "", "", "", "")
    return t


def session_table(model: MonitorModel) -> Table:
    t = Table(title="session", title_justify="left", show_header=False, expand=False)
    t.add_column("what", style="bold")
    t.add_column("value")
    s = model.session
    phase = s.phase if s is not None else "(no session state yet)"
    t.add_row("phase", Text(phase, style=PHASE_STYLE.get(phase, "bold cyan")))
    a = model.activity
    if a is not None and s is not None and a.out_dir == s.out_dir and a.activity:
        amount = f" {a.done:.0f}/{a.total:.0f} {a.unit}" if a.total else ""
        t.add_row("doing", a.activity + amount + (f"  {a.note}" if a.note else ""))
    if s is not None and s.scenario:
        t.add_row("scenario", f"{s.scenario}, seed {s.seed}, threshold {s.threshold_um:g} um")
    done, planned = model.progress()
    t.add_row("burns", f"{done} of {planned}")
    tgt = model.current_target()
    t.add_row("target", "-" if tgt is None else f"{tgt.target_id} at (u, v) = ({tgt.uv_mm[0]:.2f}, {tgt.uv_mm[1]:.2f}) mm")
    t.add_row("beam error", f"{_f(model.beam_error_um())} um")
    t.add_row("d_tip", f"{_f(model.d_tip_mm(), '{:.3f}')} mm")
    c = model.ctrl
    if c is not None:
        t.add_row("controller", f"{c.kind} / {c.goal_mode or '-'}{', armed' if c.armed else ''}"
                  + (f", fault: {c.fault}" if c.fault else ""))
    d = model.device
    if d is not None:
        flags = [x for x, on in (("enabled", d.enabled), ("laser armed", d.laser_armed),
                                 ("saturated", d.saturated)) if on]
        t.add_row("device", f"{d.driver} {d.state}, clock {d.clock}" + (f", {', '.join(flags)}" if flags else ""))
    summ = model.summary()
    if summ["burns"]:
        t.add_row("errors", f"mean {_f(summ['mean_um'])} um, max {_f(summ['max_um'])} um ({summ['source']})")
    if s is not None and s.detail:
        t.add_row("detail", s.detail)
    return t


def refusals_table(model: MonitorModel) -> Table:
    t = Table(title="interlock refusals", title_justify="left", expand=False)
    t.add_column("reason")
    t.add_column("controller", justify="right")
    t.add_column("device", justify="right")
    r = model.refusals()
    reasons = sorted(set(r["controller"]) | set(r["device"]))
    for reason in reasons:
        t.add_row(reason, str(r["controller"].get(reason, 0)), str(r["device"].get(reason, 0)))
    if not reasons:
        t.add_row("(none)", "0", "0")
    return t


def burns_table(model: MonitorModel, last: int = 6) -> Table:
    t = Table(title="burns", title_justify="left", expand=False)
    for col in ("burn", "target", "error um", "from"):
        t.add_column(col, justify="right" if col != "from" else "left")
    for b in model.burns[-last:]:
        t.add_row(str(b.burn_id), str(b.target_id), _f(b.error_um), b.source or "-")
    if not model.burns:
        t.add_row("-", "-", "-", "")
    return t


def render(model: MonitorModel, header: str) -> Group:
    top = Table.grid(padding=(0, 2))
    top.add_row(services_table(model), session_table(model))
    bottom = Table.grid(padding=(0, 2))
    bottom.add_row(refusals_table(model), burns_table(model))
    return Group(Text(header, style="bold"), top, bottom, Text("q or Ctrl-C quits", style="dim"))
