"""Freeze frames: the ring, the window around a raise, the files and their bounds, a refusing disk.

The expected frames are picked from the fed stream by hand (by id and
time); the files are read back with python-can's own candump reader.
"""

import errno
import math
import os
import subprocess
import threading
from pathlib import Path

import can
import pytest

from dcdiag_daemon.codec import FrameDecoder
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import FaultEvent
from dcdiag_daemon.freeze.capture import MAX_RING_FRAMES, FrameRing, FreezeCapture, ring_capacity
from dcdiag_daemon.freeze.recorder import FreezeRecorder
from dcdiag_daemon.freeze.store import PART_SUFFIX, FreezeStore, freeze_name
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES

PROFILES = load_profiles([str(DRIVES / "x-axis.yaml"), str(DRIVES / "y-axis.yaml")])  # nodes 1 and 2, 1 ms
T0 = 1_797_170_000.0


def bus_frames(seconds, t0=T0):
    """SYNC, then both PDOs of nodes 1 and 2 every 1 ms, and a frame of nobody's (0x123)."""
    out = []
    for k in range(round(seconds * 1000)):
        t = t0 + k * 1e-3
        out.append((t, 0x080, b"", False, False))
        for node in (1, 2):
            out.append((t + 1e-5 * node, 0x180 + node, bytes([k % 256, node]) * 4, False, False))
            out.append((t + 2e-5 * node, 0x280 + node, bytes([node, k % 256]) * 4, False, False))
        out.append((t + 5e-5, 0x123, b"\x01", False, False))
    return out


def mine(frames, node):
    return [f for f in frames if f[1] in (0x080, 0x180 + node, 0x280 + node)]


def read_back(path):
    return [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_remote_frame)
            for m in can.CanutilsLogReader(str(path))]


def same(got, expected):
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        assert g[1:] == (e[1], bytes(e[2]), e[3], e[4])
        assert g[0] == pytest.approx(e[0], abs=1e-6)


def test_ring_size_follows_the_profile_and_is_bounded():
    decoder = FrameDecoder(PROFILES)
    capture = FreezeCapture(PROFILES, decoder, 2.0, 1.0)
    # 3 s of 1 ms steps of 3 frames (SYNC, TPDO1, TPDO2): 9000 frames, with 25 % slack and one step
    assert [r.capacity for r in capture.rings] == [11253, 11253]
    assert ring_capacity(1e-6, 3, 3.0) == MAX_RING_FRAMES


def test_ring_keeps_the_last_frames_in_order():
    ring = FrameRing(4)
    for k in range(10):
        ring.append(float(k), k, b"", False, False, k)
    assert [f[0] for f in ring.since(0)] == [6.0, 7.0, 8.0, 9.0]
    assert [f[0] for f in ring.since(8)] == [8.0, 9.0]
    assert [f[0] for f in ring.since(0, 7.0, 8.0)] == [7.0, 8.0]


def test_window_holds_the_drives_frames_before_and_after_the_raise():
    decoder = FrameDecoder(PROFILES)
    capture = FreezeCapture(PROFILES, decoder, 2.0, 1.0)
    frames = bus_frames(10)
    raise_at = T0 + 5.0  # a step's start: its SYNC has come, its PDOs too
    arrived = [f for f in frames if f[0] <= raise_at + 2.1e-5]
    later = frames[len(arrived):]
    for f in arrived:
        capture.on_frame(f[1], f[2], f[0], f[3], f[4])
    before = capture.open("w", 0, raise_at)
    same(before, [f for f in mine(arrived, 1) if f[0] >= raise_at - 2.0])
    assert capture.completed(raise_at + 0.5) == []
    for f in later:
        if f[0] > raise_at + 1.5:
            break
        capture.on_frame(f[1], f[2], f[0], f[3], f[4])
    [(window, after)] = capture.completed(raise_at + 1.5)
    same(after, [f for f in mine(later, 1) if f[0] <= raise_at + 1.0])
    assert window.key == "w" and capture.open_windows == 0
    assert after[-1][0] <= raise_at + 1.0 < mine(later, 1)[len(after)][0]


def test_names_sort_by_time_and_are_safe():
    assert freeze_name(T0 + 0.1234, "x axis/1", "unidentifiable") == \
        "20261213T135320.123Z_x-axis-1_unidentifiable.log"
    assert freeze_name(T0, "a", "b") < freeze_name(T0 + 0.001, "a", "b")


