"""``dcdiag-daemon faults``: the fault history as a table and as JSON, from a history written by hand.

The state directory holds the trend records beside the faults, in trends.jsonl, as the daemon writes them:
``faults`` reads history.jsonl, ``faults --trends`` trends.jsonl."""

import json
import subprocess
import sys

from dcdiag_daemon.history import TREND, TRENDS_FILENAME, FaultHistory, HistoryRecord

TRENDS = [("2026-12-15T03:10:00.000Z", "y-axis", 2, {"R": 0.0123, "kE": -0.004, "J": 0.05}),
          ("2026-12-15T03:20:00.000Z", "y-axis", 2, {"R": 0.0151, "kE": -0.0049, "J": 0.0449}),
          ("2026-12-15T03:20:00.000Z", "x-axis", 1, {"R": -0.1}),  # kE's and J's fits without a level yet
          ("2026-12-15T04:10:00.000Z", "x-axis", 1, {"R": -0.0961, "J": -0.0004})]  # J -0.04 %: +0.0


def cli(*args):
    return subprocess.run([sys.executable, "-m", "dcdiag_daemon", *args], capture_output=True, text=True, timeout=60)


def history(tmp_path):
    (tmp_path / "freeze").mkdir()
    kept = "freeze/20261215T031200.000Z_y-axis_unidentifiable.log"
    (tmp_path / kept).write_text("(1797139920.000000) can0 080#\n")
    with FaultHistory(tmp_path, filename=TRENDS_FILENAME) as h:
        for time, drive, node, drift in TRENDS:
            h.append(HistoryRecord(time, drive, node, TREND, TREND, None, f"TREND {drive}", drift=drift))
    with FaultHistory(tmp_path) as h:
        h.append(HistoryRecord("2026-12-15T03:12:00.000Z", "y-axis", 2, "unidentifiable", "raise", float("-inf"),
                               "RAISE y-axis (node 2) unidentifiable", freeze=kept))
        h.append(HistoryRecord("2026-12-15T03:12:03.500Z", "y-axis", 2, "unidentifiable", "clear", None,
                               "CLEAR y-axis (node 2) unidentifiable"))
        h.append(HistoryRecord("2026-12-15T04:00:00.250Z", "x-axis", 1, "measuring_system", "raise", 7.25,
                               "RAISE x-axis (node 1) measuring_system", cause="speed sensor gain",
                               freeze="freeze/20261215T040000.250Z_x-axis_measuring_system.log"))
    # a line from before the history had cause and freeze fields
    with open(tmp_path / "history.jsonl", "a") as f:
        f.write('{"timestamp":"2026-12-15T05:00:00.000Z","drive":"z-axis","node_id":3,"fault":"no_data",'
                '"action":"raise","metric":0.06,"message":"RAISE z-axis (node 3) no_data"}\n')
    return kept


def test_table_lists_each_raise_with_its_clear_cause_and_freeze_file(tmp_path):
    history(tmp_path)
    out = cli("faults", "--state-dir", str(tmp_path))
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines()]
    assert rows[0] == ["time", "drive", "fault", "metric", "cause", "cleared", "freeze"]
    assert rows[1] == ["2026-12-15T03:12:00.000Z", "y-axis", "unidentifiable", "-", "-", "2026-12-15T03:12:03.500Z",
                       "freeze/20261215T031200.000Z_y-axis_unidentifiable.log"]
    assert rows[2] == ["2026-12-15T04:00:00.250Z", "x-axis", "measuring_system", "7.25", "speed", "sensor", "gain",
                       "active", "freeze/20261215T040000.250Z_x-axis_measuring_system.log", "(not", "on", "disk)"]
    assert rows[3] == ["2026-12-15T05:00:00.000Z", "z-axis", "no_data", "0.06", "-", "active", "-"]
    assert len(rows) == 4
    assert out.stderr == ""


