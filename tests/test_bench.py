"""The benchmark harness itself (bench/): its machine, its alarm harness, its JSON lines. No timing here."""

import json
import subprocess
import sys

import pytest

from bench import drives
from bench.__main__ import main
from bench.end_to_end import FAULTY_EVERY, toggling_drives, toggling_frames
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.pipeline import Pipeline

from .conftest import REPO


def test_eight_drives_have_node_ids_1_to_8_and_frames_of_their_own():
    profiles = drives.eight_drives()
    assert [p.node_id for p in profiles] == list(range(1, 9))
    assert len({p.name for p in profiles}) == 8
    ids = Pipeline(profiles, 0.0).decoder.filter_ids()
    assert ids == sorted([(0x080, False)] + [(base + n, False) for base in (0x180, 0x280) for n in range(1, 9)])


def test_the_alarm_harness_raises_and_clears_every_faulty_drive_in_turn():
    profiles = toggling_drives()
    frames = toggling_frames(profiles, 3 * FAULTY_EVERY)
    pipeline = Pipeline(profiles, 0.0)
    events = [(drive.profile.node_id, event) for t, can_id, data, extended in frames
              for drive, event in pipeline.on_frame(can_id, data, t, is_extended=extended)]
    assert {e.kind for _, e in events} == {FaultKind.UNIDENTIFIABLE}
    raised = [node for node, e in events if e.transition is Transition.RAISE]
    cleared = [node for node, e in events if e.transition is Transition.CLEAR]
    # step k raises the drives with (node - 1) % 4 == k % 4 and clears those of step k - 1: over 12 steps each
    # drive raises 3 times, and only the last step's (nodes 4 and 8) stay raised
    assert FAULTY_EVERY == 4
    assert sorted(raised) == sorted(3 * list(range(1, 9)))
    assert sorted(cleared + [4, 8]) == sorted(raised)


def test_an_unknown_benchmark_is_refused():
    with pytest.raises(SystemExit) as err:
        main(["nonsense"])
    assert err.value.code == 2


def test_a_quick_run_prints_one_json_line_per_benchmark():
    out = subprocess.run([sys.executable, "-m", "bench", "--quick", "startup"], cwd=REPO, capture_output=True,
                         text=True, timeout=120)
    (line,) = out.stdout.splitlines()
    result = json.loads(line)
    assert {"name", "figures", "target", "pass", "quick"} <= set(result)
    assert result["name"] == "startup" and result["quick"] is True and isinstance(result["pass"], bool)
    assert result["figures"]["starts"] == 3 and result["figures"]["median_s"] > 0
    assert out.returncode == (0 if result["pass"] else 1)
