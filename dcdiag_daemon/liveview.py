"""The live view: one status snapshot drawn with rich, for the daemon's terminal and ``monitor``.

``render(snapshot)`` is pure (after Rich's ``top_lite_simulator`` example): it
reads a :class:`~dcdiag_daemon.status.Snapshot` and nothing else, no clock, no
bus, no terminal.  What it returns lays itself out for the width it is given
when printed: the columns of least diagnostic value go first where the width
is short (the drift of R, kE and J against the profile, position, gamma,
det A~, steps/s, node id, omega*, omega, current),
so at 120 columns and drive names up to 8 characters all but the position
show (the criterion does not use it; 127 columns show it too), and at 80 a
drive's name, node id, state, eq. 19 value, margin, sparkline and last fault.

:class:`LiveView` keeps that on screen with :class:`rich.live.Live`, with no
refresh thread: it draws in the caller (the daemon's main loop, outside the
receive path) at most ``max_fps`` times a second.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rich.console import Console, ConsoleOptions, Group, RenderResult
from rich.live import Live
from rich.table import Table
from rich.text import Text

from .status import DRIFT_PARAMETERS, DriveStatus, EventLine, Snapshot, clock_text, fleet_summary

DASH = "–"  # what a nan (no value) shows as
SPARK_BLOCKS = "▁▂▃▄▅▆▇█"
STALLED_MARK = "×"  # eq. 19 is -inf: the drive is commanded to move and does not
SPARK_MIN = 10  # columns: below this a sparkline says nothing and its column goes
SPARK_MAX = 30  # columns: 60 points at 4 Hz shown as 30 minima of 0.5 s each
EVENTS_SHOWN = 10

BUS_STYLES = {"up": "bold green", "down": "bold red", "gone": "bold red", "opening": "yellow", "replay": "cyan"}
STATE_STYLES = {"ok": "green", "fault": "bold red", "carried over": "red", "no data": "magenta", "at rest": "dim",
                "waiting": "dim"}
OTHER_STATE_STYLE = "yellow"  # reversal, invalid: judged neither way this step
EVENT_STYLES = {3: "bold red", 4: "yellow", 5: "green", 6: ""}  # as the plain lines (reporting.py)
BAD = "bold red"
WARN = "yellow"


# -- formatting ---------------------------------------------------------------

def number(value: float | None, spec: str) -> str:
    """``format(value, spec)``; nan or None as "–", infinities as "∞"."""
    if value is None or math.isnan(value):
        return DASH
    if math.isinf(value):
        return "-∞" if value < 0 else "∞"
    return format(value, spec)


def ago(seconds: float) -> str:
    """A short age: "4 s ago", "12 min ago", "3 h ago", "2 d ago"."""
    seconds = max(0.0, seconds)
    for unit, size in (("d", 86400), ("h", 3600), ("min", 60)):
        if seconds >= size:
            return f"{int(seconds // size)} {unit} ago"
    return f"{int(seconds)} s ago"


def _bucket(values: Sequence[float]) -> float:
    """One sparkline column of several points: -inf if any stalled, else the finite minimum.

    The minimum, as eq. 19 takes the minimum over its window: a dip is never averaged away.
    """
    if any(v == -math.inf for v in values):
        return -math.inf
    finite = [v for v in values if not math.isnan(v)]
    return min(finite) if finite else math.nan


def sparkline(values: Sequence[float], gamma: float, width: int | None = None) -> Text:
    """The eq. 19 values as ``▁▂▃▄▅▆▇█``, oldest left, at most ``width`` characters.

    The scale runs from gamma to the largest value shown: "▁" (red) is a value
    at or below gamma, a failing step; "▂" to "█" are values above it, in
    proportion.  A nan (not evaluated) is a gap, -inf (stalled) a red "×".
    Longer series are shown as the minimum of consecutive runs of points.
    """
    values = [float(v) for v in values]
    if width is not None and len(values) > width:
        n = len(values)
        values = [_bucket(values[i * n // width:(i + 1) * n // width]) for i in range(width)]
    finite = [v for v in values if math.isfinite(v)]
    top = max(finite, default=math.nan)
    if any(v == math.inf for v in values):
        top = math.inf
    text = Text()
    for v in values:
        if math.isnan(v):
            text.append(" ")
        elif v == -math.inf:
            text.append(STALLED_MARK, BAD)
        elif v <= gamma:
            text.append(SPARK_BLOCKS[0], BAD)
        elif v == math.inf or top <= gamma:
            text.append(SPARK_BLOCKS[-1])
        else:
            level = round((min(v, top) - gamma) / (top - gamma) * (len(SPARK_BLOCKS) - 1))
            text.append(SPARK_BLOCKS[max(1, level)])
    return text


# -- the drive table ------------------------------------------------------------

@dataclass(frozen=True)
class _Column:
    header: str
    width: int  # the room it is given in the layout
    priority: int  # the lowest goes first when the width is short
    cell: Callable[[DriveStatus, float], Text] | None  # None: the sparkline
    justify: str = "right"
    wrap: bool = False  # wraps within its width; otherwise one line, widened to its widest number
    grow: bool = True  # widened to its widest cell; otherwise cut short with "…"


def _state(d: DriveStatus, now: float) -> Text:
    if d.state == "fault":
        return Text(", ".join(d.active) or "fault", STATE_STYLES["fault"])
    return Text(d.state, STATE_STYLES.get(d.state, OTHER_STATE_STYLE))


def _margin(d: DriveStatus, now: float) -> Text:
    margin = d.margin
    return Text(number(margin, "+.4g"), BAD if margin <= 0 else "")


def _last_fault(d: DriveStatus, now: float) -> Text:
    if not d.last_fault:
        return Text(DASH)
    cleared = d.last_fault.endswith("cleared")
    style = "" if cleared else BAD
    when = "" if d.last_fault_time is None else " " + ago(now - d.last_fault_time)
    # the cause is that of the faults still active: after a clear, of another fault than the one cleared
    cause = Text(f" ({'still active: ' if cleared else ''}{d.cause})", BAD) if d.cause else Text("")
    return Text(d.last_fault, style) + cause + Text(when, "dim")


def _drift(d: DriveStatus, now: float) -> Text:
    """R, kE and J as the online estimates have them against the profile's values, in %: a trend, no alarm."""
    values = [d.drift.get(name, math.nan) for name in DRIFT_PARAMETERS]
    if all(math.isnan(v) for v in values):
        return Text(DASH)
    return Text(" ".join(number(100.0 * v, "+.0f") for v in values))


