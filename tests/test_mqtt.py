"""The daemon as a Sparkplug B edge node, against a real Mosquitto started here (issue 19).

Payloads are read with the independent decoder of mqtt_tools (the schema
compiled by protoc apart from the daemon), field by field; expected values
come from the Sparkplug B specification (topic namespace, seq 0..255 with
NBIRTH at 0, bdSeq of NBIRTH equal to the will's NDEATH, DataType numbers of
its schema) and from the demo machine (its second axis jams).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from .mqtt_tools import Broker, Recorder, SparkplugDecoder, metrics, throwaway_certificate, wait_until

GROUP, NODE = "plant", "gw1"
DEMO_AXES = ("x-axis", "y-axis", "z-axis")  # drives/*.yaml, in the demo's order; the second jams
JAMMED = "y-axis"
# The specification's DataType enum (sparkplug_b.proto), written out here, not taken from the module.
BOOLEAN, STRING, DOUBLE, UINT64, DATETIME = 11, 12, 10, 8, 13


@pytest.fixture
def decoder(tmp_path):
    return SparkplugDecoder(tmp_path)


@pytest.fixture
def broker(tmp_path):
    b = Broker(tmp_path).start()
    yield b
    b.stop()


def start_daemon(url: str, *extra: str, env: dict | None = None, duration: float = 60.0) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "dcdiag_daemon", "--demo", "--no-tui", "--duration", str(duration),
         "--mqtt", url, "--mqtt-group", GROUP, "--mqtt-node", NODE, *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, **(env or {})}, text=True)


def stop(process: subprocess.Popen) -> tuple[str, str]:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    out, err = process.communicate(timeout=30)
    return out, err


def seq(decoded: dict) -> int:
    return int(decoded["seq"])


def value(metric: dict):
    for key in ("boolean_value", "string_value", "double_value", "long_value"):
        if key in metric:
            return int(metric[key]) if key == "long_value" else metric[key]
    return None


def fault_changes(recorder: Recorder, device: str, kind: str) -> list[tuple[bool, bool]]:
    """(raised, historical) of each DDATA of ``device`` that carries ``faults/KIND``."""
    out = []
    for d in recorder.of("DDATA", device):
        m = metrics(d).get(f"faults/{kind}")
        if m is not None:
            out.append((m["boolean_value"], m.get("is_historical", False)))
    return out


def test_births_sequence_numbers_jam_as_ddata_and_ndeath_on_stop(broker, decoder):
    recorder = Recorder(broker, decoder)
    daemon = start_daemon(broker.url)
    try:
        wait_until(lambda: fault_changes(recorder, JAMMED, "unidentifiable")[1:], 90)  # raised, then cleared
    finally:
        out, err = stop(daemon)
    wait_until(lambda: recorder.of("NDEATH"), 10)
    recorder.close()
    topics = recorder.topics()
    node = f"spBv1.0/{GROUP}"
    assert topics[0] == f"{node}/NBIRTH/{NODE}"
    assert topics[1:4] == [f"{node}/DBIRTH/{NODE}/{axis}" for axis in DEMO_AXES]
    assert topics[-1] == f"{node}/NDEATH/{NODE}"

    nbirth = recorder.of("NBIRTH")[0]
    assert seq(nbirth) == 0
    birth = metrics(nbirth)
    assert birth["bdSeq"]["datatype"] == UINT64 and value(birth["bdSeq"]) == 0
    assert birth["Node Control/Rebirth"]["datatype"] == BOOLEAN and birth["Node Control/Rebirth"]["boolean_value"] is False
    assert birth["bus"]["string_value"] == "dcdiag-demo (virtual)"
    assert birth["bus_state"]["datatype"] == STRING
    assert birth["frames/received"]["datatype"] == UINT64
    assert birth["alarms/sent"]["datatype"] == UINT64
    assert birth["publisher/dropped_values"]["datatype"] == UINT64
    assert birth["version"]["string_value"].startswith("0.")
    # every message but NDEATH carries seq, one more each time, mod 256
    sequenced = [d for t, d in recorder.messages if "/NDEATH/" not in t]
    assert [seq(d) for d in sequenced] == [i % 256 for i in range(len(sequenced))]
    assert "seq" not in recorder.of("NDEATH")[0]
    assert value(metrics(recorder.of("NDEATH")[0])["bdSeq"]) == 0  # the NBIRTH's

    dbirth = metrics(recorder.of("DBIRTH", JAMMED)[0])
    for name, datatype in [("state", STRING), ("value", DOUBLE), ("margin", DOUBLE), ("gamma", DOUBLE),
                           ("window_min", DOUBLE), ("steps_judged", UINT64), ("node_id", UINT64),
                           ("active", STRING), ("last_fault_time", DATETIME),
                           ("faults/unidentifiable", BOOLEAN), ("faults/unidentifiable/metric", DOUBLE),
                           ("faults/no_data", BOOLEAN), ("detectors/unidentifiable", DOUBLE)]:
        assert dbirth[name]["datatype"] == datatype, name
    assert all("datatype" in m for m in dbirth.values())
    assert value(dbirth["node_id"]) == 2  # drives/y-axis.yaml
    assert dbirth["faults/unidentifiable"]["boolean_value"] is False

    changes = fault_changes(recorder, JAMMED, "unidentifiable")
    assert changes[:2] == [(True, False), (False, False)]
    raise_ddata = next(d for d in recorder.of("DDATA", JAMMED) if "faults/unidentifiable" in metrics(d))
    raised = metrics(raise_ddata)
    assert float(raised["faults/unidentifiable/metric"]["double_value"]) <= float(value(dbirth["gamma"]))
    assert int(raised["faults/unidentifiable"]["timestamp"]) <= int(raise_ddata["timestamp"])
    assert f"RAISE {JAMMED}" in out or f"RAISE {JAMMED}" in err


def test_ddata_of_values_at_most_the_rate(broker, decoder):
    recorder = Recorder(broker, decoder)
    daemon = start_daemon(broker.url, "--mqtt-rate", "2")
    try:
        wait_until(lambda: len(recorder.of("DDATA", "x-axis")) >= 12, 60)
    finally:
        stop(daemon)
    recorder.close()
    # values at most 2 a second: DDATA without a fault metric, stamped by the daemon's clock
    stamps = [int(d["timestamp"]) for d in recorder.of("DDATA", "x-axis")
              if not any(n.startswith("faults/") for n in metrics(d))]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert min(gaps) >= 500 - 30  # ms; the daemon's loop samples snapshots every 0.25 s


def test_the_will_is_ndeath_with_the_births_bdseq_on_kill_9(broker, decoder):
    recorder = Recorder(broker, decoder)
    daemon = start_daemon(broker.url)
    try:
        wait_until(lambda: recorder.of("DBIRTH"), 60)
        daemon.kill()
        daemon.wait(10)
    finally:
        stop(daemon)
    # mosquitto sends the will when it notices the closed socket: at once after kill -9
    ndeath = wait_until(lambda: recorder.of("NDEATH"), 30)[0]
    recorder.close()
    assert value(metrics(ndeath)["bdSeq"]) == value(metrics(recorder.of("NBIRTH")[0])["bdSeq"]) == 0
    assert "seq" not in ndeath


def test_rebirth_request_repeats_the_births_and_other_commands_change_nothing(broker, decoder):
    import paho.mqtt.client as mqtt
    from google.protobuf import json_format

    recorder = Recorder(broker, decoder)
    daemon = start_daemon(broker.url)
    try:
        wait_until(lambda: len(recorder.of("DBIRTH")) == 3, 60)
        command = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="host")
        command.connect("127.0.0.1", broker.port)
        command.loop_start()

        def ncmd(name, datatype, **value):
            message = json_format.ParseDict({"timestamp": 1, "metrics": [{"name": name, "datatype": datatype,
                                                                           **value}]},
                                            decoder.payload_class())
            command.publish(f"spBv1.0/{GROUP}/NCMD/{NODE}", message.SerializeToString(), qos=1).wait_for_publish()

        ncmd("Node Control/Reboot", BOOLEAN, boolean_value=True)
        ncmd("Node Control/Rebirth", BOOLEAN, boolean_value=False)
        time.sleep(1.0)
        assert len(recorder.of("NBIRTH")) == 1 and daemon.poll() is None
        ncmd("Node Control/Rebirth", BOOLEAN, boolean_value=True)
        wait_until(lambda: len(recorder.of("NBIRTH")) == 2 and len(recorder.of("DBIRTH")) == 6, 20)
        command.loop_stop()
        command.disconnect()
    finally:
        stop(daemon)
    recorder.close()
    second = recorder.of("NBIRTH")[1]
    assert seq(second) == 0  # a rebirth starts the sequence again
    assert value(metrics(second)["bdSeq"]) == 0  # same connection, same bdSeq
    assert value(metrics(second)["publisher/commands_ignored"]) == 2  # the reboot, the rebirth that was false


def test_tls_with_a_throwaway_certificate(tmp_path, decoder):
    cert, key = throwaway_certificate(tmp_path)
    broker = Broker(tmp_path, tls=(cert, key)).start()
    try:
        recorder = Recorder(broker, decoder, tls_ca=cert)
        daemon = start_daemon(broker.url, "--mqtt-ca", str(cert))
        try:
            nbirth = wait_until(lambda: recorder.of("NBIRTH"), 60)[0]
        finally:
            stop(daemon)
        recorder.close()
        assert broker.url.startswith("mqtts://")
        assert seq(nbirth) == 0
    finally:
        broker.stop()


def test_a_wrong_password_is_one_clear_journal_line_and_judging_goes_on(tmp_path, decoder):
    broker = Broker(tmp_path, users={"gateway": "right"}).start()
    credentials = tmp_path / "credentials"
    credentials.write_text("gateway\nwrong\n")
    try:
        daemon = start_daemon(broker.url, "--mqtt-credentials", str(credentials), duration=12)
        out, err = daemon.communicate(timeout=90)
    finally:
        broker.stop()
    refused = [line for line in err.splitlines() if "refused the connection" in line]
    assert len(refused) == 1, err
    assert refused[0].startswith("<4>") and f"mqtt://127.0.0.1:{broker.port}" in refused[0]
    assert "wrong" not in err  # the password is never said
    assert "demo: y-axis jammed" in out and "caught" in out  # judged on
    assert daemon.returncode == 0


def test_credentials_from_the_environment(tmp_path, decoder):
    broker = Broker(tmp_path, users={"gateway": "right"}).start()
    try:
        recorder = Recorder(broker, decoder, auth=("gateway", "right"))
        daemon = start_daemon(broker.url, env={"DCDIAG_MQTT_USERNAME": "gateway", "DCDIAG_MQTT_PASSWORD": "right"})
        try:
            wait_until(lambda: recorder.of("NBIRTH"), 60)
        finally:
            stop(daemon)
        recorder.close()
    finally:
        broker.stop()


def test_credentials_in_the_url_are_refused_as_a_configuration_error():
    result = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "--demo", "--no-tui", "--duration", "1",
                             "--mqtt", "mqtt://user:secret@127.0.0.1"], capture_output=True, text=True)
    assert result.returncode == 78
    assert "carries credentials" in result.stderr and "Traceback" not in result.stderr


class JournalReader:
    """The daemon's stderr lines as they come, kept in order (a thread reads them)."""

    def __init__(self, process: subprocess.Popen):
        import threading

        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(process.stderr,), daemon=True)
        self.thread.start()

    def _read(self, stream):
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def faults(self) -> list[tuple[str, str, bool]]:
        """(drive, kind, raised) of each RAISE and CLEAR line of a drive."""
        out = []
        for line in list(self.lines):
            words = re.sub(r"^<\d>", "", line).split()
            if words and words[0] in ("RAISE", "CLEAR") and len(words) > 4 and words[2] == "(node":
                out.append((words[1], words[4].rstrip(":"), words[0] == "RAISE"))
        return out


