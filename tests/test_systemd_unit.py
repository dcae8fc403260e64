"""The systemd unit and the networkd file, checked by systemd's own tools.

`systemd-analyze verify` and `systemd-analyze security --offline=true` run
without systemd as PID 1 (systemd.md). They come with Debian's `systemd`
package; without it these tests skip, unless DCDIAG_REQUIRE_SYSTEMD_ANALYZE=1
makes the absence a failure (CI).
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from unittest import mock

import pytest

from dcdiag_daemon import history

REPO = Path(__file__).resolve().parents[1]
UNIT = REPO / "systemd" / "dcdiag-daemon.service"
NETWORK = REPO / "systemd" / "80-can0.network"
PRODUCTION_EXEC = "/opt/dcdiag/venv/bin/dcdiag-daemon"
ARGS = "--bus can0 --profiles /etc/dcdiag --no-tui"
MAX_EXPOSURE = 1.0
EXPOSURE_RE = re.compile(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)")


def parse_unit(text: str) -> list[tuple[str, str, str]]:
    """(section, key, value) triples in order; repeated keys stay repeated."""
    out, section = [], ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            continue
        key, sep, value = line.partition("=")
        assert sep, f"not a KEY=VALUE line: {raw!r}"
        out.append((section, key.strip(), value.strip()))
    return out


def values(entries, section: str, key: str) -> list[str]:
    return [v for s, k, v in entries if s == section and k == key]


@pytest.fixture(scope="module")
def unit_entries():
    return parse_unit(UNIT.read_text("utf-8"))


# -- static content -------------------------------------------------------------


def test_service_is_notify_with_main_only_access(unit_entries):
    assert values(unit_entries, "Service", "Type") == ["notify"]
    assert values(unit_entries, "Service", "NotifyAccess") == ["main"]


def test_exec_start_is_the_production_command_line(unit_entries):
    assert values(unit_entries, "Service", "ExecStart") == [f"{PRODUCTION_EXEC} {ARGS}"]
    assert values(unit_entries, "Service", "ExecReload") == ["/bin/kill -HUP $MAINPID"]


def test_restart_policy_spares_config_errors(unit_entries):
    assert values(unit_entries, "Service", "Restart") == ["on-failure"]
    assert values(unit_entries, "Service", "RestartSec")
    # EX_CONFIG from sysexits.h, independent of dcdiag's own constant.
    assert values(unit_entries, "Service", "RestartPreventExitStatus") == [f"{os.EX_USAGE} {os.EX_CONFIG}"]
    assert values(unit_entries, "Unit", "StartLimitIntervalSec")
    assert values(unit_entries, "Unit", "StartLimitBurst")


def test_watchdog_is_set(unit_entries):
    (value,) = values(unit_entries, "Service", "WatchdogSec")
    assert re.fullmatch(r"\d+s", value), value


def test_state_directory_matches_the_history_default(unit_entries):
    (name,) = values(unit_entries, "Service", "StateDirectory")
    assert Path("/var/lib") / name == Path(history.DEFAULT_STATE_DIRECTORY)
    assert values(unit_entries, "Service", "RuntimeDirectory") == ["dcdiag-daemon"]
    # /etc/dcdiag is where ExecStart's --profiles points.
    assert values(unit_entries, "Service", "ConfigurationDirectory") == ["dcdiag"]


def test_address_families_are_can_and_unix_only(unit_entries):
    (families,) = values(unit_entries, "Service", "RestrictAddressFamilies")
    assert families.split() == ["AF_CAN", "AF_UNIX"]
    # can0 must stay visible: no private network namespace.
    assert values(unit_entries, "Service", "PrivateNetwork") in ([], ["no"])


def test_python_can_socketcan_opens_only_can_sockets():
    """Backs RestrictAddressFamilies=AF_CAN AF_UNIX (no AF_NETLINK).

    Opens, sends on and shuts down a socketcan bus "can0" with the socket
    constructor replaced by a recorder: the kernel needs no CAN support for it.
    """
    can = pytest.importorskip("can")
    real_socket = socket.socket
    backing_a, backing_b = socket.socketpair()  # a real fd for python-can's select()
    families = []

    def recording_socket(family=-1, type=-1, proto=-1, fileno=None):
        families.append(family)
        if family == 29:  # PF_CAN in <linux/socket.h>
            fake = mock.MagicMock(name="can-socket")
            fake.fileno.return_value = backing_a.fileno()
            fake.send.side_effect = lambda data, *flags: len(data)
            return fake
        return real_socket(family, type, proto, fileno)

    try:
        with mock.patch("socket.socket", recording_socket):
            bus = can.Bus(interface="socketcan", channel="can0")
            bus.send(can.Message(arbitration_id=0x601, data=bytes(8), is_extended_id=False))
            bus.shutdown()
    finally:
        backing_a.close()
        backing_b.close()
    assert families and set(families) <= {29, int(socket.AF_UNIX)}, families


# -- systemd-analyze ------------------------------------------------------------


@pytest.fixture(scope="module")
def analyze():
    exe = shutil.which("systemd-analyze")
    if exe is None:
        reason = ("systemd-analyze not found (Debian package 'systemd': "
                  "apt-get install --no-install-recommends systemd)")
        if os.environ.get("DCDIAG_REQUIRE_SYSTEMD_ANALYZE") == "1":
            pytest.fail(reason + " and DCDIAG_REQUIRE_SYSTEMD_ANALYZE=1")
        pytest.skip(reason)
    return exe


def run(cmd: list[str]) -> subprocess.CompletedProcess:
    env = dict(os.environ, SYSTEMD_COLORS="0", SYSTEMD_PAGER="", LC_ALL="C.UTF-8")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)


def local_executable() -> str:
    """An executable that exists here: the installed entry point, else python."""
    script = Path(sys.executable).parent / "dcdiag-daemon"
    return str(script) if os.access(script, os.X_OK) else sys.executable


def write_unit(directory: Path, text: str, name: str = "dcdiag-daemon.service") -> Path:
    path = directory / name
    path.write_text(text, "utf-8")
    return path


@pytest.fixture
def local_unit(tmp_path) -> Path:
    """The unit with ExecStart pointing at an executable of this machine.

    `verify` checks that ExecStart exists, and /opt/dcdiag/venv does not here.
    """
    text = UNIT.read_text("utf-8")
    assert text.count(f"ExecStart={PRODUCTION_EXEC} ") == 1
    text = text.replace(f"ExecStart={PRODUCTION_EXEC} ", f"ExecStart={local_executable()} ")
    return write_unit(tmp_path, text)


def verify(analyze: str, unit: Path) -> subprocess.CompletedProcess:
    return run([analyze, "verify", "--man=no", "--recursive-errors=yes", str(unit)])


def exposure(analyze: str, unit: Path) -> float:
    result = run([analyze, "security", "--offline=true", str(unit)])
    output = result.stdout + result.stderr
    match = EXPOSURE_RE.search(output)
    assert match, f"no exposure line in systemd-analyze output:\n{output}"
    return float(match.group(1))


def test_unit_passes_systemd_analyze_verify(analyze, local_unit):
    result = verify(analyze, local_unit)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    # Warnings about our file (unknown key, bad value) would name it.
    assert local_unit.name not in output, output


def test_verify_rejects_the_unit_as_shipped_here(analyze, tmp_path):
    # Control: the production ExecStart does not exist on this machine, and
    # verify must say so -- which is why local_unit rewrites it.
    if os.path.exists(PRODUCTION_EXEC):
        pytest.skip(f"{PRODUCTION_EXEC} exists here")
    result = verify(analyze, write_unit(tmp_path, UNIT.read_text("utf-8")))
    assert result.returncode != 0
    assert PRODUCTION_EXEC in result.stdout + result.stderr


def test_verify_rejects_a_misspelt_key(analyze, tmp_path):
    # Control: this systemd-analyze does flag an unknown key.
    text = f"[Service]\nType=notify\nExecStart={local_executable()}\nWatchdgSec=10s\n"
    result = verify(analyze, write_unit(tmp_path, text, "control.service"))
    assert result.returncode != 0
    assert "WatchdgSec" in result.stdout + result.stderr


def test_exposure_is_at_most_one(analyze, local_unit):
    score = exposure(analyze, local_unit)
    print(f"systemd-analyze security exposure: {score}")
    assert score <= MAX_EXPOSURE


def test_exposure_threshold_option_agrees(analyze, local_unit):
    # --threshold= is on the 0-100 scale: 1.0 -> 10. Exit status 0 when the
    # exposure does not exceed it.
    result = run([analyze, "security", "--offline=true",
                  f"--threshold={int(MAX_EXPOSURE * 10)}", str(local_unit)])
    assert result.returncode == 0, result.stdout + result.stderr


def test_unhardened_control_unit_scores_far_above_the_limit(analyze, tmp_path):
    # Control for the parser and scale: systemd.md measured 9.6 for such a unit.
    unit = write_unit(tmp_path, f"[Service]\nExecStart={local_executable()}\n", "plain.service")
    assert exposure(analyze, unit) > 5.0


# -- networkd ---------------------------------------------------------------------

# From systemd.network(5), systemd 252: the keys this file may use.
NETWORK_KEYS = {
    "Match": {"Name", "Type", "Driver", "Path", "MACAddress", "PermanentMACAddress"},
    "Link": {"RequiredForOnline", "ActivationPolicy", "Unmanaged"},
    "CAN": {
        "BitRate", "SamplePoint", "TimeQuantaNSec", "PropagationSegment",
        "PhaseBufferSegment1", "PhaseBufferSegment2", "SyncJumpWidth",
        "DataBitRate", "DataSamplePoint", "FDMode", "FDNonISO", "RestartSec",
        "Termination", "TripleSampling", "BusErrorReporting", "ListenOnly",
        "Loopback", "OneShot", "PresumeACK", "ClassicDataLengthCode",
    },
}


def test_network_file_uses_only_documented_keys():
    entries = parse_unit(NETWORK.read_text("utf-8"))
    unknown = [(s, k) for s, k, _ in entries if k not in NETWORK_KEYS.get(s, set())]
    assert not unknown, unknown


def test_network_file_sets_can0_at_1_mbit_with_bus_off_restart():
    entries = parse_unit(NETWORK.read_text("utf-8"))
    assert values(entries, "Match", "Name") == ["can0"]
    assert values(entries, "CAN", "BitRate") == ["1M"]
    (sample_point,) = values(entries, "CAN", "SamplePoint")
    assert re.fullmatch(r"\d+(\.\d+)?%", sample_point)
    assert 50.0 < float(sample_point[:-1]) < 95.0
    (restart,) = values(entries, "CAN", "RestartSec")
    assert re.fullmatch(r"\d+ms", restart) and int(restart[:-2]) > 0
