"""replay reads every format python-can's LogReader reads, written by python-can's own writers,
and says of an empty or damaged log what it is, where it broke and what it judged.

The frames come from ``simulate``'s candump log, read back by python-can's
LogReader and written by its Logger in each format: the replay of each must
equal the replay of the candump log.
"""

from __future__ import annotations

import json
import os
import random
import time

import can
import pytest

from dcdiag_daemon import cli

from .conftest import DRIVES

X_AXIS = str(DRIVES / "x-axis.yaml")
EX_DATAERR, EX_USAGE = os.EX_DATAERR, os.EX_USAGE
FORMATS = [".asc", ".blf", ".csv", ".db", ".trc", ".log.gz", ".asc.gz", ".csv.gz", ".trc.gz", ".mf4"]


def write_with_python_can(messages: list[can.Message], path: str) -> None:
    writer = can.Logger(path)
    for msg in messages:
        writer.on_message_received(msg)
    if path.endswith(".db"):
        # python-can 4.6's SqliteWriter drops what is still queued at stop(): let its thread write all first
        deadline = time.monotonic() + 30
        while writer.num_frames < len(messages) and time.monotonic() < deadline:
            time.sleep(0.05)
    writer.stop()


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("formats")
    candump = folder / "run.log"
    assert cli.main(["simulate", X_AXIS, "--duration", "0.5", "--seed", "3", "--fault", "jam:5Nm@0.2s",
                     "--output", str(candump)]) == 0
    messages = list(can.LogReader(str(candump)))
    made = {".log": candump}
    for suffix in FORMATS:
        if suffix == ".mf4" and getattr(can.io.mf4, "asammdf", None) is None:
            continue
        made[suffix] = folder / f"run{suffix}"
        write_with_python_can(messages, str(made[suffix]))
    return made


def replay(path, capsys, *extra):
    status = cli.main(["replay", str(path), "--profiles", X_AXIS, *extra])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.mark.parametrize("suffix", FORMATS)
def test_every_format_replays_as_the_candump_log_does(logs, suffix, capsys, tmp_path):
    if suffix not in logs:
        pytest.skip(f"{suffix} needs asammdf, which is not installed")
    status, reference, _ = replay(logs[".log"], capsys, "--report", str(tmp_path / "a.json"))
    assert status == 0
    # 0.5 s of 1 ms steps, each a SYNC, TPDO1 and TPDO2 (x-axis.yaml: sync: true)
    assert reference.startswith("1500 frames, ")
    assert "jam" in reference or "unidentifiable" in reference  # the jam at 0.2 s is judged
    status, out, err = replay(logs[suffix], capsys, "--report", str(tmp_path / "b.json"))
    assert status == 0, err
    assert out == reference
    a, b = (to_microseconds(json.loads((tmp_path / name).read_text())) for name in ("a.json", "b.json"))
    assert a["drives"] == b["drives"] and a["frames"] == b["frames"]


def to_microseconds(value):
    """The report with its numbers to 1e-6 (TRC stores a time in ms to 3 decimals: the same stamp, another float)."""
    if isinstance(value, float):
        return round(value, 6)
    if isinstance(value, dict):
        return {k: to_microseconds(v) for k, v in value.items()}
    if isinstance(value, list):
        return [to_microseconds(v) for v in value]
    return value


@pytest.mark.parametrize("content, words", [
    (b"", "the log is empty (0 bytes): no frame to judge"),
    (b"\n\n", "the log holds no frame: nothing to judge"),
])
def test_an_empty_log_is_a_data_error_saying_so(tmp_path, capsys, content, words):
    path = tmp_path / "empty.log"
    path.write_bytes(content)
    status, out, err = replay(path, capsys)
    assert status == EX_DATAERR and out == "" and err == f"error: {path}: {words}\n"


def test_a_python_can_log_without_frames_is_empty(tmp_path, capsys):
    path = tmp_path / "none.csv"
    write_with_python_can([], str(path))  # the header line alone
    status, out, err = replay(path, capsys)
    assert status == EX_DATAERR and err == f"error: {path}: the log holds no frame: nothing to judge\n"