def published_faults(recorder: Recorder) -> list[tuple[str, str, bool, bool]]:
    """(drive, kind, raised, historical) of every fault metric of every DDATA, in the order heard."""
    out = []
    with recorder.lock:
        messages = list(recorder.messages)
    for topic, decoded in messages:
        if topic.split("/")[2] != "DDATA":
            continue
        for name, m in metrics(decoded).items():
            if name.startswith("faults/") and name.count("/") == 1:
                out.append((topic.split("/")[-1], name.split("/")[1], m["boolean_value"],
                            m.get("is_historical", False)))
    return out


def test_broker_restart_mid_run_loses_and_duplicates_no_fault_event(tmp_path, decoder):
    broker = Broker(tmp_path).start()
    recorder = Recorder(broker, decoder, persistent=True)  # its session, and what is queued for it, survive
    daemon = start_daemon(broker.url, duration=200)
    journal = JournalReader(daemon)
    try:
        # a jam's faults raised, all said so far heard live, and nothing more said for half a second (a jam
        # raises three within 0.1 s: one said as the broker stops is heard later, historical, as it should)
        def raised_and_heard() -> bool:
            said = len(journal.faults())
            if not 2 <= said == len(published_faults(recorder)):
                return False
            time.sleep(0.5)
            return len(journal.faults()) == said == len(published_faults(recorder))

        wait_until(raised_and_heard, 90)
        broker.stop()
        during = len(journal.faults())
        wait_until(lambda: len(journal.faults()) >= during + 2, 90)  # the next jam while the broker is away
        broker.start()
        wait_until(lambda: any(h for *_, h in published_faults(recorder)), 90)
        wait_until(lambda: len(published_faults(recorder)) >= len(journal.faults()), 60)
    finally:
        stop(daemon)
        recorder.close()
        broker.stop()
    said = journal.faults()
    heard = published_faults(recorder)
    for drive in {d for d, *_ in said} | {d for d, *_ in heard}:
        assert [(k, r) for d, k, r, _ in heard if d == drive] == [(k, r) for d, k, r in said if d == drive], drive
    # what was said while the broker was away is heard historical: one run of the said events, from about
    # the stop on (the journal is read a little behind the daemon, so ``during`` may count one short)
    historical = [(d, k, r) for d, k, r, h in heard if h]
    first = next(i for i, (*_, h) in enumerate(heard) if h) if historical else len(heard)
    assert historical and historical == said[first:first + len(historical)], (during, first)
    assert not any(h for *_, h in heard[first + len(historical):])
    assert any("connected again" in line for line in journal.lines)


