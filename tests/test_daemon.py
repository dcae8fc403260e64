"""The daemon loop against a scripted bus: errors survived, nothing lost quietly."""

import errno
import threading

import can
import cantools

from dcdiag_daemon.daemon import Daemon, DaemonOptions
from dcdiag_daemon.engine import Callbacks
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES

DB = cantools.database.load_file(str(DRIVES / "dcdiag.dbc"))
TPDO1, TPDO2 = DB.get_message_by_name("TPDO1"), DB.get_message_by_name("TPDO2")


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def step_messages(t, speed, planned, node=1):
    return [
        can.Message(timestamp=t, arbitration_id=0x080, data=b"", is_extended_id=False),
        can.Message(timestamp=t, arbitration_id=0x180 + node, is_extended_id=False,
                    data=TPDO1.encode({"PositionActual": 0.0, "VelocityActual": speed})),
        can.Message(timestamp=t, arbitration_id=0x280 + node, is_extended_id=False,
                    data=TPDO2.encode({"CurrentActual": 1.0, "VelocityDemand": planned, "VoltageActual": 30.0})),
    ]


class ScriptedBus:
    """recv() plays a script of messages and exceptions, advancing the clock; then stops the daemon."""

    def __init__(self, script, clock, daemon_ref, send_error=None):
        self.script = list(script)
        self.clock = clock
        self.daemon_ref = daemon_ref
        self.sent = []  # the alarm frames
        self.heartbeats = []  # (the clock when sent, the frame)
        self.send_error = send_error
        self.filters = None
        self.closed = False

    def recv(self, timeout=None):
        if not self.script:
            self.daemon_ref[0].stop_requested.set()
            return None
        item = self.script.pop(0)
        if isinstance(item, Exception):
            raise item
        if item is None:
            self.clock.t += timeout
            return None
        self.clock.t = max(self.clock.t, item.timestamp)
        return item

    def send(self, msg, timeout=None):
        if self.send_error is not None:
            raise self.send_error
        if msg.arbitration_id == 0x700 + 0x7E:  # CiA 301 heartbeat of node 0x7E
            self.heartbeats.append((self.clock.t, msg))
        else:
            self.sent.append(msg)

    def set_filters(self, filters):
        self.filters = filters

    def shutdown(self):
        self.closed = True


def make_daemon(scripts, listen_only=False, send_error=None, profiles=("x-axis.yaml",)):
    """A daemon whose n-th bus opening plays scripts[n]; a script that is an exception fails the opening."""
    clock = Clock()
    ref = [None]
    lines, buses = [], []

    def open_bus(ids):
        script = scripts.pop(0)
        if isinstance(script, Exception):
            raise script
        if script and isinstance(script[0], can.Message):  # time passed while the bus was closed
            clock.t = max(clock.t, script[0].timestamp)
        bus = ScriptedBus(script, clock, ref, send_error)
        buses.append(bus)
        return bus

    pipeline = Pipeline(load_profiles([DRIVES / p for p in profiles]), clock())
    daemon = Daemon(open_bus, pipeline, "test", None,
                    DaemonOptions(node_id=0x7E, listen_only=listen_only, backoff=(0.0,)),
                    clock=clock, wall=clock, observers=[Callbacks(on_line=lambda line: lines.append(line.text))])
    ref[0] = daemon
    return daemon, lines, buses, clock


def steps(t0, n, speed, planned):
    return [m for k in range(n) for m in step_messages(t0 + k * 1e-3, speed, planned)]


def test_stall_raises_an_alarm_frame_that_cantools_decodes():
    daemon, lines, buses, clock = make_daemon([steps(1000.0, 50, 100.0, 100.0) + steps(1000.05, 30, 0.0, 100.0)])
    daemon.run()
    alarms = [DB.decode_message(m.arbitration_id, m.data) for m in buses[0].sent]
    # first the error reset of a (re)start (DriveId 0); a stalled shaft while the current still drives it
    # leaves the model too: residual beside eq. 19
    assert (alarms[0]["DriveId"], str(alarms[0]["Fault"])) == (0, "cleared")
    assert sorted((a["DriveId"], str(a["Fault"])) for a in alarms[1:]) == [(1, "residual"), (1, "unidentifiable")]
    assert any("RAISE x-axis (node 1) unidentifiable" in line for line in lines)
    assert buses[0].closed


