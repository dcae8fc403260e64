"""The live view: what a person must see, read off the rendered text.

Snapshots are built by hand; expected figures are worked out by hand in the
comments, never taken from the renderer's own output.
"""

import io
import math
import time

import pytest
from rich.console import Console
from rich.style import Style

from dcdiag_daemon.liveview import LiveView, ago, number, render, sparkline
from dcdiag_daemon.status import DriveStatus, EventLine, Snapshot

NAN = math.nan
T = 1_750_000_000.0  # the snapshot's wall clock


def drive(name="x-axis", node_id=1, state="ok", **kw) -> DriveStatus:
    fields = dict(
        name=name, node_id=node_id, state=state, current=2.5, speed=148.2, position=1234.5,
        planned_speed=150.0, voltage=48.0, det_a=0.8731, value=0.6435, window_min=0.61, gamma=0.04,
        steps_judged=12000, steps_per_s=1000.0, active=(), not_evaluated={}, malformed={},
        spark=(0.6,) * 60, last_fault="", last_fault_time=None,
    )
    fields.update(kw)
    return DriveStatus(**fields)


def snapshot(drives=(), events=(), **kw) -> Snapshot:
    fields = dict(
        time=T, bus="can0 (socketcan at 500 kbit/s)", bus_state="up", load_percent=42.7, frames_per_s=1810.0,
        frames=dict(received=123456, unknown=12, remote=1, error_frames=3, malformed=2),
        error_frames={"bus_error": 2, "no_ack": 1},
        alarms=dict(sent=4, dropped_queue_full=1, dropped_bus_down=0, superseded=0, send_errors=0, suppressed_listen_only=0),
        errors=0, drives=tuple(drives), events=tuple(events),
    )
    fields.update(kw)
    return Snapshot(**fields)


IDLE = dict(current=NAN, speed=NAN, position=NAN, planned_speed=NAN, det_a=NAN, value=NAN, spark=())

EIGHT = (
    drive("x-axis", 1, "ok"),
    drive("y-axis", 2, "fault", active=("unidentifiable",), value=0.0312, gamma=0.05, det_a=0.3098,
          last_fault="unidentifiable", last_fault_time=T - 12),
    drive("z-axis", 3, "at rest", current=0.01, speed=0.2, planned_speed=0.0, det_a=NAN, value=NAN,
          spark=(NAN,) * 60),
    drive("spindle", 4, "no data", steps_per_s=0.0, last_fault="no_data", last_fault_time=T - 300, **IDLE),
    drive("a-axis", 5, "reversal", value=NAN, det_a=NAN, last_fault="limit_exceeded cleared",
          last_fault_time=T - 4000),
    drive("b-axis", 6, "waiting", **IDLE),
    drive("c-axis", 7, "ok", spark=tuple(range(8)), gamma=0.0),
    drive("tool", 8, "ok", speed=-150.3, planned_speed=-151.0),
)
EVENTS = (
    EventLine(T - 300, 3, "RAISE spindle (node 4) no_data: no complete step for 0.50 s"),
    EventLine(T - 12, 3, "RAISE y-axis (node 2) unidentifiable: eq. 19 value 0.0312 <= gamma 0.05"),
    EventLine(T - 9, 4, "BUS can0: error frames"),
    EventLine(T - 5, 5, "BUS can0 up"),
    EventLine(T - 1, 6, "RELOAD done: judging 8 drives"),
)


def text_of(renderable, width=120) -> str:
    console = Console(record=True, width=width, color_system=None, file=io.StringIO())
    console.print(renderable)
    return console.export_text()


def row(text: str, name: str) -> str:
    """The table line that starts with a drive's name."""
    (line,) = [line for line in text.splitlines() if line.startswith(name + " ")]
    return line


def style_of(renderable, fragment: str, width=120, exact=False):
    """The style of the first piece of output containing (or being) ``fragment``."""
    console = Console(width=width, color_system="truecolor", file=io.StringIO())
    for segment in console.render(renderable, console.options):
        if segment.text.strip() == fragment or (not exact and fragment in segment.text):
            return segment.style or Style()
    raise AssertionError(f"{fragment!r} is not in the output")