def raise_event(t, kind=FaultKind.UNIDENTIFIABLE):
    return FaultEvent(t, kind, Transition.RAISE, -math.inf)


def record(recorder, frames, raises):
    """Feed ``frames``, raising drive 0 at each time of ``raises``; poll as the daemon does."""
    pending, names = sorted(raises), []
    for f in frames:
        recorder.on_frame(f[1], f[2], f[0], f[3], f[4])
        while pending and f[0] >= pending[0]:
            names.append(recorder.on_raise(0, "x-axis", raise_event(pending.pop(0))))
        recorder.poll(f[0])
    return names


def test_a_file_per_raise_complete_under_its_own_name(tmp_path):
    store = FreezeStore(tmp_path / "freeze", channel="can0")
    assert store.start() == 0
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES))
    frames = bus_frames(6)
    [name] = record(recorder, frames, [T0 + 3.0])
    assert name == "freeze/20261213T135323.000Z_x-axis_unidentifiable.log"
    recorder.writer.wait()  # the file is written on the writer thread: compiled, the test came first
    path = tmp_path / name
    sent = [f for f in mine(frames, 1) if T0 + 1.0 <= f[0] <= T0 + 4.0]
    same(read_back(path), sent)
    assert "(1797170001.000000) can0 080#" in path.read_text().splitlines()[0]
    assert list((tmp_path / "freeze").iterdir()) == [path]


def test_the_file_is_a_part_file_until_its_window_ends(tmp_path):
    store = FreezeStore(tmp_path)
    store.start()
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES))
    frames = bus_frames(3.5)
    record(recorder, frames, [T0 + 3.0])
    recorder.writer.wait()  # the writer thread has begun it
    [part] = tmp_path.iterdir()
    assert part.name.endswith(".log" + PART_SUFFIX)
    recorder.close()  # a clean stop completes it with what it has
    [complete] = tmp_path.iterdir()
    assert complete.name == part.name[:-len(PART_SUFFIX)]
    assert read_back(complete)[-1][0] == pytest.approx(frames[-1][0] - 5e-5 + 2e-5, abs=1e-6)


def test_oldest_files_go_first_beyond_the_count(tmp_path):
    store = FreezeStore(tmp_path, max_files=3)
    store.start()
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES), before=0.1, after=0.1)
    names = record(recorder, bus_frames(5.5), [T0 + s for s in (1, 2, 3, 4, 5)])
    recorder.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [n.split("/")[1] for n in names[2:]]
    assert store.removed == 2


def test_oldest_files_go_first_beyond_the_bytes(tmp_path):
    one = 201 * 3 * len("(1797170000.000000) can0 181#0001000100010001\n")  # 0.2 s of one drive, about
    store = FreezeStore(tmp_path, max_bytes=int(2.5 * one))
    store.start()
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES), before=0.1, after=0.1)
    names = record(recorder, bus_frames(5.5), [T0 + s for s in (1, 2, 3, 4, 5)])
    recorder.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [n.split("/")[1] for n in names[3:]]
    assert sum(p.stat().st_size for p in tmp_path.iterdir()) <= 2.5 * one


def test_a_restart_removes_part_files_and_counts_the_complete_ones(tmp_path):
    (tmp_path / "20261215T000000.000Z_x-axis_no_data.log").write_text("(1.000000) can0 080#\n")
    (tmp_path / "20261215T000001.000Z_x-axis_no_data.log.part").write_text("(1.0000")
    store = FreezeStore(tmp_path, max_files=1)
    assert store.start() == 1
    assert store.files == ["20261215T000000.000Z_x-axis_no_data.log"]
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES), before=0.1, after=0.1)
    [name] = record(recorder, bus_frames(1.5), [T0 + 1.0])
    recorder.close()
    assert [p.name for p in tmp_path.iterdir()] == [name.split("/")[1]]  # the old one made room


class Refusing:
    """os.write raising ``code`` from the first write on: a full disk, injected."""

    def __init__(self, monkeypatch, code):
        import dcdiag_daemon.freeze.store as store_module

        def write(fd, data):
            raise OSError(code, os.strerror(code))

        monkeypatch.setattr(store_module.os, "write", write)