def never_reading_peer():
    """A TCP server that accepts, answers CONNECT with a CONNACK unread, and never reads a byte."""
    import socket
    import threading

    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # the accepted socket inherits it: fills soon
    server.bind(("127.0.0.1", 0))
    server.listen()
    accepted = []

    def serve():
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            accepted.append(conn)
            conn.sendall(b"\x20\x02\x00\x00")  # CONNACK, session not present, accepted (MQTT 3.1.1, 3.2)

    threading.Thread(target=serve, daemon=True).start()
    return server, accepted


def test_a_broker_that_never_reads_leaves_the_receive_path_alone_and_drops_are_counted(tmp_path):
    from dcdiag_daemon.status_socket import follow

    server, accepted = never_reading_peer()
    sock = tmp_path / "status.sock"
    daemon = start_daemon(f"mqtt://127.0.0.1:{server.getsockname()[1]}", "--mqtt-rate", "100",
                          "--status-socket", str(sock), duration=40)
    try:
        wait_until(sock.exists, 60)
        with follow(sock) as snapshots:
            first = next(snapshots)
            for snapshot in snapshots:
                if snapshot.publisher.get("dropped_values", 0) > 0:
                    break
        out, err = daemon.communicate(timeout=90)
    finally:
        stop(daemon)
        server.close()
    assert accepted  # it did connect
    assert snapshot.publisher["dropped_values"] > 0 and snapshot.publisher["published"] > 0
    judged = sum(d.steps_judged for d in snapshot.drives)
    assert judged > sum(d.steps_judged for d in first.drives)
    assert "demo: y-axis jammed" in out and "caught" in out  # judged and alarmed on time all along
    assert "Traceback" not in err