def test_exception_in_the_pipeline_is_counted_logged_once_and_the_next_frame_processed(monkeypatch, caplog):
    daemon, lines, buses, clock = make_daemon([steps(1000.0, 40, 0.0, 100.0)])

    class FlakyPipeline:
        """The daemon's pipeline, but for frames 5-7, which raise."""

        def __init__(self, real):
            self.real, self.calls = real, 0

        def __getattr__(self, name):
            return getattr(self.real, name)

        def on_frame(self, *args, **kw):
            self.calls += 1
            if self.calls in (5, 6, 7):
                raise RuntimeError("injected")
            return self.real.on_frame(*args, **kw)

    monkeypatch.setattr(daemon.engine, "pipeline", FlakyPipeline(daemon.engine.pipeline))
    daemon.run()
    assert daemon.engine.status.errors == 3
    assert sum("injected" in r.getMessage() for r in caplog.records) == 1
    assert sum("ERROR handling a frame" in line for line in lines) == 1
    assert len(buses[0].sent) == 2  # the start's reset; the stall was still caught


def test_enetdown_reports_bus_down_then_up_and_judges_again():
    down = can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)
    script = steps(1000.0, 5, 100.0, 100.0) + [down, None, None] + steps(1001.0, 30, 0.0, 100.0)
    daemon, lines, buses, clock = make_daemon([script])
    daemon.run()
    assert any("BUS test down" in line for line in lines)
    assert any("BUS test up" in line for line in lines)
    assert len(buses) == 1  # the socket stays bound: no re-open
    assert [str(DB.decode_message(m.arbitration_id, m.data)["Fault"]) for m in buses[0].sent] == ["cleared", "unidentifiable"]


def test_enodev_reopens_the_bus_with_backoff():
    gone = can.CanOperationError("Failed to receive: No such device", errno.ENODEV)
    daemon, lines, buses, clock = make_daemon([
        steps(1000.0, 3, 100.0, 100.0) + [gone],
        can.CanInitializationError("no such device"),
        steps(1002.0, 30, 0.0, 100.0),
    ])
    daemon.run()
    assert len(buses) == 2 and buses[0].closed
    assert any("lost" in line for line in lines) and any("cannot open" in line for line in lines)
    assert len(buses[1].sent) == 1  # the stall (the start's reset went out on the first bus)


def test_full_transmit_queue_drops_the_alarm_and_keeps_receiving():
    full = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
    daemon, lines, buses, clock = make_daemon([steps(1000.0, 60, 0.0, 100.0)], send_error=full)
    daemon.run()
    # the start's reset, tried at each flush, and the raises behind it: each refused attempt counted
    assert daemon.engine.alarms.counts.dropped_queue_full >= 2 and daemon.engine.alarms.counts.sent == 0
    assert daemon.engine.drives()[0].steps_judged == 60


def test_listen_only_sends_no_frame():
    daemon, lines, buses, clock = make_daemon([steps(1000.0, 60, 0.0, 100.0)], listen_only=True)
    daemon.run()
    # the start's reset, unidentifiable, residual
    assert buses[0].sent == [] and daemon.engine.alarms.counts.suppressed_listen_only == 3
    assert any("RAISE" in line for line in lines)


def test_error_frames_are_counted_by_class():
    bus_off = can.Message(timestamp=1000.0, arbitration_id=0x040, is_error_frame=True, data=bytes(8))
    daemon, lines, buses, clock = make_daemon([[bus_off, bus_off]])
    daemon.run()
    assert daemon.engine.status.error_frames == {"bus_off": 2}
    assert daemon.engine.pipeline.counts.error_frames == 2


def test_stop_request_from_another_thread_ends_the_loop_promptly():
    clock = Clock()
    pipeline = Pipeline(load_profiles([DRIVES / "x-axis.yaml"]), clock())

    class IdleBus(ScriptedBus):
        def recv(self, timeout=None):
            threading.Event().wait(timeout)
            return None

    bus = IdleBus([], clock, [None])
    daemon = Daemon(lambda ids: bus, pipeline, "idle", None, DaemonOptions(node_id=0x7E))
    thread = threading.Thread(target=daemon.run)
    thread.start()
    daemon.stop_requested.set()
    thread.join(timeout=1.0)
    assert not thread.is_alive() and bus.closed