def test_a_trend_line_in_history_jsonl_is_skipped_as_unreadable(tmp_path):
    # as the trend records' first builds (never released) wrote them, among the faults
    history(tmp_path)
    with open(tmp_path / "history.jsonl", "a") as f:
        f.write('{"timestamp":"2026-12-15T06:00:00.000Z","drive":"x-axis","node_id":1,"fault":"trend",'
                '"action":"trend","metric":null,"message":"TREND x-axis","drift":{"R":0.5}}\n')
    out = cli("faults", "--state-dir", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert [line.split()[:3] for line in out.stdout.splitlines()] == [
        ["time", "drive", "fault"], ["2026-12-15T03:12:00.000Z", "y-axis", "unidentifiable"],
        ["2026-12-15T04:00:00.250Z", "x-axis", "measuring_system"], ["2026-12-15T05:00:00.000Z", "z-axis", "no_data"]]
    assert f"note: 1 unreadable line(s) in {tmp_path / 'history.jsonl'}* skipped\n" in out.stderr
    out = cli("faults", "--state-dir", str(tmp_path), "--trends")
    assert [line.split()[0] for line in out.stdout.splitlines()[1:]] == [time for time, *_ in TRENDS]


def test_json_is_strict_and_complete(tmp_path):
    kept = history(tmp_path)
    out = cli("faults", "--state-dir", str(tmp_path), "--json")
    assert out.returncode == 0, out.stderr
    faults = json.loads(out.stdout, parse_constant=lambda c: pytest_fail(c))
    assert [(f["drive"], f["fault"], f["metric"], f["cause"], f["cleared"], f["freeze"], f["freeze_kept"])
            for f in faults] == [
        ("y-axis", "unidentifiable", None, None, "2026-12-15T03:12:03.500Z", kept, True),
        ("x-axis", "measuring_system", 7.25, "speed sensor gain", None,
         "freeze/20261215T040000.250Z_x-axis_measuring_system.log", False),
        ("z-axis", "no_data", 0.06, None, None, None, False),
    ]


def pytest_fail(constant):
    raise AssertionError(f"not strict JSON: {constant}")


def test_trends_lists_the_trend_records_alone_in_percent(tmp_path):
    history(tmp_path)
    out = cli("faults", "--state-dir", str(tmp_path), "--trends")
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [
        "time                      drive   R %    kE %  J %",
        "2026-12-15T03:10:00.000Z  y-axis  +1.2   -0.4  +5.0",
        "2026-12-15T03:20:00.000Z  y-axis  +1.5   -0.5  +4.5",
        "2026-12-15T03:20:00.000Z  x-axis  -10.0  -     -",
        "2026-12-15T04:10:00.000Z  x-axis  -9.6   -     +0.0"]
    out = cli("faults", "--state-dir", str(tmp_path), "--trends", "--json")
    assert json.loads(out.stdout) == [{"time": time, "drive": drive, "node_id": node, "drift": drift,
                                       "message": f"TREND {drive}"} for time, drive, node, drift in TRENDS]


def test_a_history_of_faults_only_has_no_trend_and_one_of_trends_only_no_fault(tmp_path):
    with FaultHistory(tmp_path / "faults") as h:
        h.append(HistoryRecord("2026-12-15T03:12:00.000Z", "y-axis", 2, "no_data", "raise", 0.06, "RAISE"))
    with FaultHistory(tmp_path / "trends", filename=TRENDS_FILENAME) as h:
        h.append(HistoryRecord(*TRENDS[0][:3], TREND, TREND, None, "TREND", drift=TRENDS[0][3]))
    out = cli("faults", "--state-dir", str(tmp_path / "faults"), "--trends")
    assert (out.returncode, out.stdout) == (0, f"no trend recorded in {tmp_path / 'faults' / 'trends.jsonl'}\n")
    out = cli("faults", "--state-dir", str(tmp_path / "trends"))
    assert (out.returncode, out.stdout) == (0, f"no fault recorded in {tmp_path / 'trends' / 'history.jsonl'}\n")


def test_an_empty_history_and_a_missing_directory(tmp_path):
    out = cli("faults", "--state-dir", str(tmp_path))
    assert out.returncode == 0 and out.stdout.startswith("no fault recorded in")
    out = cli("faults", "--state-dir", str(tmp_path / "nowhere"))
    assert out.returncode == 64 and "no such directory" in out.stderr and "Traceback" not in out.stderr
