"""Where and as whom the daemon publishes: ``--mqtt URL``, its flags, ``mqtt.conf``, the credentials.

The broker's user name and password never come from the command line (a
process's arguments are everybody's to read in ``ps``): they come from a
file (``--mqtt-credentials FILE``, the ``credentials`` key of ``mqtt.conf``,
or systemd's ``LoadCredential=mqtt:...``, which the daemon finds as
``$CREDENTIALS_DIRECTORY/mqtt``) holding the user name on its first line and
the password on its second, or from ``$DCDIAG_MQTT_USERNAME`` and
``$DCDIAG_MQTT_PASSWORD``.  A URL with a user or password in it is refused.

``mqtt.conf`` sits beside the profiles (in the first folder ``--profiles``
names, by default ``/etc/dcdiag``); it is YAML with the keys of
:data:`CONFIG_KEYS`, each the long flag without ``--mqtt-``; a flag wins
over the file.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import yaml

from ..errors import ConfigurationError

CONFIG_NAME = "mqtt.conf"
CONFIG_KEYS = ("url", "group", "node", "rate", "ca", "credentials")
CREDENTIAL_NAME = "mqtt"  # LoadCredential=mqtt:FILE in the unit
DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}
DEFAULT_RATE = 1.0  # DDATA per drive and second, at most, for values (raises and clears go at once)
_TOPIC_FORBIDDEN = set("/+#")


class MqttConfigError(ConfigurationError, ValueError):
    """A bad --mqtt setting; the message names the flag or file and key, and what was expected."""


@dataclass(frozen=True)
class MqttSettings:
    host: str
    port: int
    tls: bool
    group: str
    node: str
    rate: float = DEFAULT_RATE
    ca_file: str | None = None  # TLS: the CA that signed the broker's certificate (default: the system's)
    username: str | None = None
    password: str | None = None

    def describe(self) -> str:
        """The broker as a URL, never with the credentials."""
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"


def add_broker_arguments(group) -> None:
    """The flags of the broker's certificate and the credentials, the daemon's and the monitor's alike."""
    group.add_argument("--mqtt-ca", metavar="FILE", help="mqtts: the CA certificate of the broker's (default: the system's)")
    group.add_argument("--mqtt-credentials", metavar="FILE",
                       help="the broker's user name (first line) and password (second line)")


def parse_url(url: str, where: str = "--mqtt") -> tuple[str, int, bool]:
    """(host, port, tls) of ``mqtt://HOST[:PORT]`` or ``mqtts://HOST[:PORT]``."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as err:
        raise MqttConfigError(f"{where}: {url!r} is no broker URL ({err}); expected mqtt://HOST[:PORT] "
                              "or mqtts://HOST[:PORT]") from None
    if parts.scheme not in DEFAULT_PORTS or not parts.hostname:
        raise MqttConfigError(f"{where}: {url!r} is no broker URL; expected mqtt://HOST[:PORT] or mqtts://HOST[:PORT]")
    if parts.username is not None or parts.password is not None:
        raise MqttConfigError(f"{where}: {url!r} carries credentials; give them in a file (--mqtt-credentials) "
                              "or in $DCDIAG_MQTT_USERNAME and $DCDIAG_MQTT_PASSWORD, never on the command line")
    if parts.path not in ("", "/") or parts.query:
        raise MqttConfigError(f"{where}: {url!r}: a broker URL has no path or query; expected mqtt://HOST[:PORT]")
    return parts.hostname, port or DEFAULT_PORTS[parts.scheme], parts.scheme == "mqtts"


def sparkplug_id(text: str, where: str) -> str:
    """A group or edge node id: not empty, none of ``/ + #`` (they would split or wildcard the topic)."""
    if not text or _TOPIC_FORBIDDEN & set(text):
        raise MqttConfigError(f"{where}: {text!r} cannot be a Sparkplug id; expected a non-empty name "
                              "without '/', '+' or '#'")
    return text


