"""The MQTT drop-in (systemd/mqtt.conf): IP for the broker only, checked with the unit by systemd's tools."""

from __future__ import annotations

from pathlib import Path

from dcdiag_daemon.sparkplug.settings import CONFIG_NAME, CREDENTIAL_NAME

from .test_systemd_unit import REPO, exposure, parse_unit, values, verify
from .test_systemd_unit import analyze, local_unit  # noqa: F401 - fixtures of that module, used here

DROP_IN = REPO / "systemd" / "mqtt.conf"
WITH_MQTT_MAX_EXPOSURE = 1.5  # the unit alone <= 1.0; IP sockets and an allow list cost 0.3 and 0.1 more


def entries():
    return parse_unit(DROP_IN.read_text("utf-8"))


def test_the_drop_in_adds_ip_for_one_broker_address_and_nothing_else():
    keys = {k for _, k, _ in entries()}
    assert keys == {"RestrictAddressFamilies", "IPAddressAllow", "LoadCredential"}
    assert values(entries(), "Service", "RestrictAddressFamilies") == ["AF_INET AF_INET6"]
    [allowed] = values(entries(), "Service", "IPAddressAllow")
    assert len(allowed.split()) == 1 and "/" not in allowed and allowed != "any"
    unit = parse_unit((REPO / "systemd" / "dcdiag-daemon.service").read_text("utf-8"))
    assert values(unit, "Service", "IPAddressDeny") == ["any"]  # kept: the allow list is the exception


def test_the_credential_is_the_one_the_daemon_reads():
    [credential] = values(entries(), "Service", "LoadCredential")
    name, _, path = credential.partition(":")
    assert name == CREDENTIAL_NAME
    assert Path(path).parent == Path("/etc/dcdiag")  # beside the profiles and mqtt.conf
    assert CONFIG_NAME == "mqtt.conf"


def with_drop_in(unit: Path) -> Path:
    directory = unit.parent / (unit.name + ".d")
    directory.mkdir()
    (directory / "mqtt.conf").write_text(DROP_IN.read_text("utf-8"), "utf-8")
    return unit


def test_unit_with_the_drop_in_passes_verify(analyze, local_unit):  # noqa: F811
    result = verify(analyze, with_drop_in(local_unit))
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert "mqtt.conf" not in output and local_unit.name not in output, output


def test_exposure_with_the_drop_in_rises_a_little_and_stays_low(analyze, local_unit):  # noqa: F811
    alone = exposure(analyze, local_unit)
    relaxed = exposure(analyze, with_drop_in(local_unit))
    print(f"systemd-analyze security exposure: {alone} alone, {relaxed} with the MQTT drop-in")
    assert alone < relaxed <= WITH_MQTT_MAX_EXPOSURE  # the drop-in is read, and costs little
