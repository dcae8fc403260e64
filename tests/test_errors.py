"""One exception tree (errors.py) and the exit status of its branches (exitcodes.py).

Expected statuses are sysexits.h's, read from Python's ``os`` module, not
from the code under test.
"""

from __future__ import annotations

import importlib
import inspect
import os
import pkgutil
import subprocess
import sys

import pytest

import dcdiag_daemon
from dcdiag_daemon import errors, exitcodes

from .conftest import DRIVES


def run(*args, env=None):
    return subprocess.run([sys.executable, "-m", "dcdiag_daemon", *args], capture_output=True, text=True,
                          env=env, timeout=60)


def exception_classes():
    """Every exception class a dcdiag module defines."""
    found = {}
    for info in pkgutil.walk_packages(dcdiag_daemon.__path__, "dcdiag_daemon."):
        if info.name == "dcdiag_daemon.__main__":  # runs the command line when imported
            continue
        module = importlib.import_module(info.name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, BaseException) and cls.__module__ == info.name:
                found[f"{info.name}.{cls.__name__}"] = cls
    return found


def test_every_exception_dcdiag_defines_is_on_the_tree():
    classes = exception_classes()
    assert len(classes) >= 12  # the eleven of issue 16 and the root
    off_tree = [name for name, cls in classes.items() if not issubclass(cls, errors.DcdiagError)]
    assert off_tree == []


@pytest.mark.parametrize("branch, status", [
    (errors.UsageError, os.EX_USAGE),
    (errors.DataError, os.EX_DATAERR),
    (errors.ConfigurationError, os.EX_CONFIG),
    (errors.BusError, 1),
    (errors.DcdiagError, 1),
    (RuntimeError, 1),
])
def test_the_exit_status_follows_from_the_branch(branch, status):
    assert exitcodes.exit_status(branch("x")) == status
    subclass = type("Sub", (branch,), {})  # a class of a branch gets its branch's status
    assert exitcodes.exit_status(subclass("x")) == status


def test_the_statuses_are_sysexits():
    assert (exitcodes.EXIT_OK, exitcodes.EXIT_USAGE, exitcodes.EXIT_DATAERR, exitcodes.EXIT_CONFIG) == (
        os.EX_OK, os.EX_USAGE, os.EX_DATAERR, os.EX_CONFIG)


def test_the_classes_that_were_value_errors_still_are():
    from dcdiag_daemon.candump import CandumpError
    from dcdiag_daemon.codec import MalformedFrame
    from dcdiag_daemon.core.faults import FaultSpecError

    for cls in (errors.ProfileError, CandumpError, MalformedFrame, FaultSpecError):
        assert issubclass(cls, ValueError)


@pytest.mark.parametrize("args, words", [
    (["--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    (["replay"], "the following arguments are required"),
    (["check"], "dcdiag-daemon check: the following arguments are required: PATH"),
    (["--node-id", "300"], "a CANopen node id is 1 to 127, got 300"),
    (["simulate", str(DRIVES / "x-axis.yaml"), "--duration", "x", "--output", "a.log"], "invalid float value: 'x'"),
    (["no-such-command"], "invalid choice: 'no-such-command'"),
])
def test_a_usage_error_is_one_line_and_exit_64(args, words):
    out = run(*args)
    assert out.returncode == os.EX_USAGE, out.stderr
    assert out.stderr.count("\n") == 1 and out.stderr.startswith("error: ") and words in out.stderr
    assert "usage:" not in out.stderr and "Traceback" not in out.stderr


def test_a_usage_error_under_journald_carries_its_priority():
    out = run("--no-such-flag", env={**os.environ, "JOURNAL_STREAM": "8:1234"})
    assert out.returncode == os.EX_USAGE and out.stderr.startswith("<3>error: ")


def test_help_and_version_still_exit_0():
    assert run("--help").returncode == 0
    assert run("check", "--help").returncode == 0
    assert run("--version").returncode == 0


def test_a_configuration_error_is_one_line_and_exit_78(tmp_path):
    out = run("check", str(tmp_path / "missing.yaml"))
    assert out.returncode == os.EX_CONFIG
    assert out.stderr == f"error: {tmp_path / 'missing.yaml'}: no such file or folder\n"


def test_a_damaged_candump_log_is_a_data_error_exit_65(tmp_path):
    log = tmp_path / "bad.log"
    log.write_text("(1700000000.000000) vcan0 181#0011\nthis is no frame\n")
    out = run("replay", str(log), "--profiles", str(DRIVES / "x-axis.yaml"))
    assert out.returncode == os.EX_DATAERR, out.stderr
    assert f"{log}:2: not a candump frame" in out.stderr and out.stderr.count("\n") == 1


def test_no_daemon_for_monitor_is_a_runtime_failure_exit_1(tmp_path):
    out = run("monitor", "--socket", str(tmp_path / "none.sock"))
    assert out.returncode == 1 and out.stderr.startswith("error: ") and out.stderr.count("\n") == 1


def test_a_reader_that_has_what_it_wanted_is_no_error():
    # `check drives | head -1`: the pipe's read end is closed long before the child (still importing) writes
    process = subprocess.Popen([sys.executable, "-m", "dcdiag_daemon", "check", str(DRIVES)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    process.stdout.close()
    err = process.stderr.read()
    assert process.wait(timeout=60) == 0 and err == ""
