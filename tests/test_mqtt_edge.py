"""The edge node in process against a real Mosquitto, fed snapshots built by hand; and its settings.

What a running demo does not show: a drive falling silent and coming back
(DDEATH, then DBIRTH), a store that overflows while the broker is away, and
where the settings come from (flags, mqtt.conf, credentials).
"""

from __future__ import annotations

import dataclasses
import time

import pytest

from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.core.diagnosis import FaultEvent
from dcdiag_daemon.sparkplug.edge import EdgeNode
from dcdiag_daemon.sparkplug.settings import MqttConfigError, MqttSettings, config_path, resolve

from .mqtt_tools import Broker, Recorder, SparkplugDecoder, metrics, wait_until
from .test_liveview import EIGHT, snapshot

@pytest.fixture
def decoder(tmp_path):
    return SparkplugDecoder(tmp_path)


def edge_for(broker: Broker, **kw) -> EdgeNode:
    return EdgeNode(MqttSettings("127.0.0.1", broker.port, False, "plant", "bench", 50.0), "0.1.0",
                    backoff=(0.2,), **kw)


def feed(edge: EdgeNode, snap, seconds: float = 0.6) -> None:
    """The snapshot, four times a second, as the daemon's loop hands it over."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        edge.offer_snapshot(dataclasses.replace(snap, time=time.time()))
        time.sleep(0.25)


def test_a_silent_drive_gets_ddeath_and_dbirth_when_it_speaks_again(tmp_path, decoder):
    broker = Broker(tmp_path).start()
    recorder = Recorder(broker, decoder)
    edge = edge_for(broker)
    two = EIGHT[:2]
    try:
        edge.start()
        feed(edge, snapshot(two))
        wait_until(lambda: len(recorder.of("DBIRTH")) == 2)
        silent = (two[0], dataclasses.replace(two[1], state="no data", active=("no_data",)))
        feed(edge, snapshot(silent))
        wait_until(lambda: recorder.of("DDEATH"))
        feed(edge, snapshot(two))
        wait_until(lambda: len(recorder.of("DBIRTH", two[1].name)) == 2)
    finally:
        edge.stop()
        recorder.close()
        broker.stop()
    sequence = [t.split("/")[2] for t in recorder.topics() if t.endswith("/" + two[1].name)]
    death = sequence.index("DDEATH")
    assert sequence[0] == "DBIRTH" and sequence[death + 1] == "DBIRTH"  # nothing of it between death and birth
    [ddeath] = recorder.of("DDEATH")
    assert "seq" in ddeath and not ddeath.get("metrics")


def test_events_while_the_broker_is_away_are_kept_up_to_the_store_and_sent_in_order_as_historical(tmp_path, decoder):
    broker = Broker(tmp_path).start()
    recorder = Recorder(broker, decoder, persistent=True)
    edge = edge_for(broker, store_size=2)
    one = EIGHT[:1]
    name = one[0].name
    try:
        edge.start()
        feed(edge, snapshot(one))
        wait_until(lambda: recorder.of("DBIRTH"))
        broker.stop()
        wait_until(lambda: not edge._connected)  # it has noticed
        kinds = [FaultKind.UNIDENTIFIABLE, FaultKind.LIMIT_EXCEEDED, FaultKind.MEASURING_SYSTEM]
        for i, kind in enumerate(kinds):
            edge.offer_event(name, FaultEvent(0.0, kind, Transition.RAISE, 0.5 + i), 1_700_000_000.0 + i)
        feed(edge, snapshot(one), 0.5)
        broker.start()
        feed(edge, snapshot(one), 1.0)
        wait_until(lambda: edge.counts.events_historical == 2)
        wait_until(lambda: len([d for d in recorder.of("DDATA", name)
                                if any(m.get("is_historical") for m in metrics(d).values())]) == 2)
    finally:
        edge.stop()
        recorder.close()
        broker.stop()
    assert edge.counts.events_stored == 3 and edge.counts.events_lost == 1  # the oldest went
    historical = [d for d in recorder.of("DDATA", name) if any(m.get("is_historical") for m in metrics(d).values())]
    got = [(n, int(m["timestamp"]), m["boolean_value"]) for d in historical for n, m in metrics(d).items()
           if n.count("/") == 1]
    assert got == [("faults/limit_exceeded", 1_700_000_001_000, True),
                   ("faults/measuring_system", 1_700_000_002_000, True)]
    # after the births of the new connection: its NBIRTH and DBIRTH come first
    topics = recorder.topics()
    second_birth = [i for i, t in enumerate(topics) if "/NBIRTH/" in t][1]
    first_historical = next(i for i, (t, d) in enumerate(recorder.messages)
                            if any(m.get("is_historical") for m in metrics(d).values()))
    assert second_birth < first_historical


# -- settings ---------------------------------------------------------------------

def test_mqtt_conf_beside_the_profiles_and_flags_over_it(tmp_path):
    (tmp_path / "mqtt.conf").write_text("url: mqtts://broker.plant\ngroup: plant\nnode: cell-4\nrate: 2\n")
    (tmp_path / "creds").write_text("gateway\nsecret\n")
    settings = resolve(None, None, "cell-5", None, None, str(tmp_path / "creds"), config_path([str(tmp_path)]),
                       environ={})
    assert (settings.host, settings.port, settings.tls) == ("broker.plant", 8883, True)
    assert (settings.group, settings.node, settings.rate) == ("plant", "cell-5", 2.0)
    assert (settings.username, settings.password) == ("gateway", "secret")
    assert resolve(None, None, None, None, None, None, tmp_path / "none.conf", environ={}) is None  # off


def test_credentials_from_systemd_then_the_environment(tmp_path):
    (tmp_path / "mqtt").write_text("unit-user\nunit-pass\n")
    env = {"CREDENTIALS_DIRECTORY": str(tmp_path), "DCDIAG_MQTT_USERNAME": "env", "DCDIAG_MQTT_PASSWORD": "x"}
    s = resolve("mqtt://127.0.0.1:1884", "g", "n", None, None, None, tmp_path / "none.conf", environ=env)
    assert (s.port, s.username, s.password) == (1884, "unit-user", "unit-pass")
    s = resolve("mqtt://127.0.0.1", "g", "n", None, None, None, tmp_path / "none.conf",
                environ={"DCDIAG_MQTT_USERNAME": "env", "DCDIAG_MQTT_PASSWORD": "x"})
    assert (s.port, s.username, s.password) == (1883, "env", "x")


@pytest.mark.parametrize("text, where", [
    ("url: mqtt://b\nbroker: x\n", "unknown key 'broker'"),
    ("url: mqtt://b\nrate: fast\n", "key 'rate': expected a number"),
    ("url: ftp://b\n", "key 'url'"),
    ("url: mqtt://b\ngroup: a/b\n", "key 'group'"),
    ("- url\n", "expected a mapping"),
])
def test_a_bad_mqtt_conf_names_the_file_and_the_key(tmp_path, text, where):
    path = tmp_path / "mqtt.conf"
    path.write_text(text)
    with pytest.raises(MqttConfigError) as caught:
        resolve(None, None, None, None, None, None, path, environ={})
    assert str(path) in str(caught.value) and where in str(caught.value)


def test_a_rate_of_zero_and_a_credentials_file_of_one_line_are_refused(tmp_path):
    with pytest.raises(MqttConfigError, match="--mqtt-rate: expected a rate above 0"):
        resolve("mqtt://b", "g", "n", 0.0, None, None, tmp_path / "none.conf", environ={})
    (tmp_path / "creds").write_text("only-a-user\n")
    with pytest.raises(MqttConfigError, match="password on the second"):
        resolve("mqtt://b", "g", "n", None, None, str(tmp_path / "creds"), tmp_path / "none.conf", environ={})


def test_group_and_node_default_to_the_host_name(tmp_path):
    import socket

    s = resolve("mqtt://b", None, None, None, None, None, tmp_path / "none.conf", environ={})
    assert s.group == s.node == socket.gethostname()
    assert s.rate == 1.0 and (s.username, s.password) == (None, None)
