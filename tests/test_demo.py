"""The demo, run as the README runs it but without a terminal: it reports the fault it plays."""

import re
import subprocess
import sys


def test_demo_runs_non_interactively_and_reports_its_fault():
    # the jammed axis is the y-axis, from 1.35 cnc cycles (4.05 s) for 1 s
    out = subprocess.run([sys.executable, "-m", "dcdiag_daemon", "--demo", "--duration", "7"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert re.search(r"<3>RAISE y-axis \(node 2\) unidentifiable: eq. 19 value -inf <= gamma 0.05", out.stderr)
    assert "<5>CLEAR y-axis (node 2) unidentifiable" in out.stderr
    caught = re.search(r"demo: y-axis jammed \(24.75 N\*m\) at \S+: caught (\d+\.\d+) s later", out.stdout)
    assert caught and float(caught.group(1)) < 0.05
    assert "RAISE x-axis" not in out.stderr and "RAISE z-axis" not in out.stderr
    assert re.search(r"summary: bus dcdiag-demo \(virtual\) up; 3 drives; \d+ steps judged", out.stdout)