def storm(store, seconds=6.5):
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES), before=0.2, after=0.2)
    names = record(recorder, bus_frames(seconds), [T0 + s for s in range(1, int(seconds))])
    recorder.close()
    return names


def test_a_full_disk_is_said_once_and_leaves_no_file(tmp_path, monkeypatch):
    said = []
    store = FreezeStore(tmp_path, warn=said.append)
    store.start()
    Refusing(monkeypatch, errno.ENOSPC)
    names = storm(store)  # named at each raise (the history records them), refused on the writer's thread
    assert len(names) == 5 and all(names)
    assert len(said) == 1 and "No space left on device (ENOSPC)" in said[0] and str(tmp_path) in said[0]
    assert list(tmp_path.iterdir()) == [] and store.dropped == 5


def small_filesystem(path, options):
    path.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)]).returncode:
        pytest.skip("needs root to mount a small tmpfs")


@pytest.fixture
def tiny_disk(tmp_path):
    path = tmp_path / "tiny"
    small_filesystem(path, "size=64k")
    yield path
    subprocess.run(["umount", str(path)], check=True)


def test_a_really_full_disk_keeps_what_fits(tiny_disk):
    said = []
    store = FreezeStore(tiny_disk, warn=said.append)
    store.start()
    storm(store)  # each file about 28 kB: two fit in 64 kB, then the disk is full
    assert len(said) == 1 and "ENOSPC" in said[0]
    files = sorted(tiny_disk.iterdir())
    assert 1 <= len(files) < 5 and store.dropped == 5 - len(files)
    for path in files:
        assert path.suffix == ".log"
        assert len(read_back(path)) == 401 + 2 * 400  # SYNC from -0.2 s to +0.2 s, the PDOs of all but the last


def test_a_read_only_directory_is_said_once(tmp_path):
    said = []
    path = tmp_path / "ro"
    if os.geteuid() == 0:  # root writes through mode bits: a read-only mount instead
        small_filesystem(path, "size=64k,ro")
    else:
        path.mkdir(mode=0o555)
    try:
        store = FreezeStore(path, warn=said.append)
        store.start()
        storm(store)
        assert list(path.iterdir()) == [] and store.dropped == 5
        assert len(said) == 1 and ("EROFS" in said[0] or "EACCES" in said[0])
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", str(path)], check=True)


CHILD = r"""
import sys, time
sys.path.insert(0, sys.argv[2])
from test_freeze_child import run
run(sys.argv[1])
"""


def test_kill_9_while_writing_leaves_earlier_files_complete_and_the_history_parseable(tmp_path):
    """A child records three raises, the history naming each file, and is killed while the third is written."""
    import signal
    import sys
    import textwrap

    from dcdiag_daemon.history import FaultHistory

    helper = tmp_path / "helper"
    helper.mkdir()
    (helper / "test_freeze_child.py").write_text(textwrap.dedent(f"""
        import math, sys, time
        from dcdiag_daemon.codec import FrameDecoder
        from dcdiag_daemon.core.decision import FaultKind, Transition
        from dcdiag_daemon.core.diagnosis import FaultEvent
        from dcdiag_daemon.freeze.recorder import FreezeRecorder
        from dcdiag_daemon.freeze.store import FreezeStore
        from dcdiag_daemon.history import FaultHistory, HistoryRecord
        from dcdiag_daemon.profiles import load_profiles

        def run(state):
            profiles = load_profiles([{str(DRIVES / 'x-axis.yaml')!r}, {str(DRIVES / 'y-axis.yaml')!r}])
            store = FreezeStore(state + "/freeze")
            store.start()
            recorder = FreezeRecorder(store, profiles, FrameDecoder(profiles), before=0.2, after=0.5)
            history = FaultHistory(state)
            raises = [{T0} + 1.0, {T0} + 2.0, {T0} + 3.0]
            for k in range(3500):
                t = {T0} + k * 1e-3
                for can_id, data in ((0x80, b""), (0x181, bytes(8)), (0x281, bytes(8))):
                    recorder.on_frame(can_id, data, t)
                if raises and t >= raises[0]:
                    event = FaultEvent(raises.pop(0), FaultKind.UNIDENTIFIABLE, Transition.RAISE, -math.inf)
                    name = recorder.on_raise(0, "x-axis", event)
                    history.append(HistoryRecord("2026-12-13T13:53:2%d.000Z" % (3 - len(raises)), "x-axis", 1,
                                                 "unidentifiable", "raise", None, "RAISE", freeze=name))
                    if not raises:
                        recorder.writer.wait()  # its .part is on disk
                        print("writing", flush=True)
                        time.sleep(60)  # killed here, its window open, its file a .part
                recorder.poll(t)
        """))
    state = tmp_path / "state"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(state), str(helper)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline() == "writing\n"
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        child.kill()
    records = FaultHistory(state).recent(10)
    assert [r.freeze is not None for r in records] == [True, True, True]
    files = sorted((state / "freeze").iterdir())
    assert [f.name for f in files] == [r.freeze.split("/")[1] for r in records[:2]] + \
        [records[2].freeze.split("/")[1] + PART_SUFFIX]
    for f, raised in zip(files[:2], (T0 + 1.0, T0 + 2.0)):
        steps = [T0 + k * 1e-3 for k in range(3500) if raised - 0.2 <= T0 + k * 1e-3 <= raised + 0.5]
        assert [m[0] for m in read_back(f)] == pytest.approx([t for t in steps for _ in range(3)], abs=1e-6)
    store = FreezeStore(state / "freeze")
    assert store.start() == 1  # the next start removes the incomplete one
    assert sorted((state / "freeze").iterdir()) == files[:2]


