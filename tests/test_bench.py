"""The benchmark harness itself (bench/): its machine, its alarm harness, its JSON lines. No timing here."""

import json
import subprocess
import sys
from dataclasses import replace

import cantools
import pytest

from bench import drives
from bench.__main__ import main
from bench.end_to_end import toggling_drives, toggling_frames
from bench.pipeline import component_us_per_step, per_step_estimates, require_every_estimate
from dcdiag_daemon.core.decision import FaultKind, Transition
from dcdiag_daemon.pipeline import Pipeline

from .conftest import DRIVES, REPO

DBC = cantools.database.load_file(DRIVES / "dcdiag.dbc")


def test_eight_drives_have_node_ids_1_to_8_and_frames_of_their_own():
    profiles = drives.eight_drives()
    assert [p.node_id for p in profiles] == list(range(1, 9))
    assert len({p.name for p in profiles}) == 8
    ids = Pipeline(profiles, 0.0).decoder.filter_ids()
    assert ids == sorted([(0x080, False)] + [(base + n, False) for base in (0x180, 0x280) for n in range(1, 9)])


def test_the_alarm_harness_raises_and_clears_every_faulty_drive_in_turn():
    # The expected events come from the frames as cantools decodes them, not from the harness's constants:
    # with 1-of-1 debounce a drive raises at each step whose plan is over twice its speed (eq. 19 < 0 there)
    # while it is clear, and clears at the next step whose plan is not and holds the step before's (a pass
    # as the plan falls is no evidence for a fault that failed as it rose and at a steady plan).
    profiles = toggling_drives()
    step = profiles[0].step
    frames = toggling_frames(profiles, 12)
    tpdo1, tpdo2 = (DBC.get_message_by_name(name) for name in ("TPDO1", "TPDO2"))
    speed, plan = {}, {}
    for t, can_id, data, _ in frames:
        k = round(t / step)
        if can_id & ~0x7F == tpdo1.frame_id:
            speed[can_id - tpdo1.frame_id, k] = tpdo1.decode(data)["VelocityActual"]
        elif can_id & ~0x7F == tpdo2.frame_id:
            plan[can_id - tpdo2.frame_id, k] = tpdo2.decode(data)["VelocityDemand"]
    expected, active = [], set()
    for k in range(12):
        for node in range(1, 9):
            failing = plan[node, k] > 2.0 * speed[node, k]
            if failing and node not in active:
                expected.append((k, node, Transition.RAISE))
                active.add(node)
            elif not failing and node in active and plan[node, k] == plan[node, max(k - 1, 0)]:
                expected.append((k, node, Transition.CLEAR))
                active.discard(node)
    pipeline = Pipeline(profiles, 0.0)
    events = [(drive, event) for t, can_id, data, extended in frames
              for drive, event in pipeline.on_frame(can_id, data, t, is_extended=extended)]
    assert {event.kind for _, event in events} == {FaultKind.UNIDENTIFIABLE}
    assert sorted((round(e.time / step), d.profile.node_id, e.transition) for d, e in events) == sorted(expected)
    # every drive is faulty in turn, raised and cleared more than once: the harness exercises all eight
    assert {node for _, node, tr in expected if tr is Transition.CLEAR} == set(range(1, 9))
    assert len(expected) >= 2 * 8 * 2


def test_the_pipeline_benchmark_runs_every_estimate_on_every_drive_and_refuses_less():
    # the target's configuration (issues 12, 17): the state estimator and every online estimate on each drive
    profiles = drives.eight_drives()
    pipeline = Pipeline(profiles, 0.0)
    require_every_estimate(pipeline)
    for drive in pipeline.drives:
        assert all(part is not None for part in per_step_estimates(drive.diagnosis).values())
    without_voltage = [replace(p, frames=replace(p.frames, voltage=None)) if p.node_id == 3 else p for p in profiles]
    with pytest.raises(SystemExit, match="z-axis-3 runs without state_estimator"):
        require_every_estimate(Pipeline(without_voltage, 0.0))


def test_the_pipeline_benchmark_names_the_cost_of_each_estimate_and_of_the_whole_diagnosis():
    costs = component_us_per_step(drives.eight_drives()[0], 50, repeats=1)
    assert set(costs) == {*per_step_estimates(Pipeline(drives.eight_drives()[:1], 0.0).drives[0].diagnosis),
                          "diagnosis"}
    assert all(us > 0 for us in costs.values())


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


@pytest.mark.parametrize("children, status", [
    ([(0, {"name": "startup", "pass": True}), (0, {"name": "memory", "pass": True})], 0),
    ([(0, {"name": "startup", "pass": True}), (0, {"name": "memory", "pass": False})], 1),
    ([(0, {"name": "startup", "pass": True}), (3, None)], 1),  # a benchmark that crashed: not met
])
def test_the_exit_status_is_0_only_when_every_benchmark_met_its_target(monkeypatch, capsys, children, status):
    # the children's results are given here, so that the status is checked against a known answer
    replies = iter(children)

    def child(command, **kwargs):
        code, line = next(replies)
        return subprocess.CompletedProcess(command, code, stdout=json.dumps(line) + "\n" if line else "")

    monkeypatch.setattr(subprocess, "run", child)
    assert main(["--quick", "startup", "memory"]) == status
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["name"] for line in lines] == ["startup", "memory"]
    assert [line["pass"] for line in lines] == [line is not None and line["pass"] for _, line in children]
