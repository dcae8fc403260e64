"""The demo, run as the README runs it but without a terminal: it reports the fault it plays."""

import re
import subprocess
import sys
import time


def test_demo_runs_non_interactively_and_reports_its_fault():
    # the jammed axis is the y-axis, from 1.35 cnc cycles (4.05 s) for 1 s; its loop of three cycles
    # (9.07 s) restarts once within the 11 s
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "--demo", "--duration", "11"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert re.search(r"<3>RAISE y-axis \(node 2\) unidentifiable: eq. 19 value \S+ <= gamma 0.515", out.stderr)
    assert "<5>CLEAR y-axis (node 2) unidentifiable" in out.stderr
    caught = re.search(r"demo: y-axis jammed \(24.75 N\*m\) at \S+: caught (\d+\.\d+) s later on the frames' clock",
                       out.stdout)
    # frame time, not wall clock: a jam from step time s first shows in the step at s + T, and raise_count
    # = 10 failing steps of T = 1 ms take until s + 10 ms at the earliest
    assert caught and 0.010 <= float(caught.group(1)) < 0.05
    assert "RAISE x-axis" not in out.stderr and "RAISE z-axis" not in out.stderr
    # the restart of the loop is no fault: the jam raised everything the y-axis raised
    assert out.stderr.count("RAISE y-axis (node 2) residual") <= 1
    assert re.search(r"summary: bus dcdiag-demo \(virtual\) up; 3 drives; \d+ steps judged", out.stdout)


def test_monitor_attaches_to_a_running_daemon_read_only(tmp_path):
    sock = tmp_path / "status.sock"
    daemon = subprocess.Popen([sys.executable, "-m", "dcdiag_daemon", "--demo", "--duration", "8",
                               "--status-socket", str(sock)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not sock.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        monitor = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "monitor", "--socket", str(sock)],
                                 capture_output=True, text=True, timeout=60)
    finally:
        daemon.wait(timeout=60)
    lines = monitor.stdout.splitlines()
    assert len(lines) >= 3
    assert all(line.startswith("bus dcdiag-demo (virtual) up; 3 drives") for line in lines[1:])
    # the jam of the y-axis at 4.05 s shows in the monitor as it shows in the daemon
    assert any("faults: y-axis:unidentifiable" in line for line in lines)
    assert monitor.returncode == 1 and "closed the connection" in monitor.stderr
    assert daemon.returncode == 0 and not sock.exists()
