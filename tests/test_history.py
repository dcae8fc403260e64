"""Fault history: JSON lines, fsync per event, size rotation, torn lines, kill -9."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
import textwrap
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest

from dcdiag_daemon.history import (
    CLEAR,
    DEFAULT_STATE_DIRECTORY,
    RAISE,
    TREND,
    TRENDS_FILENAME,
    HistoryRecord,
    FaultHistory,
    state_directory,
    utc_timestamp,
)

REPO = Path(__file__).resolve().parents[1]


def event(i: int, action: str = RAISE, metric: float | None = None) -> HistoryRecord:
    """Events of equal serialized length for i < 10 (fixed-width fields)."""
    return HistoryRecord(
        timestamp=f"2024-05-01T12:00:0{i}.000Z",
        drive="x-axis",
        node_id=3,
        fault="winding_resistance",
        action=action,
        metric=float(i) + 0.5 if metric is None else metric,
        message=f"event {i}",
    )


# -- records --------------------------------------------------------------------


def test_one_event_is_one_json_line_with_the_documented_fields(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(HistoryRecord("2024-05-01T12:00:00.000Z", "x-axis", 3,
                            "winding_resistance", RAISE, 7.81, "criterion above threshold"))
    text = (tmp_path / "history.jsonl").read_text("utf-8")
    assert text.endswith("\n") and text.count("\n") == 1
    assert json.loads(text) == {
        "timestamp": "2024-05-01T12:00:00.000Z",
        "drive": "x-axis",
        "node_id": 3,
        "fault": "winding_resistance",
        "action": "raise",
        "metric": 7.81,
        "message": "criterion above threshold",
        "cause": None,
        "freeze": None,
        "drift": None,
    }


def test_a_drift_is_kept_and_one_that_json_cannot_hold_is_refused(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(HistoryRecord("2024-05-01T12:00:00.000Z", "x-axis", 3, "resistance", RAISE, 0.2, "R",
                               drift={"R": 0.121, "kE": -0.002}))
    [back] = FaultHistory(tmp_path).recent(1)
    assert back.drift == {"R": 0.121, "kE": -0.002}
    for bad in ({"R": math.nan}, {"R": "high"}, [0.1], {1: 0.1}):
        with pytest.raises(TypeError, match="drift"):
            HistoryRecord("2024-05-01T12:00:00.000Z", "x-axis", 3, "resistance", RAISE, 0.2, "R", drift=bad)


def test_a_trend_record_is_the_documented_line_and_reads_back_equal(tmp_path):
    trend = HistoryRecord("2026-12-15T21:55:32.491Z", "x-axis", 1, "trend", TREND, None,
                          "TREND x-axis (node 1): R +3.1 %, kE -0.4 %, J +1.2 %",
                          drift={"R": 0.031, "kE": -0.004, "J": 0.012})
    with FaultHistory(tmp_path, filename=TRENDS_FILENAME) as h:
        h.append(trend)
    # the module docstring's third record, field for field, in trends.jsonl
    assert json.loads((tmp_path / "trends.jsonl").read_text("utf-8")) == {
        "timestamp": "2026-12-15T21:55:32.491Z", "drive": "x-axis", "node_id": 1, "fault": "trend",
        "action": "trend", "metric": None, "message": "TREND x-axis (node 1): R +3.1 %, kE -0.4 %, J +1.2 %",
        "cause": None, "freeze": None, "drift": {"R": 0.031, "kE": -0.004, "J": 0.012}}
    assert FaultHistory(tmp_path, filename=TRENDS_FILENAME).recent(1) == [trend]
    assert [p.name for p in tmp_path.iterdir()] == ["trends.jsonl"]


@pytest.mark.parametrize("drift", [None, {}])
def test_a_trend_without_a_drift_is_refused_and_read_as_an_unreadable_line(tmp_path, drift):
    with pytest.raises(ValueError, match="drift"):
        HistoryRecord("2026-12-15T21:55:32.491Z", "x-axis", 1, "trend", TREND, None, "TREND", drift=drift)
    (tmp_path / "trends.jsonl").write_text(json.dumps(
        {"timestamp": "2026-12-15T21:55:32.491Z", "drive": "x-axis", "node_id": 1, "fault": "trend",
         "action": "trend", "metric": None, "message": "TREND", "drift": drift}) + "\n")
    h = FaultHistory(tmp_path, filename=TRENDS_FILENAME)
    assert h.recent(10) == [] and h.skipped_lines == 1


def a_trend(i: int) -> HistoryRecord:
    return HistoryRecord(f"2024-05-01T12:01:0{i}.000Z", "x-axis", 3, "trend", TREND, None, "TREND", drift={"R": 0.03})


def test_each_file_takes_its_own_actions_and_reads_the_others_as_unreadable_lines(tmp_path):
    faults, trends = FaultHistory(tmp_path), FaultHistory(tmp_path, filename=TRENDS_FILENAME)
    with pytest.raises(ValueError, match="history.jsonl holds"):
        faults.append(a_trend(0))
    for action in (RAISE, CLEAR):
        with pytest.raises(ValueError, match="trends.jsonl holds"):
            trends.append(event(0, action))
    assert list(tmp_path.iterdir()) == []  # refused before a byte is written
    with pytest.raises(ValueError, match="filename"):
        FaultHistory(tmp_path, filename="other.jsonl")
    # each file with a line of the other's, as a hand or an old build may have put there: skipped and counted
    (tmp_path / "history.jsonl").write_text(event(0).to_json() + "\n" + a_trend(1).to_json() + "\n")
    (tmp_path / "trends.jsonl").write_text(event(2, CLEAR).to_json() + "\n" + a_trend(3).to_json() + "\n")
    assert faults.recent(10) == [event(0)] and faults.skipped_lines == 1
    assert trends.recent(10) == [a_trend(3)] and trends.skipped_lines == 1


def test_newline_in_a_message_does_not_split_the_record(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(HistoryRecord("2024-05-01T12:00:00.000Z", "y", 1, "k", CLEAR, None, "a\nb"))
    lines = (tmp_path / "history.jsonl").read_bytes().splitlines()
    assert len(lines) == 1
    assert json.loads(lines[0])["message"] == "a\nb"


def test_null_metric_and_non_finite_metric_are_stored_as_null(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(event(0, metric=float("inf")))
        h.append(event(1, metric=float("nan")))
    raw = [json.loads(line) for line in (tmp_path / "history.jsonl").read_text().splitlines()]
    assert [r["metric"] for r in raw] == [None, None]
    assert [e.metric for e in FaultHistory(tmp_path).recent(2)] == [None, None]


def test_utc_timestamp_converts_to_utc_with_milliseconds():
    plus2 = timezone(timedelta(hours=2))
    when = datetime(2024, 5, 1, 14, 0, 0, 123456, tzinfo=plus2)
    assert utc_timestamp(when) == "2024-05-01T12:00:00.123Z"


def test_utc_timestamp_refuses_a_naive_datetime():
    with pytest.raises(ValueError, match="time zone"):
        utc_timestamp(datetime(2024, 5, 1, 12, 0, 0))


@pytest.mark.parametrize("stamp", ["2024-05-01T14:00:00+02:00", "yesterday", "2024-05-01T12:00:00"])
def test_event_refuses_a_timestamp_that_is_not_iso_utc(stamp):
    with pytest.raises(ValueError):
        HistoryRecord(stamp, "x", 1, "k", RAISE, 1.0, "m")


def test_event_accepts_plus_zero_offset_as_utc_and_reads_it_back():
    record = HistoryRecord("2024-05-01T12:00:00+00:00", "x", 1, "k", RAISE, 1.0, "m")
    assert json.loads(record.to_json())["timestamp"] == "2024-05-01T12:00:00+00:00"  # kept as written
    assert HistoryRecord.from_dict(json.loads(record.to_json())) == record


@pytest.mark.parametrize("field,value", [("action", "raised"), ("node_id", -1), ("node_id", True)])
def test_event_refuses_bad_values(field, value):
    kwargs = dict(timestamp="2024-05-01T12:00:00.000Z", drive="x", node_id=1,
                  fault="k", action=RAISE, metric=1.0, message="m")
    kwargs[field] = value
    with pytest.raises(ValueError, match=field):
        HistoryRecord(**kwargs)


def test_state_directory_from_environment():
    assert state_directory({}) == Path(DEFAULT_STATE_DIRECTORY) == Path("/var/lib/dcdiag-daemon")
    assert state_directory({"STATE_DIRECTORY": "/var/lib/dcdiag-daemon"}) == Path("/var/lib/dcdiag-daemon")
    # Several StateDirectory= entries arrive colon-separated: the first is ours.
    assert state_directory({"STATE_DIRECTORY": "/var/lib/a:/var/lib/b"}) == Path("/var/lib/a")


# -- append and read back ------------------------------------------------------


def test_append_then_read_back_in_a_new_instance(tmp_path):
    events = [event(0), event(1, CLEAR), event(2)]
    with FaultHistory(tmp_path) as h:
        for e in events:
            h.append(e)
    assert FaultHistory(tmp_path).recent(10) == events


def test_recent_returns_the_last_n_oldest_first(tmp_path):
    events = [event(i) for i in range(5)]
    with FaultHistory(tmp_path) as h:
        for e in events:
            h.append(e)
    assert FaultHistory(tmp_path).recent(2) == [events[3], events[4]]
    assert FaultHistory(tmp_path).recent(0) == []


def test_each_append_is_fsynced_after_its_whole_line_is_written(tmp_path, monkeypatch):
    # Power loss cannot be staged in a test; what it needs can: the file's fd
    # fsync'd once per event, after the complete line reached the kernel.
    path = tmp_path / "history.jsonl"
    seen = []
    real_fsync = os.fsync

    def recording_fsync(fd):
        if os.path.samestat(os.fstat(fd), os.stat(path)):
            seen.append(path.read_bytes())
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    events = [event(0), event(1), event(2)]
    with FaultHistory(tmp_path) as h:
        for i, e in enumerate(events):
            h.append(e)
            assert len(seen) == i + 1, "append returned without fsync of the file"
    expected = b""
    for e, content in zip(events, seen):
        expected += (e.to_json() + "\n").encode()
        assert content == expected


def test_append_continues_an_existing_file(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(event(0))
    with FaultHistory(tmp_path) as h:
        h.append(event(1))
    assert FaultHistory(tmp_path).recent(10) == [event(0), event(1)]


def test_missing_directory_reads_as_empty_and_is_created_on_append(tmp_path):
    where = tmp_path / "state" / "dcdiag-daemon"
    h = FaultHistory(where)
    assert h.recent(10) == []
    h.append(event(0))
    h.close()
    assert (where / "history.jsonl").is_file()


def test_file_is_not_world_readable(tmp_path):
    old = os.umask(0)
    try:
        with FaultHistory(tmp_path) as h:
            h.append(event(0))
    finally:
        os.umask(old)
    assert (tmp_path / "history.jsonl").stat().st_mode & 0o777 == 0o640


# -- rotation ---------------------------------------------------------------------


def line_size(tmp_path: Path) -> int:
    probe = tmp_path / "probe"
    with FaultHistory(probe) as h:
        h.append(event(0))
    return (probe / "history.jsonl").stat().st_size


def test_rotation_keeps_n_files_and_recent_spans_them(tmp_path):
    size = line_size(tmp_path)
    d = tmp_path / "h"
    events = [event(i) for i in range(10)]
    # Room for two lines per file, not three; two backups.
    with FaultHistory(d, max_bytes=size * 5 // 2, backups=2) as h:
        for e in events:
            h.append(e)
    names = sorted(p.name for p in d.iterdir())
    assert names == ["history.jsonl", "history.jsonl.1", "history.jsonl.2"]
    # Newest two in the current file, the two before in .1, before that in .2;
    # events 0..3 rotated away.
    def messages(name):
        return [json.loads(l)["message"] for l in (d / name).read_text().splitlines()]
    assert messages("history.jsonl") == ["event 8", "event 9"]
    assert messages("history.jsonl.1") == ["event 6", "event 7"]
    assert messages("history.jsonl.2") == ["event 4", "event 5"]
    assert all((d / n).stat().st_size <= size * 5 // 2 for n in names)
    h = FaultHistory(d, max_bytes=size * 5 // 2, backups=2)
    assert h.recent(100) == events[4:]
    assert h.recent(3) == events[7:]
    assert h.skipped_lines == 0


def test_a_day_of_trends_of_three_drives_rotates_no_raise_out_of_the_history(tmp_path):
    def trend(minutes: int, drive: int) -> HistoryRecord:
        """Of fixed width: x-, y- or z-axis, node 1 to 3, at 2024-05-01 00:00 + ``minutes`` (to 24:00)."""
        day, hour, minute = 1 + minutes // 1440, minutes % 1440 // 60, minutes % 60
        name = "xyz"[drive] + "-axis"
        return HistoryRecord(f"2024-05-0{day}T{hour:02d}:{minute:02d}:00.000Z", name, drive + 1, TREND, TREND,
                             None, f"TREND {name} (node {drive + 1}): R +3.1 %", drift={"R": 0.031})

    # bounds of 24 trend lines a file and two backups, for the faults and the trends alike: 72 trends in all,
    # where the day has 144 ten-minute trends of each of three drives, 432; had they shared the one file, the
    # raise of 00:00 would have rotated out with the oldest of them, and a restart forgotten the active fault
    size = len(trend(10, 0).to_json()) + 1
    bounds = {"max_bytes": 24 * size, "backups": 2}
    raised = HistoryRecord("2024-05-01T00:00:00.000Z", "y-axis", 2, "limit_exceeded", RAISE, 1.25, "RAISE")
    with FaultHistory(tmp_path, **bounds) as faults, FaultHistory(tmp_path, filename=TRENDS_FILENAME,
                                                                  **bounds) as trends:
        faults.append(raised)
        for minutes in range(10, 1441, 10):
            for drive in range(3):
                trends.append(trend(minutes, drive))
    assert FaultHistory(tmp_path, **bounds).active() == [raised]
    assert (tmp_path / "history.jsonl").read_text("utf-8") == raised.to_json() + "\n"
    # 432 = 18 files of 24: the last three full, 72 trends, the last 24 ten-minute slots: 20:10 to 24:00
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "history.jsonl", "trends.jsonl", "trends.jsonl.1", "trends.jsonl.2"]
    kept = FaultHistory(tmp_path, filename=TRENDS_FILENAME, **bounds).recent(1000)
    assert kept == [trend(minutes, drive) for minutes in range(20 * 60 + 10, 1441, 10) for drive in range(3)]
    assert (kept[0].timestamp, kept[0].drive, kept[-1].timestamp, kept[-1].drive) == (
        "2024-05-01T20:10:00.000Z", "x-axis", "2024-05-02T00:00:00.000Z", "z-axis")


def test_rotation_with_no_backups_keeps_only_the_current_file(tmp_path):
    size = line_size(tmp_path)
    d = tmp_path / "h"
    with FaultHistory(d, max_bytes=size, backups=0) as h:
        for i in range(3):
            h.append(event(i))
    assert [p.name for p in d.iterdir()] == ["history.jsonl"]
    assert FaultHistory(d, backups=0).recent(10) == [event(2)]


def test_a_record_larger_than_max_bytes_is_still_written(tmp_path):
    with FaultHistory(tmp_path, max_bytes=10, backups=1) as h:
        h.append(event(0))
        h.append(event(1))
    assert FaultHistory(tmp_path, backups=1).recent(10) == [event(0), event(1)]


def test_recent_tolerates_a_gap_in_the_rotated_files(tmp_path):
    # A crash in the middle of a rotation can leave .1 missing.
    (tmp_path / "history.jsonl.2").write_text(event(0).to_json() + "\n")
    (tmp_path / "history.jsonl").write_text(event(1).to_json() + "\n")
    assert FaultHistory(tmp_path, backups=3).recent(10) == [event(0), event(1)]


# -- torn and damaged lines ------------------------------------------------------


def test_torn_last_line_is_skipped(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(event(0))
        h.append(event(1))
    full = event(2).to_json()
    with open(tmp_path / "history.jsonl", "ab") as f:
        f.write(full[: len(full) // 2].encode())  # cut mid-record, no newline
    h = FaultHistory(tmp_path)
    assert h.recent(10) == [event(0), event(1)]
    assert h.skipped_lines == 1


def test_append_after_a_torn_line_starts_a_clean_line(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(event(0))
    with open(tmp_path / "history.jsonl", "ab") as f:
        f.write(b'{"timestamp":"2024-05-01T12:0')
    with FaultHistory(tmp_path) as h:
        h.append(event(1))
    h = FaultHistory(tmp_path)
    assert h.recent(10) == [event(0), event(1)]
    assert h.skipped_lines == 1


def test_zero_filled_tail_after_power_loss_is_skipped(tmp_path):
    with FaultHistory(tmp_path) as h:
        h.append(event(0))
    with open(tmp_path / "history.jsonl", "ab") as f:
        f.write(b"\0" * 64)
    h = FaultHistory(tmp_path)
    assert h.recent(10) == [event(0)]
    assert h.skipped_lines == 1


def test_damaged_lines_in_the_middle_are_skipped(tmp_path):
    good = [event(0).to_json(), event(1).to_json()]
    junk = ["not json", '{"timestamp": "2024-05-01T12:00:00.000Z"}', "[1, 2]", "\udcff"]
    body = "\n".join([good[0], *junk, good[1]]) + "\n"
    (tmp_path / "history.jsonl").write_bytes(body.encode("utf-8", "surrogateescape"))
    h = FaultHistory(tmp_path)
    assert h.recent(10) == [event(0), event(1)]
    assert h.skipped_lines == 4


# -- kill -9 ------------------------------------------------------------------------

CHILD = textwrap.dedent(
    """
    import json, sys
    from dcdiag_daemon.history import HistoryRecord, FaultHistory
    history = FaultHistory(sys.argv[1])
    history.append(HistoryRecord(**json.loads(sys.argv[2])))
    print("appended", flush=True)
    sys.stdin.read()  # block until killed; never close the history
    """
)


def append_then_kill(directory: Path, ev: HistoryRecord) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(directory), ev.to_json()],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
    )
    try:
        ready, _, _ = select.select([child.stdout], [], [], 30)
        assert ready, "child did not report its append within 30 s"
        line = child.stdout.readline()
        assert line == b"appended\n", (line, child.stderr.read() if child.poll() is not None else b"")
        assert child.poll() is None, "child exited instead of blocking"
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(timeout=30) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
        for stream in (child.stdin, child.stdout, child.stderr):
            stream.close()


def test_history_survives_kill_9_between_two_events(tmp_path):
    first, second = event(0), event(1, CLEAR)
    append_then_kill(tmp_path, first)
    append_then_kill(tmp_path, second)
    h = FaultHistory(tmp_path)
    assert h.recent(10) == [first, second]
    assert h.skipped_lines == 0
    assert (tmp_path / "history.jsonl").read_text("utf-8") == (
        first.to_json() + "\n" + second.to_json() + "\n"
    )


def test_unreadable_rotated_file_is_skipped_not_fatal(tmp_path):
    (tmp_path / "history.jsonl").write_text(event(1).to_json() + "\n")
    (tmp_path / "history.jsonl.1").mkdir()  # reading it raises IsADirectoryError
    assert FaultHistory(tmp_path, backups=2).recent(10) == [event(1)]


# -- active faults: what a restarted daemon carries over -------------------------------------


def line(second: int, drive: str, fault: str, action: str) -> str:
    """A history line written out by hand, as the module docstring gives it."""
    return json.dumps({"timestamp": f"2024-05-01T12:00:{second:02d}.000Z", "drive": drive, "node_id": 3,
                       "fault": fault, "action": action, "metric": None, "message": ""}) + "\n"


def test_active_faults_are_the_raises_not_cleared_since(tmp_path):
    (tmp_path / "history.jsonl").write_text(
        line(1, "x-axis", "unidentifiable", "raise") + line(2, "y-axis", "no_data", "raise")
        + line(3, "x-axis", "unidentifiable", "clear") + line(4, "y-axis", "unidentifiable", "raise")
        + line(5, "y-axis", "no_data", "raise") + '{"timestamp":"2024-05-01T12:0')  # a torn last line
    h = FaultHistory(tmp_path)
    active = h.active()
    assert [(r.drive, r.fault, r.timestamp) for r in active] == [
        ("y-axis", "no_data", "2024-05-01T12:00:02.000Z"),  # its first raise: the second one is no news
        ("y-axis", "unidentifiable", "2024-05-01T12:00:04.000Z")]
    assert h.skipped_lines == 1


def test_a_trend_in_history_jsonl_is_an_unreadable_line_neither_a_raise_nor_a_clear(tmp_path):
    def trend(second, drive, fault):
        return line(second, drive, fault, "trend")[:-2] + ', "drift": {"R": 0.03}}\n'

    # trends in history.jsonl, as the trend records' first builds wrote them (never released):
    # four unreadable lines; the one after a raise keeps it active, those whose fault names a fault kind
    # (not as the daemon wrote them, "trend") neither clear that fault nor raise it
    (tmp_path / "history.jsonl").write_text(
        line(1, "x-axis", "no_data", "raise") + trend(2, "x-axis", "trend") + trend(3, "x-axis", "no_data")
        + trend(4, "y-axis", "unidentifiable") + line(5, "y-axis", "no_data", "raise")
        + line(6, "y-axis", "no_data", "clear") + trend(7, "y-axis", "no_data"))
    h = FaultHistory(tmp_path)
    assert [(r.drive, r.fault, r.action, r.timestamp[-7:]) for r in h.active()] == [
        ("x-axis", "no_data", "raise", "01.000Z")]
    assert h.skipped_lines == 4


def test_active_faults_are_read_across_the_rotated_files_oldest_first(tmp_path):
    (tmp_path / "history.jsonl.2").write_text(line(1, "x-axis", "no_data", "raise")
                                              + line(2, "z-axis", "limit_exceeded", "raise"))
    (tmp_path / "history.jsonl.1").write_text(line(3, "x-axis", "no_data", "clear"))
    (tmp_path / "history.jsonl").write_text(line(4, "x-axis", "no_data", "raise"))
    assert [(r.drive, r.fault, r.timestamp[-7:]) for r in FaultHistory(tmp_path, backups=2).active()] == [
        ("z-axis", "limit_exceeded", "02.000Z"), ("x-axis", "no_data", "04.000Z")]


def test_no_history_has_no_active_faults(tmp_path):
    assert FaultHistory(tmp_path / "missing").active() == []