def _num(field: str, spec: str) -> Callable[[DriveStatus, float], Text]:
    return lambda d, now: Text(number(getattr(d, field), spec))


def _columns(drives: Sequence[DriveStatus]) -> list[_Column]:
    name_width = min(16, max([5] + [len(d.name) for d in drives]))
    return [
        _Column("drive", name_width, 100, lambda d, now: Text(d.name), "left", grow=False),
        _Column("id", 3, 45, lambda d, now: Text(str(d.node_id))),
        _Column("state", 16, 99, _state, "left", wrap=True, grow=False),
        _Column("I\nA", 6, 60, _num("current", ".2f")),
        _Column("ω\nrad/s", 6, 58, _num("speed", ".1f")),
        _Column("φ\nrad", 8, 20, _num("position", ".1f")),
        _Column("ω*\nrad/s", 6, 56, _num("planned_speed", ".1f")),
        _Column("det Ã", 6, 30, _num("det_a", ".4f")),
        _Column("eq. 19", 7, 80, _num("value", ".4g")),
        _Column("γ", 5, 25, _num("gamma", "g")),
        _Column("margin", 7, 90, _margin),
        _Column("eq. 19\ntrend", 0, 85, None, "left"),  # the sparkline, in the width left over
        _Column("steps\n/s", 5, 40, _num("steps_per_s", ".0f")),
        _Column("drift %\nR kE J", 10, 15, _drift),
        _Column("last fault", 23, 70, _last_fault, "left", wrap=True, grow=False),
    ]


def _fit(columns: list[_Column], widths: dict[str, int], width: int) -> tuple[list[_Column], int]:
    """The columns that fit in ``width`` (one space between two), and the sparkline's width."""
    kept = list(columns)

    def used() -> int:
        return sum(widths[c.header] for c in kept if c.cell is not None) + len(kept) - 1

    def needed() -> int:
        return used() + (SPARK_MIN if any(c.cell is None for c in kept) else 0)

    by_priority = sorted(columns, key=lambda c: c.priority)
    dropped = []
    while needed() > width and len(kept) > 1:
        dropped.append(by_priority.pop(0))
        kept.remove(dropped[-1])
    for column in reversed(dropped[:-1]):  # a narrower column may fit where a wider one did not
        kept.append(column)
        if needed() > width:
            kept.remove(column)
    kept.sort(key=columns.index)
    return kept, max(0, min(SPARK_MAX, width - used()))