class StuckDisk:
    """os.write of the freeze store waiting until ``release`` is set: a disk that stalls, injected."""

    def __init__(self, monkeypatch):
        import dcdiag_daemon.freeze.store as store_module

        self.release = threading.Event()
        self.writes = 0
        real = store_module.os.write

        def write(fd, data):
            self.writes += 1
            assert self.release.wait(timeout=60), "the test never released the disk"
            return real(fd, data)

        monkeypatch.setattr(store_module.os, "write", write)


def test_a_stuck_disk_delays_no_raise_and_a_clean_stop_completes_every_file(tmp_path, monkeypatch):
    disk = StuckDisk(monkeypatch)
    store = FreezeStore(tmp_path)
    store.start()
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES), before=0.2, after=0.2)
    frames = bus_frames(5.5)
    # the whole log and its five raises go through while the writer thread waits on the disk
    names = record(recorder, frames, [T0 + s for s in (1, 2, 3, 4, 5)])
    assert len(names) == 5 and all(names) and not list(tmp_path.glob("*.log"))
    assert disk.writes >= 1 and not disk.release.is_set()
    disk.release.set()
    recorder.close()  # a clean stop: everything handed over is written, fsynced and named
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(n.split("/")[1] for n in names)
    for name, raised in zip(names, (1, 2, 3, 4, 5)):
        sent = [f for f in mine(frames, 1) if T0 + raised - 0.2 <= f[0] <= T0 + raised + 0.2]
        same(read_back(tmp_path / name.split("/")[1]), sent)


def test_a_disk_too_far_behind_keeps_no_file_for_the_next_raises_and_says_so_once(tmp_path, monkeypatch):
    disk = StuckDisk(monkeypatch)
    said = []
    store = FreezeStore(tmp_path, warn=said.append)
    store.start()
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES), before=0.2, after=0.2, max_pending=2)
    names = record(recorder, bus_frames(5.5), [T0 + s for s in (1, 2, 3, 4, 5)])
    assert all(names[:2]) and names[2:] == [None, None, None] and recorder.writer.skipped == 3
    assert len(said) == 1 and "2 files behind" in said[0] and "judging goes on" in said[0]
    disk.release.set()
    recorder.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(n.split("/")[1] for n in names[:2])


def test_a_replays_writer_keeps_every_file_however_far_behind_its_disk_is(tmp_path, monkeypatch):
    """Replay (no bound) neither drops nor waits: the finishes that make room come from its own thread."""
    disk = StuckDisk(monkeypatch)
    store = FreezeStore(tmp_path)
    store.start()
    recorder = FreezeRecorder(store, PROFILES, FrameDecoder(PROFILES), before=0.1, after=0.1, max_pending=None)
    raises = [T0 + 1.0 + 0.005 * k for k in range(40)]  # 40 raises within 0.2 s, more than MAX_PENDING
    names = record(recorder, bus_frames(1.5), raises)
    assert len(names) == 40 and all(names)
    disk.release.set()
    recorder.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(n.split("/")[1] for n in names)