def test_the_fleet_monitor_follows_every_gateway_of_its_group_read_only(broker, decoder):
    recorder = Recorder(broker, decoder)
    gateways = [subprocess.Popen(
        [sys.executable, "-m", "dcdiag_daemon", "--demo", "--no-tui", "--duration", "60", "--mqtt", broker.url,
         "--mqtt-group", group, "--mqtt-node", node],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for group, node in
        [(GROUP, "gw1"), (GROUP, "gw2"), ("other", "gw3")]]
    monitor = subprocess.Popen([sys.executable, "-m", "dcdiag_daemon", "monitor", "--mqtt", broker.url,
                                "--group", GROUP], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        wait_until(lambda: len(recorder.of("DBIRTH")) == 9, 90)
        for line in monitor.stdout:
            lines.append(line)
            if "6 drives" in line and "steps judged" in line and not line.startswith("0 gateways"):
                if int(line.split("; ")[2].split()[0]) > 0:
                    break
    finally:
        monitor.send_signal(signal.SIGINT)
        monitor.communicate(timeout=20)
        for g in gateways:
            g.send_signal(signal.SIGTERM)
            g.wait(30)
    recorder.close()
    assert lines[-1].startswith("2 gateways (2 online); 6 drives; ")
    assert monitor.returncode == 0
    # read-only: nothing on the broker came from the monitor (it has no topic of its own to publish on)
    assert not [t for t in recorder.topics() if "/NCMD/" in t or "/DCMD/" in t or "/STATE" in t]