def test_bytes_that_are_not_utf8_in_a_text_log_are_named_by_offset(logs, tmp_path, capsys):
    data = logs[".asc"].read_bytes()
    middle = data.index(b"\n", len(data) // 2) + 1  # the start of a line half-way through
    path = tmp_path / "damaged.asc"
    path.write_bytes(data[:middle] + b"\xff\xfe" + data[middle:])
    status, out, err = replay(path, capsys)
    assert status == EX_DATAERR and err.count("\n") == 1
    assert f"error: {path}: damaged at byte offset {middle} (after " in err
    # python-can decodes the file by chunks of 8 KiB: what shares the bad bytes' chunk is lost with them
    frames_before = data[:middle].count(b" Rx ")  # the .asc lines of frames before the damage
    judged = int(err.split("judged the ")[1].split(" ")[0])
    shortest = min(len(line) + 1 for line in data.splitlines() if b" Rx " in line)
    assert frames_before - 8192 // shortest - 1 <= judged <= frames_before
    assert out.startswith(f"{judged} frames, ")  # the summary of what could be read


def test_a_line_that_is_no_frame_in_a_candump_log_is_named_by_line(logs, tmp_path, capsys):
    lines = logs[".log"].read_text().splitlines(keepends=True)
    path = tmp_path / "damaged.log"
    path.write_text("".join(lines[:700] + ["garbage here\n"] + lines[700:]))
    status, out, err = replay(path, capsys)
    assert status == EX_DATAERR
    assert err == (f"error: {path}:701: not a candump frame: 'garbage here' (after 700 frames); "
                   "judged the 700 frames before it\n")
    assert out.startswith("700 frames, ")


# A .blf is zlib-compressed in containers: damage reads as a broken container or as bad compressed data.
@pytest.mark.parametrize("suffix, kinds", [(".blf", ("BLFParseError", "decompressing data")), (".db", ("DatabaseError",))])
def test_a_damaged_binary_log_names_what_broke(logs, tmp_path, capsys, suffix, kinds):
    data = logs[suffix].read_bytes()
    path = tmp_path / f"damaged{suffix}"
    garbage = random.Random(17).randbytes(256)  # the same damage every run: what a reader makes of it depends on the bytes
    path.write_bytes(data[: len(data) // 2] + garbage + data[len(data) // 2:])
    status, out, err = replay(path, capsys)
    assert status == EX_DATAERR and err.count("\n") == 1 and f"error: {path}: damaged" in err
    assert any(kind in err for kind in kinds)


@pytest.mark.parametrize("flag", ["--report", "--output", "--trace"])
def test_output_paths_are_checked_before_the_work(logs, tmp_path, capsys, flag):
    target = tmp_path / "missing" / ("r.json" if flag == "--report" else "out.log" if flag == "--output" else "t.csv")
    status, out, err = replay(logs[".log"], capsys, flag, str(target))
    assert status == EX_USAGE and out == ""  # no replay ran
    assert err == f"error: {flag} {target}: no folder {target.parent}\n"


def test_a_log_format_python_can_does_not_read_is_a_usage_error(tmp_path, capsys):
    path = tmp_path / "run.txt"
    path.write_text("(0.0) vcan0 181#00\n")
    status, _, err = replay(path, capsys)
    assert status == EX_USAGE and "expected a file ending in .asc, .blf, .csv, .db, .log" in err


def test_the_summary_prints_numbers_to_the_precision_of_their_meaning(logs, capsys):
    status, out, _ = replay(logs[".log"], capsys)
    first = out.splitlines()[0]
    # candump stamps to the microsecond; the last of 500 steps of 1 ms starts at 0.499 s plus two frame gaps
    assert first == "1500 frames, 0.499040 s of log from 0.000000 s"
    eq19 = out.split("min eq. 19 ")[1].split(" ")[0]
    assert eq19 == "-inf" or len(eq19.split(".")[1]) == 4  # gamma has 3 digits; one more says the margin