def clock(t):
    return time.strftime("%H:%M:%S", time.localtime(t))


# -- sparkline ----------------------------------------------------------------

def test_rising_series_maps_to_every_block_in_order():
    # gamma 0, top 7: value v sits at level v of 0..7
    assert sparkline(range(8), gamma=0.0).plain == "▁▂▃▄▅▆▇█"


def test_sparkline_scale_runs_from_gamma_to_the_largest_value_with_gaps_and_stalls():
    # 0.5: (0.5 - 0.04) / (1.0 - 0.04) * 7 = 3.35 -> level 3 "▄"; nan a gap; -inf "×";
    # 0.02 <= gamma "▁"; 1.0 the top "█"
    assert sparkline([0.5, NAN, -math.inf, 0.02, 1.0], gamma=0.04).plain == "▄ ×▁█"


def test_sparkline_values_just_above_gamma_are_not_drawn_as_failing():
    # 0.041 is above gamma 0.04 though it rounds to level 0: it gets "▂", "▁" is for failing steps
    assert sparkline([0.041, 1.0], gamma=0.04).plain == "▂█"


def test_sparkline_all_at_or_below_gamma_is_all_lowest():
    assert sparkline([0.01, 0.04], gamma=0.04).plain == "▁▁"


def test_sparkline_narrower_than_the_series_shows_minima_of_runs():
    # pairs (1,2) (3,4) (5,6) (7,8) -> minima 1 3 5 7, top 7, gamma 0 -> levels 1 3 5 7
    assert sparkline([1, 2, 3, 4, 5, 6, 7, 8], gamma=0.0, width=4).plain == "▂▄▆█"
    # a stalled step anywhere in a run marks the run; a run of nan stays a gap
    assert sparkline([1, -math.inf, 3, 4], gamma=0.0, width=2).plain == "×█"
    assert sparkline([NAN, NAN, 2, 2], gamma=0.0, width=2).plain == " █"


def test_sparkline_failing_and_stalled_points_are_red():
    line = sparkline([-math.inf, 0.01, 1.0], gamma=0.04)
    styles = [str(span.style) for span in line.spans]
    assert styles == ["bold red", "bold red"]
    assert [line.plain[span.start:span.end] for span in line.spans] == ["×", "▁"]


# -- small formats --------------------------------------------------------------

def test_number_shows_nan_as_a_dash_and_infinities_as_such():
    assert number(NAN, ".2f") == "–"
    assert number(None, ".2f") == "–"
    assert number(-math.inf, ".2f") == "-∞"
    assert number(1.005, ".1f") == "1.0"


@pytest.mark.parametrize("seconds, text", [(0.4, "0 s ago"), (59.9, "59 s ago"), (60, "1 min ago"),
                                           (3599, "59 min ago"), (7300, "2 h ago"), (90000, "1 d ago")])
def test_ago(seconds, text):
    assert ago(seconds) == text


# -- the whole view at 120 columns ------------------------------------------------

@pytest.fixture(scope="module")
def wide():
    return text_of(render(snapshot(EIGHT, EVENTS)), 120)


def test_header_shows_bus_state_load_rates_and_counts(wide):
    head = "\n".join(wide.splitlines()[:3])
    for figure in ("can0 (socketcan at 500 kbit/s) up", "load 42.7 %", "1810 frames/s", "123456 received",
                   "3 error frames (bus_error 2, no_ack 1)", "2 malformed", "12 unknown id", "1 remote",
                   "4 sent", "1 dropped (1 queue full, 0 bus down)", "0 send errors",
                   "0 suppressed (listen-only)", "receive path 0 errors", clock(T)):
        assert figure in head


def test_header_says_n_a_for_an_unknown_load_and_counts_receive_path_errors():
    text = text_of(render(snapshot(EIGHT, bus_state="gone", load_percent=NAN, errors=7)))
    assert "load n/a" in text
    assert "receive path 7 errors" in text
    assert " gone " in text.splitlines()[0]


