"""A real Mosquitto broker on a free loopback port, a recording subscriber, and an independent decoder.

The decoder is the Sparkplug schema compiled here with ``protoc`` into a
descriptor set, loaded into a descriptor pool of its own and read with
protobuf's ``json_format``: it shares nothing with the daemon's encoder but
the .proto text of the specification.
"""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest

PROTO = Path(__file__).resolve().parents[1] / "dcdiag_daemon" / "sparkplug" / "sparkplug_b.proto"
REQUIRED = os.environ.get("DCDIAG_REQUIRE_MOSQUITTO") == "1"  # .ci/run: a missing broker fails, not skips


def need(program: str) -> str:
    path = shutil.which(program) or (f"/usr/sbin/{program}" if os.path.exists(f"/usr/sbin/{program}") else None)
    if path is None:
        if REQUIRED:
            pytest.fail(f"{program} is not installed (.ci/run installs it: apt-get install mosquitto protobuf-compiler)")
        pytest.skip(f"{program} is not installed (apt-get install mosquitto protobuf-compiler)")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(condition, timeout: float = 20.0, interval: float = 0.05):
    """Poll ``condition()`` until it is truthy; its value, or an AssertionError after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"not reached within {timeout} s: {condition}")
        time.sleep(interval)


class Broker:
    """``mosquitto -c CONFIG`` on 127.0.0.1, started and stopped by the test."""

    def __init__(self, directory: Path, *, users: dict[str, str] | None = None, tls: tuple[Path, Path] | None = None):
        self.binary = need("mosquitto")
        self.directory = directory
        self.port = free_port()
        lines = [f"listener {self.port} 127.0.0.1",
                 f"user {pwd.getpwuid(os.getuid()).pw_name}",  # as root it would switch to 'mosquitto'
                 "persistence true", f"persistence_location {directory}/",
                 "log_dest stderr", "log_type error", "log_type warning", "max_queued_messages 100000",
                 "queue_qos0_messages true"]  # a persistent subscriber away gets the QoS 0 data too
        if users:
            passwords = directory / "passwords"
            passwords.write_text("")
            for user, password in users.items():
                subprocess.run([need("mosquitto_passwd"), "-b", str(passwords), user, password], check=True)
            lines += ["allow_anonymous false", f"password_file {passwords}"]
        else:
            lines.append("allow_anonymous true")
        if tls:
            cert, key = tls
            lines += [f"certfile {cert}", f"keyfile {key}"]
        self.config = directory / "mosquitto.conf"
        self.config.write_text("\n".join(lines) + "\n")
        self.process: subprocess.Popen | None = None
        self.url = f"{'mqtts' if tls else 'mqtt'}://127.0.0.1:{self.port}"

    def start(self) -> "Broker":
        self.process = subprocess.Popen([self.binary, "-c", str(self.config)], stderr=subprocess.PIPE)
        wait_until(self._listening, 10)
        return self

    def _listening(self) -> bool:
        if self.process.poll() is not None:
            raise AssertionError(f"mosquitto exited: {self.process.stderr.read().decode()}")
        try:
            socket.create_connection(("127.0.0.1", self.port), 0.2).close()
            return True
        except OSError:
            return False

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(10)
        self.process = None


def throwaway_certificate(directory: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 (it is its own CA), made with openssl."""
    cert, key = directory / "broker.crt", directory / "broker.key"
    subprocess.run([need("openssl"), "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    key.chmod(0o644)
    return cert, key


class SparkplugDecoder:
    """The specification's schema, compiled apart from the daemon's module."""

    def __init__(self, directory: Path):
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        out = directory / "sparkplug.desc"
        subprocess.run([need("protoc"), f"--proto_path={PROTO.parent}", f"--descriptor_set_out={out}",
                        PROTO.name], check=True)
        files = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes())
        pool = descriptor_pool.DescriptorPool()
        for f in files.file:
            pool.Add(f)
        self.payload_class = message_factory.GetMessageClass(pool.FindMessageTypeByName(
            "org.eclipse.tahu.protobuf.Payload"))

    def decode(self, data: bytes) -> dict:
        """The payload as protobuf's JSON mapping (uint64 as strings, as that mapping has them)."""
        from google.protobuf import json_format

        message = self.payload_class.FromString(data)
        return json_format.MessageToDict(message, preserving_proto_field_name=True)


def metrics(decoded: dict) -> dict[str, dict]:
    return {m.get("name"): m for m in decoded.get("metrics", [])}


class Recorder:
    """A plain paho subscriber that keeps every (topic, decoded payload) it hears, in order."""

    def __init__(self, broker: Broker, decoder: SparkplugDecoder, topic: str = "spBv1.0/#", *,
                 client_id: str = "recorder", persistent: bool = False, tls_ca: Path | None = None,
                 auth: tuple[str, str] | None = None):
        self.decoder = decoder
        self.messages: list[tuple[str, dict]] = []
        self.lock = threading.Lock()
        self.topic = topic
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id,
                                  protocol=mqtt.MQTTv311, clean_session=not persistent)
        if tls_ca:
            self.client.tls_set(ca_certs=str(tls_ca))
        if auth:
            self.client.username_pw_set(*auth)
        self.client.on_connect = lambda c, u, f, rc, p: c.subscribe(self.topic, qos=1)
        self.client.on_message = self._on_message
        self.client.reconnect_delay_set(0.1, 0.5)
        self.client.connect("127.0.0.1", broker.port)
        self.client.loop_start()
        wait_until(self.client.is_connected, 10)
        time.sleep(0.2)  # the SUBACK

    def _on_message(self, client, userdata, message):
        decoded = self.decoder.decode(message.payload)
        with self.lock:
            self.messages.append((message.topic, decoded))

    def of(self, kind: str, device: str | None = None) -> list[dict]:
        with self.lock:
            return [d for t, d in self.messages if t.split("/")[2] == kind
                    and (device is None or t.split("/")[-1] == device)]

    def topics(self) -> list[str]:
        with self.lock:
            return [t for t, _ in self.messages]

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()