def drive_table(snapshot: Snapshot, width: int) -> Table:
    """One row per drive, in the columns that fit ``width``.

    Every column gets a fixed width (its budget, or its widest number where
    that is wider), so the layout does not jump as values change, and rich
    need not measure each cell on each redraw (that was a third of the cost).
    """
    columns = _columns(snapshot.drives)
    cells = {c.header: [c.cell(d, snapshot.time) for d in snapshot.drives] for c in columns if c.cell is not None}
    widths = {c.header: max([c.width] + [t.cell_len for t in cells[c.header]]) if c.grow else c.width
              for c in columns if c.cell is not None}
    columns, spark_width = _fit(columns, widths, width)
    table = Table(box=None, padding=(0, 1), collapse_padding=True, pad_edge=False,
                  header_style="bold", show_edge=False)
    for c in columns:
        if c.cell is None:
            table.add_column(c.header, width=spark_width, no_wrap=True, overflow="crop")
        else:
            table.add_column(c.header, justify=c.justify, width=widths[c.header], no_wrap=not c.wrap,
                             overflow="fold" if c.wrap else "ellipsis")
    for i, d in enumerate(snapshot.drives):
        table.add_row(*(sparkline(d.spark, d.gamma, spark_width) if c.cell is None else cells[c.header][i]
                        for c in columns))
    return table


# -- header and events --------------------------------------------------------------

def _count(value: int, label: str, style: str = "") -> Text:
    return Text.assemble((str(value), style if value else ""), f" {label}")


def header(snapshot: Snapshot, title: str = "dcdiag-daemon") -> Text:
    s = snapshot
    f, a = s.frames, s.alarms
    load = "n/a" if math.isnan(s.load_percent) else f"{s.load_percent:.1f} %"
    title = Text.assemble(
        (title, "bold"), "  bus ", (s.bus, "bold"), " ", (s.bus_state, BUS_STYLES.get(s.bus_state, WARN)),
        f"  load {load}  {s.frames_per_s:.0f} frames/s  ", (clock_text(s.time), "dim"))
    kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(s.error_frames.items()))
    frames = Text.assemble(
        "frames ", f"{f.get('received', 0)} received; ",
        _count(f.get("error_frames", 0), "error frames", WARN), f" ({kinds})" if kinds else "", "; ",
        _count(f.get("malformed", 0), "malformed", WARN), "; ignored ",
        _count(f.get("unknown", 0), "unknown id"), ", ", _count(f.get("remote", 0), "remote"))
    dropped = a.get("dropped_queue_full", 0) + a.get("dropped_bus_down", 0)
    alarms = Text.assemble(
        "alarms ", f"{a.get('sent', 0)} sent; ",
        _count(dropped, "dropped", BAD),
        f" ({a.get('dropped_queue_full', 0)} queue full, {a.get('dropped_bus_down', 0)} bus down)" if dropped else "",
        "; ", _count(a.get("send_errors", 0), "send errors", BAD), "; ",
        _count(a.get("suppressed_listen_only", 0), "suppressed (listen-only)"), "; receive path ",
        _count(s.errors, "errors", BAD))
    lines = [title, frames, alarms]
    if s.publisher:  # MQTT is on (sparkplug/edge.py)
        p = s.publisher
        lines.append(Text.assemble(
            "mqtt ", f"{p.get('published', 0)} published; ",
            _count(p.get("dropped_values", 0) + p.get("dropped_queue_full", 0), "dropped", WARN), "; ",
            f"{p.get('events_stored', 0)} events kept while away, ", _count(p.get("events_lost", 0), "lost", BAD),
            f", {p.get('events_historical', 0)} sent as historical"))
    return Text("\n").join(lines)


