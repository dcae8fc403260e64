"""The bus flags as python-can's own tools spell them (can.cli.add_bus_arguments), and ``--bus``.

Each spelling is parsed by the real command line and becomes the settings
``can.Bus`` is opened with; the daemon and ``simulate`` then run on
python-can's virtual bus, from flags and from python-can's configuration.
"""

from __future__ import annotations

import os
import subprocess
import sys

import can
import pytest

from dcdiag_daemon import cli
from dcdiag_daemon.bus import open_bus, settings_from_args

from .conftest import DRIVES

X_AXIS = str(DRIVES / "x-axis.yaml")


def settings(*argv):
    args = cli.build_parser().parse_args(list(argv))
    return settings_from_args(args)


@pytest.fixture(autouse=True)
def no_python_can_configuration(monkeypatch):
    for name in [n for n in os.environ if n.startswith("CAN_")]:
        monkeypatch.delenv(name)
    monkeypatch.setattr(can.util, "load_file_config", lambda *a, **k: {})


@pytest.mark.parametrize("argv", [
    ["-i", "virtual", "-c", "x"],
    ["--interface", "virtual", "--channel", "x"],
    ["--interface=virtual", "--channel=x"],
    ["-ivirtual", "-cx"],
    ["--interface", "virtual", "--bus", "x"],
])
def test_every_spelling_of_interface_and_channel(argv):
    s = settings(*argv)
    assert (s.interface, s.channel, s.bitrate, s.fd) == ("virtual", "x", None, False)


@pytest.mark.parametrize("argv, bitrate", [(["-b", "500000"], 500_000), (["--bitrate", "250000"], 250_000),
                                           (["--bitrate=125000"], 125_000)])
def test_bitrate_spellings(argv, bitrate):
    assert settings("-c", "can0", *argv).bitrate == bitrate


def test_fd_data_bitrate_timing_and_bus_kwargs():
    s = settings("-i", "virtual", "-c", "x", "--fd", "--data-bitrate", "2000000",
                 "--bus-kwargs", "receive_own_messages=True", "rx_queue_size=7")
    assert (s.fd, s.data_bitrate, dict(s.extra)) == (True, 2_000_000, {"receive_own_messages": True,
                                                                       "rx_queue_size": 7})
    assert s.describe() == "x (virtual FD, data 2000 kbit/s)"
    # python-can's BitTiming from its own --timing: 8 MHz / brp 2 / (1 + 5 + 2) tq = 500 kbit/s
    t = settings("-c", "can0", "--timing", "f_clock=8000000", "tseg1=5", "tseg2=2", "sjw=2", "brp=2",
                 "nof_samples=1").timing
    assert isinstance(t, can.BitTiming) and t.bitrate == 500_000


def test_the_bus_is_opened_with_every_setting():
    s = settings("-i", "virtual", "-c", "flags-test", "--bus-kwargs", "receive_own_messages=True")
    bus = open_bus(s, [(0x181, False)])
    try:
        bus.send(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))
        echoed = bus.recv(timeout=1)  # receive_own_messages=True reached can.Bus
        assert echoed is not None and echoed.arbitration_id == 0x181
    finally:
        bus.shutdown()


def test_flags_win_over_python_cans_configuration(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "125000")
    s = settings()
    assert (s.interface, s.channel, s.bitrate) == ("virtual", "from-env", 125_000)
    s = settings("-c", "from-flag", "-b", "500000")
    assert (s.interface, s.channel, s.bitrate) == ("virtual", "from-flag", 500_000)


def run(*argv, env=None):
    environment = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    environment.update(env or {})
    return subprocess.run([sys.executable, "-m", "dcdiag_daemon", *argv], capture_output=True, text=True,
                          env=environment, timeout=120)


def test_the_daemon_runs_on_python_cans_flags(tmp_path):
    out = run("-i", "virtual", "-c", "flags-daemon", "--profiles", X_AXIS, "--no-tui", "--state-dir",
              str(tmp_path), "--duration", "1")
    assert out.returncode == 0, out.stderr
    assert "BUS flags-daemon (virtual) open" in out.stderr


@pytest.mark.parametrize("how", ["flags", "configuration"])
def test_simulate_sends_on_the_bus_of_the_flags_or_of_python_cans_configuration(how):
    argv = ["-i", "virtual", "-c", "flags-sim"] if how == "flags" else []
    env = {} if how == "flags" else {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "flags-sim"}
    out = run("simulate", X_AXIS, "--duration", "0.2", *argv, env=env)
    assert out.returncode == 0, out.stderr
    # 200 steps of 1 ms, each a SYNC, TPDO1 and TPDO2 (x-axis.yaml: sync: true)
    assert out.stdout == "sent 600 frames of 1 drives on flags-sim (virtual)\n"


@pytest.mark.parametrize("argv, status, words", [
    (["simulate", X_AXIS, "--duration", "1", "--output", "x.log", "-c", "vcan0"], 64, "give the one or the other"),
    (["simulate", X_AXIS, "--duration", "1"], 78, "no CAN channel: give -c/--channel"),
    (["-i", "nothing", "-c", "x"], 64, "argument -i/--interface: invalid choice: 'nothing'"),
    (["-c", "x", "-b", "fast"], 64, "argument -b/--bitrate: invalid int value: 'fast'"),
    (["-c", "x", "--bus-kwargs", "no_equals"], 64, "Unable to parse bus keyword argument 'no_equals'"),
])
def test_wrong_bus_flags_are_one_line(argv, status, words):
    out = run(*argv)
    assert out.returncode == status and out.stderr.count("\n") == 1 and words in out.stderr, out.stderr
