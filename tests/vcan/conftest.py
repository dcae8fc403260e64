"""pytest support for tests that need a real SocketCAN vcan0.

* marker ``vcan`` (registered here): ``pytest -m vcan`` runs only these,
  ``pytest -m "not vcan"`` skips them.  Every test in this folder that uses
  the ``vcan_runner`` fixture or carries the marker is checked for
  availability before it runs.
* fixture ``vcan_runner`` (session): an object with
  ``run(command, *, cwd=None, timeout=120, env=None, writable=()) ->
  RunResult(returncode, stdout, stderr)``; a :class:`vm.VMRunner` (one
  throwaway qemu VM per call, vcan0 up) or, where the host itself has
  SocketCAN and vcan0, a :class:`vm.HostRunner`.  ``runner.disposable`` tells
  whether a command may take vcan0 down or delete it.
* fixture ``vcan_vm``: the ``vm`` module itself (RunTimeout, VMError, ...).

Where real SocketCAN cannot be had the tests are skipped with the reason,
unless ``DCDIAG_REQUIRE_VCAN=1`` (CI), which turns that into a failure and
lets the fixture run ``prepare()`` in full (apt-get install included).
Without it the fixture still builds the VM cache by itself when the host
packages are present (downloads the kernel package, ~6 s), but never installs
packages: run ``python tests/vcan/vm.py prepare`` for that.
"""

from __future__ import annotations

import importlib.util
import os
import sys

import pytest

_HERE = os.path.dirname(os.path.abspath(__file__))
_MODULE_NAME = "dcdiag_vcan_vm"


def _load_vm():
    mod = sys.modules.get(_MODULE_NAME)
    if mod is None:
        spec = importlib.util.spec_from_file_location(_MODULE_NAME, os.path.join(_HERE, "vm.py"))
        mod = importlib.util.module_from_spec(spec)
        sys.modules[_MODULE_NAME] = mod
        spec.loader.exec_module(mod)
    return mod


vm = _load_vm()

_state: dict = {}


def _required() -> bool:
    return os.environ.get("DCDIAG_REQUIRE_VCAN") == "1"


def _unavailable(reason: str):
    if _required():
        pytest.fail(f"DCDIAG_REQUIRE_VCAN=1 but real SocketCAN is unavailable: {reason}",
                    pytrace=False)
    pytest.skip(f"no real SocketCAN: {reason}")


def _get_runner():
    """Decide once per session; cache the runner or the reason."""
    if "runner" in _state:
        return _state["runner"]
    if "reason" in _state:
        _unavailable(_state["reason"])
    mode, why = vm.status()
    try:
        if mode == "host":
            runner = vm.HostRunner()
        elif mode == "vm":
            runner = vm.VMRunner()
        elif mode == "vm-unprepared":
            vm.prepare(install=_required())
            runner = vm.VMRunner()
        elif mode == "installable" and _required():
            vm.prepare(install=True)
            runner = vm.VMRunner()
        else:
            raise vm.PrepareError(why)
    except vm.PrepareError as e:
        _state["reason"] = str(e)
        _unavailable(str(e))
    _state["runner"] = runner
    return runner


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "vcan: needs a real SocketCAN vcan0 (run in a qemu VM where the host kernel has none); "
        "skipped where unavailable unless DCDIAG_REQUIRE_VCAN=1")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "vcan_runner" in getattr(item, "fixturenames", ()) and item.get_closest_marker("vcan") is None:
            item.add_marker(pytest.mark.vcan)


def pytest_runtest_setup(item):
    if item.get_closest_marker("vcan") is not None:
        _get_runner()


def pytest_report_header(config):
    mode, why = vm.status()
    return f"vcan: {mode} ({why})"


@pytest.fixture(scope="session")
def vcan_runner():
    return _get_runner()


@pytest.fixture(scope="session")
def vcan_vm():
    return vm