def event_lines(events: Sequence[EventLine], shown: int = EVENTS_SHOWN) -> Text:
    lines = [Text(f"{clock_text(e.time)} {e.text}", EVENT_STYLES.get(e.priority, ""), no_wrap=True,
                  overflow="ellipsis", end="") for e in list(events)[-shown:]]
    return Text("\n", no_wrap=True, overflow="ellipsis").join(lines) if lines else Text("no events yet", "dim")


def freeze_lines(files: Sequence[str]) -> Text:
    """The last freeze-frame files, newest first, under the state directory."""
    lines = [Text("freeze frames (newest first):", "bold")]
    lines += [Text(f"  {name}", no_wrap=True, overflow="ellipsis", end="") for name in reversed(files)]
    return Text("\n", no_wrap=True, overflow="ellipsis").join(lines)


class StatusView:
    """A snapshot as a rich renderable that lays itself out for the width it is printed at."""

    def __init__(self, snapshot: Snapshot, events: int = EVENTS_SHOWN, title: str = "dcdiag-daemon"):
        self.snapshot = snapshot
        self.events = events
        self.title = title

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        s = self.snapshot
        parts = [header(s, self.title), Text()]
        parts.append(drive_table(s, options.max_width) if s.drives else Text("no drives", "dim"))
        if s.freeze_files:
            parts += [Text(), freeze_lines(s.freeze_files)]
        parts += [Text(), event_lines(s.events, self.events)]
        yield Group(*parts)


def render(snapshot: Snapshot, events: int = EVENTS_SHOWN) -> StatusView:
    """The live view of one snapshot: header, one table row per drive, the last events."""
    return StatusView(snapshot, events)


class FleetView:
    """Many gateways' snapshots (``monitor --mqtt``): a line of the fleet, then one section each, titled,
    as the daemon draws itself; those in trouble (a fault, the bus or the gateway not up) first, since a
    terminal shows only as many as fit.
    """

    def __init__(self, sections: Sequence[tuple[str, Snapshot]], events: int = 3):
        self.sections = sections
        self.events = events

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        if not self.sections:
            yield Text("no gateway heard yet", "dim")
            return
        yield Text(fleet_summary(self.sections), "bold")
        yield Text()
        for title, snapshot in sorted(self.sections, key=lambda section: not _in_trouble(section[1])):
            yield StatusView(snapshot, self.events, title)
            yield Text()


def _in_trouble(snapshot: Snapshot) -> bool:
    return snapshot.bus_state != "up" or any(d.active or d.state == "no data" for d in snapshot.drives)


# -- on screen ------------------------------------------------------------------

class LiveView:
    """The live view on a terminal: redrawn in the caller, at most ``max_fps`` times a second.

    No refresh thread (``auto_refresh=False``): the cost of a redraw lands in
    whoever calls :meth:`update`, which in the daemon is the main loop's
    periodic work, between two ``recv`` calls, never inside a frame's handling.
    An update that comes too soon is kept and drawn by the next one (or by
    :meth:`stop`), so the screen never stays behind by more than one update.
    """

    def __init__(self, console: Console, *, max_fps: float = 4.0, clock: Callable[[], float] = time.monotonic,
                 events: int = EVENTS_SHOWN, draw: Callable = render):
        """``draw(what, events)`` makes the renderable of what :meth:`update` is given (default: a snapshot)."""
        self.console = console
        self.draw = draw
        self.min_interval = 1.0 / max_fps if max_fps else 0.0
        self.clock = clock
        self.events = events
        self._live = Live(console=console, auto_refresh=False, transient=False)
        self._pending: Snapshot | None = None
        self._drawn_at = -math.inf
        self.started = False

    def start(self) -> None:
        self._live.start()
        self.started = True

    def update(self, snapshot: Snapshot) -> bool:
        """Show ``snapshot``; True if drawn now, False if kept for the next draw."""
        now = self.clock()
        if now - self._drawn_at < self.min_interval:
            self._pending = snapshot
            return False
        self._draw(snapshot, now)
        return True

    def _draw(self, snapshot: Snapshot, now: float) -> None:
        self._pending = None
        self._drawn_at = now
        self._live.update(self.draw(snapshot, self.events), refresh=True)

    def stop(self) -> None:
        """Draw what is pending and leave the last view on screen."""
        if not self.started:
            return
        if self._pending is not None:
            self._draw(self._pending, self.clock())
        self._live.stop()
        self.started = False

    def __enter__(self) -> "LiveView":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