def test_every_drive_has_a_row_with_its_state(wide):
    for name, state in [("x-axis", "ok"), ("y-axis", "unidentifiable"), ("z-axis", "at rest"),
                        ("spindle", "no data"), ("a-axis", "reversal"), ("b-axis", "waiting"),
                        ("c-axis", "ok"), ("tool", "ok")]:
        assert f" {state} " in row(wide, name)


def test_wide_view_shows_the_drive_figures(wide):
    x = row(wide, "x-axis").split()
    # name, id, state, I, omega, omega*, det A~, eq. 19, gamma, margin = 0.6435 - 0.04
    assert x[:10] == ["x-axis", "1", "ok", "2.50", "148.2", "150.0", "0.8731", "0.6435", "0.04", "+0.6035"]
    assert row(wide, "tool").split()[3:6] == ["2.50", "-150.3", "-151.0"]


def test_fault_row_shows_the_fault_its_negative_margin_and_its_age(wide):
    y = row(wide, "y-axis")
    assert "unidentifiable" in y
    assert "-0.0188" in y  # 0.0312 - 0.05
    assert "unidentifiable 12 s ago" in y


def test_last_fault_ages_are_relative_to_the_snapshot_time(wide):
    assert "no_data 5 min ago" in row(wide, "spindle")  # 300 s
    assert "limit_exceeded cleared" in row(wide, "a-axis")  # 4000 s: 1 h, maybe on the next line
    assert "1 h ago" in wide


def test_nan_values_show_as_dashes_never_as_nan(wide):
    b = row(wide, "b-axis").split()
    # I, omega, omega*, det A~, eq. 19, gamma, margin
    assert b[3:10] == ["–", "–", "–", "–", "–", "0.04", "–"]
    assert "nan" not in wide.lower()


def test_sparkline_of_a_known_series_appears_in_its_row(wide):
    assert "▁▂▃▄▅▆▇█" in row(wide, "c-axis")


def test_events_are_listed_with_their_times(wide):
    for event in EVENTS:
        assert f"{clock(event.time)} {event.text}" in wide
    assert wide.index("RAISE spindle") < wide.index("RELOAD done")  # oldest first, like a log


def test_no_line_is_wider_than_the_screen(wide):
    assert max(len(line) for line in wide.splitlines()) <= 120


def test_the_wide_view_keeps_all_but_the_position(wide):
    # 120 columns hold every figure but the position (the one the criterion does not use)
    # next to a sparkline of 10 or more points
    header = "\n".join(wide.splitlines()[4:6])
    for title in ("id", "I", "ω", "ω*", "det Ã", "eq. 19", "γ", "margin", "trend", "steps", "last fault"):
        assert title in header
    assert "φ" not in header


def test_a_wider_screen_shows_the_position_too():
    text = text_of(render(snapshot(EIGHT)), 140)
    assert "φ" in text
    assert "1234.5" in row(text, "x-axis")


# -- degraded at 80 columns ---------------------------------------------------------

@pytest.fixture(scope="module")
def narrow():
    return text_of(render(snapshot(EIGHT, EVENTS)), 80)


def test_a_cause_beside_a_clear_is_said_to_be_of_a_fault_still_active():
    # the y axis's jam: the residual cleared, the overload it named still raised
    jammed = drive("y-axis", 2, "load", active=("load",), last_fault="residual cleared", last_fault_time=T,
                   cause="overload: load 16.5 N*m")
    text = " ".join(text_of(render(snapshot((jammed,))), 160).split())
    assert "residual cleared (still active: overload: load 16.5 N*m)" in text
    raised = drive("y-axis", 2, "load", active=("load",), last_fault="load", last_fault_time=T,
                   cause="overload: load 16.5 N*m")
    assert "load (overload: load 16.5 N*m)" in " ".join(text_of(render(snapshot((raised,))), 160).split())


def test_the_drift_of_r_ke_and_j_shows_in_percent_where_the_width_allows():
    # R +10.4 % -> "+10", kE -0.2 % -> "-0", J unknown -> "–"
    warm = drive("x-axis", 1, "ok", drift={"R": 0.104, "kE": -0.002, "J": NAN})
    assert "+10 -0 –" in row(text_of(render(snapshot((warm,))), 160), "x-axis")
    assert "+10 -0" not in row(text_of(render(snapshot((warm,))), 80), "x-axis")  # the first column to go