def read_credentials(path: Path) -> tuple[str, str]:
    """(user name, password) from a file: the user on the first line, the password on the second."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise MqttConfigError(f"MQTT credentials {path}: cannot read ({err})") from None
    if len(lines) < 2 or not lines[0]:
        raise MqttConfigError(f"MQTT credentials {path}: expected the user name on the first line "
                              "and the password on the second")
    return lines[0], lines[1]


def read_config(path: Path) -> dict:
    """The keys of ``mqtt.conf``; {} where there is none."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as err:
        raise MqttConfigError(f"{path}: cannot read ({err})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise MqttConfigError(f"{path}: not YAML ({err})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise MqttConfigError(f"{path}: expected a mapping of {', '.join(CONFIG_KEYS)}")
    unknown = sorted(str(k) for k in data if k not in CONFIG_KEYS)
    if unknown:
        raise MqttConfigError(f"{path}: unknown key {unknown[0]!r}; expected one of {', '.join(CONFIG_KEYS)}")
    for key, value in data.items():
        expected = (int, float) if key == "rate" else str
        if isinstance(value, bool) or not isinstance(value, expected):
            raise MqttConfigError(f"{path}: key {key!r}: expected {'a number' if key == 'rate' else 'a string'}, "
                                  f"got {value!r}")
    return data


def config_path(profile_paths: list[str]) -> Path:
    """``mqtt.conf`` in the first profile folder (or beside the first profile file)."""
    first = Path(profile_paths[0])
    return (first if first.is_dir() else first.parent) / CONFIG_NAME


def resolve(url: str | None, group: str | None, node: str | None, rate: float | None, ca: str | None,
            credentials: str | None, config: Path, environ: Mapping[str, str] = os.environ) -> MqttSettings | None:
    """The settings from the flags (None where not given) over ``config``; None if MQTT is off."""
    file = read_config(config)

    def pick(flag, key):
        return (flag, f"--mqtt-{key}") if flag is not None else (file.get(key), f"{config}: key {key!r}")

    url, url_where = (url, "--mqtt") if url is not None else (file.get("url"), f"{config}: key 'url'")
    if url is None:
        return None
    host, port, tls = parse_url(url, url_where)
    hostname = socket.gethostname()
    group, where = pick(group, "group")
    group = sparkplug_id(group if group is not None else hostname, where)
    node, where = pick(node, "node")
    node = sparkplug_id(node if node is not None else hostname, where)
    rate, where = pick(rate, "rate")
    rate = DEFAULT_RATE if rate is None else float(rate)
    if not rate > 0:
        raise MqttConfigError(f"{where}: expected a rate above 0 per second, got {rate:g}")
    ca, where = pick(ca, "ca")
    if ca is not None and not Path(ca).is_file():
        raise MqttConfigError(f"{where}: no CA certificate file {ca}")
    credentials, _ = pick(credentials, "credentials")
    username, password = find_credentials(credentials, environ)
    return MqttSettings(host, port, tls, group, node, rate, ca, username, password)


def find_credentials(path: str | None, environ: Mapping[str, str] = os.environ) -> tuple[str | None, str | None]:
    """(user, password) from ``path``, else systemd's credential, else the environment; else (None, None)."""
    loaded = Path(environ["CREDENTIALS_DIRECTORY"]) / CREDENTIAL_NAME if environ.get("CREDENTIALS_DIRECTORY") else None
    if path is not None:
        return read_credentials(Path(path))
    if loaded is not None and loaded.is_file():
        return read_credentials(loaded)
    if environ.get("DCDIAG_MQTT_USERNAME"):
        return environ["DCDIAG_MQTT_USERNAME"], environ.get("DCDIAG_MQTT_PASSWORD", "")
    return None, None


def subscriber_settings(url: str, ca: str | None, credentials: str | None,
                        environ: Mapping[str, str] = os.environ) -> MqttSettings:
    """The broker of ``monitor --mqtt URL``: a subscriber has no group or node id of its own."""
    host, port, tls = parse_url(url)
    if ca is not None and not Path(ca).is_file():
        raise MqttConfigError(f"--mqtt-ca: no CA certificate file {ca}")
    username, password = find_credentials(credentials, environ)
    return MqttSettings(host, port, tls, group="", node="", ca_file=ca, username=username, password=password)
