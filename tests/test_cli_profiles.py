"""``dcdiag-daemon check`` and ``figure1`` as a user runs them."""

import csv
import subprocess
import sys

import pytest

from .conftest import DRIVES


def run(*args):
    return subprocess.run([sys.executable, "-m", "dcdiag_daemon", *args], capture_output=True, text=True)


def test_check_examples_exits_0_with_summary():
    out = run("check", str(DRIVES), str(DRIVES / "paper" / "figure1.yaml"))
    assert out.returncode == 0, out.stderr
    assert "x-axis (node 1): ok" in out.stdout
    # paper motor: 0.99 * 0.99 * 0.99 = 0.9703, 1.01^3 = 1.0303
    assert "det C in [0.9703, 1.0303]" in out.stdout
    # paper motor: 0.15 L/R = 0.15 * 5 mH / 1.2 ohm = 0.625 ms < T = 1 ms
    assert "0.625 ms: forward Euler (eq. 4) loses accuracy" in out.stdout


def test_check_bad_profile_exits_78_naming_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((DRIVES / "x-axis.yaml").read_text().replace("R: 0.9 ohm", "R: 0.9 mH"))
    out = run("check", str(bad))
    assert out.returncode == 78
    assert f"{bad}: motor.R:" in out.stderr and "is not a resistance" in out.stderr


def crossing(path):
    rows = list(csv.DictReader(open(path)))
    assert list(rows[0]) == ["time", "w_planned", "det_A", "det_AA"]
    for a, b in zip(rows, rows[1:]):
        if float(a["det_A"]) > 0 >= float(b["det_A"]):
            return float(a["w_planned"])
    raise AssertionError("det_A never crosses zero")


@pytest.mark.parametrize("step, expected", [("1 ms", 321.5), ("0.1 ms", 320.0)])
def test_figure1_crosses_zero_at_twice_nominal(tmp_path, step, expected):
    # method.md: the crossing is at 321.5 rad/s with T = 1 ms and 320.0 with T = 0.1 ms
    profile = tmp_path / "paper.yaml"
    profile.write_text((DRIVES / "paper" / "figure1.yaml").read_text().replace("step: 1 ms", f"step: {step}"))
    out = run("figure1", str(profile), "--csv", str(tmp_path / "f.csv"), "--out", str(tmp_path / "f.png"))
    assert out.returncode == 0, out.stderr
    assert crossing(tmp_path / "f.csv") == pytest.approx(expected, abs=0.1)
    assert f"{expected:.1f} rad/s" in out.stdout
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    det_a = [float(r["det_A"]) for r in csv.DictReader(open(tmp_path / "f.csv"))]
    det_aa = [float(r["det_AA"]) for r in csv.DictReader(open(tmp_path / "f.csv"))]
    assert all(aa == pytest.approx(a * a, rel=1e-9, abs=1e-12) for a, aa in zip(det_a, det_aa))