def test_narrow_view_fits_80_columns(narrow):
    assert max(len(line) for line in narrow.splitlines()) <= 80


def test_narrow_view_keeps_name_state_value_margin_trend_and_last_fault(narrow):
    y = row(narrow, "y-axis")
    for figure in ("unidentifiable", "0.0312", "-0.0188", "unidentifiable 12 s ago"):
        assert figure in y
    assert "+0.6035" in row(narrow, "x-axis")
    assert "▁▂▃▄▅▆▇█" in row(narrow, "c-axis")  # 8 points fit in the trend column unchanged


def test_narrow_view_drops_the_low_value_columns(narrow):
    table_head = "\n".join(narrow.splitlines()[6:9])
    assert "φ" not in narrow and "det Ã" not in narrow and "γ" not in table_head
    assert "1234.5" not in narrow  # the position


def test_narrow_view_still_shows_header_figures_and_events(narrow):
    for figure in ("load 42.7 %", "1810 frames/s", "2 malformed", "1 dropped", "receive path 0 errors",
                   "BUS can0 up"):
        assert figure in narrow


# -- colour ---------------------------------------------------------------------

@pytest.mark.parametrize("fragment, colour", [
    ("unidentifiable", "red"), ("no data", "magenta"), ("reversal", "yellow"), ("-0.0188", "red"),
    ("RAISE y-axis", "red"), ("BUS can0: error frames", "yellow"), ("BUS can0 up", "green"),
])
def test_colours(fragment, colour):
    assert style_of(render(snapshot(EIGHT, EVENTS)), fragment).color.name == colour


def test_ok_is_green_at_rest_dim_and_info_events_plain():
    view = render(snapshot([drive("x-axis", 1, "ok"), drive("z-axis", 3, "at rest")],
                           [EventLine(T, 6, "RELOAD done")]))
    assert style_of(view, "ok", exact=True).color.name == "green"
    assert style_of(view, "at rest", exact=True).dim
    assert style_of(view, "RELOAD done").color is None


def test_bus_gone_is_red_and_up_is_green():
    assert style_of(render(snapshot(EIGHT, bus_state="gone")), "gone").color.name == "red"
    assert style_of(render(snapshot(EIGHT)), "up").color.name == "green"


def test_an_empty_daemon_says_so():
    text = text_of(render(snapshot()))
    assert "no drives" in text and "no events yet" in text


# -- LiveView ---------------------------------------------------------------------

class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_live_view_redraws_at_most_max_fps_and_draws_the_last_update_on_stop():
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120, height=40, color_system=None)
    clock_ = FakeClock()
    view = LiveView(console, max_fps=4, clock=clock_)
    view.start()
    assert view.update(snapshot(EIGHT, bus="first-bus")) is True
    clock_.now += 0.1
    assert view.update(snapshot(EIGHT, bus="second-bus")) is False  # 0.1 s < 0.25 s: kept
    assert "second-bus" not in out.getvalue()
    clock_.now += 0.2
    assert view.update(snapshot(EIGHT, bus="third-bus")) is True  # 0.3 s since the last draw
    view.update(snapshot(EIGHT, bus="fourth-bus"))  # too soon: pending
    view.stop()
    text = out.getvalue()
    assert "first-bus" in text and "third-bus" in text and "fourth-bus" in text
    assert "second-bus" not in text


def test_live_view_stop_without_start_draws_nothing_and_a_second_stop_nothing_more():
    out = io.StringIO()
    view = LiveView(Console(file=out, force_terminal=True, width=120, height=40, color_system=None),
                    max_fps=4, clock=FakeClock())
    view.stop()
    assert out.getvalue() == "" and not view.started
    view.start()
    view.update(snapshot(EIGHT, bus="first-bus"))
    view.stop()
    drawn = out.getvalue()
    assert "first-bus" in drawn and not view.started
    view.stop()
    assert out.getvalue() == drawn