def test_alarms_due_while_the_bus_is_reopened_count_as_dropped_not_listen_only():
    gone = can.CanOperationError("Failed to receive: No such device", errno.ENODEV)
    daemon, lines, buses, clock = make_daemon([steps(1000.0, 40, 0.0, 100.0) + [gone], []])
    daemon.run()  # the stall was raised; the bus vanished, was re-opened, and is closed at the end
    daemon.engine.alarms.flush(clock.t + daemon.options.alarm_repeat)  # the repeat falls due with no bus
    assert daemon.engine.alarms.counts.suppressed_listen_only == 0
    assert daemon.engine.alarms.counts.dropped_bus_down == 1


def test_bus_off_raises_the_bus_fault_and_frames_flowing_again_clear_it():
    bus_off = can.Message(timestamp=1000.0, arbitration_id=0x040, is_error_frame=True, data=bytes(8))
    daemon, lines, buses, clock = make_daemon([[bus_off, bus_off] + steps(1000.1, 2, 100.0, 100.0)])
    daemon.run()
    alarms = [DB.decode_message(m.arbitration_id, m.data) for m in buses[0].sent]
    # drives/dcdiag.dbc: Fault 5 "bus"; DriveId 0 is the bus itself; raised once, then cleared
    assert [(a["DriveId"], str(a["Fault"]), a["ErrorCode"]) for a in alarms] == [
        (0, "cleared", 0), (0, "bus", 0xFF05), (0, "cleared", 0)]  # the start's reset first
    assert any(line.startswith("RAISE bus test bus: bus-off") for line in lines)


def test_a_thread_preempted_while_it_reads_the_wall_clock_sees_no_step_of_it():
    # on a loaded CPU the loop may lose the processor between reading its clock and the wall clock:
    # the wall then reads 150 ms "ahead", which is no step of it.  The frames were sent ahead of
    # their stamps (a backlog played faster than real time): every step keeps its frames' time
    clock = Clock()
    reads = [0]

    def preempted_wall():
        reads[0] += 1
        if reads[0] == 120:
            clock.t += 0.15  # the thread was off the CPU for 150 ms, just before this read
        return clock.t

    class AheadBus(ScriptedBus):
        def recv(self, timeout=None):
            if self.script:
                self.clock.t += 1e-5  # 10 us a frame: far quicker than their stamps' 1 kHz
                return self.script.pop(0)
            return super().recv(timeout)

    ref = [None]
    bus = AheadBus(steps(1000.5, 200, 100.0, 100.0), clock, ref)
    pipeline = Pipeline(load_profiles([DRIVES / "x-axis.yaml"]), clock())
    pipeline.drives[0].samples = []
    daemon = Daemon(lambda ids: bus, pipeline, "test", None, DaemonOptions(node_id=0x7E), clock=clock,
                    wall=preempted_wall)
    ref[0] = daemon
    daemon.run()
    times = [s.time for s in pipeline.drives[0].samples]
    assert reads[0] > 120 and len(times) == 200
    assert max(abs(t - (1000.5 + k * 1e-3)) for k, t in enumerate(times)) < 1e-9


def test_a_frame_after_a_long_silence_on_a_slow_machine_is_taken_at_once_not_held_as_a_leap():
    # every wait of the silence overran its timeout twice over (a slow machine): the quiet counted,
    # at most POLL a wait, covers half of the 30 s, so the log clock lags our own by 15 s, beyond
    # its 1 s leap; the step after it, stamped on our clock, is judged at once, not held
    first = steps(1000.0, 50, 100.0, 100.0)
    daemon, lines, buses, clock = make_daemon([first + [None] * 750])

    class SlowWaits(ScriptedBus):
        def recv(self, timeout=None):
            if self.script and self.script[0] is None:
                self.script.pop(0)
                self.clock.t += 2 * timeout
                return None
            return super().recv(timeout)

    after = []
    opened = daemon.open_bus

    def open_slow(ids):
        real = opened(ids)
        slow = SlowWaits(real.script + after, real.clock, real.daemon_ref)
        buses[-1] = slow
        return slow

    daemon.open_bus = open_slow
    after.extend(steps(1000.05 + 30.0, 1, 100.0, 100.0))
    daemon.run()
    assert daemon.engine.pipeline.counts.received == 3 * 51
    assert daemon.log_clock.outliers == 0
