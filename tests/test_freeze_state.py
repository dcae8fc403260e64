"""A freeze file's state header: a drive's judging state copied to JSON and back into a new drive.

The expected values are the copied drive's own: after a restore, the new drive holds what the old one
held (the same JSON), shares what it shared, and judges the next frames as the old one does.
"""

import json
import math

import pytest

from dcdiag_daemon.core.detectors.residual import UNESTIMATED
from dcdiag_daemon.freeze.state import StateMismatch, capture, packed, profile_fingerprint, restore, unpacked
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles

from .conftest import DRIVES
from .test_engine import every_fault_log

PROFILES = load_profiles([DRIVES / "x-axis.yaml"])


def run(pipeline, log):
    events = []
    for t, m in log:
        if not m.is_error_frame:
            events += [(e.kind, e.transition, e.time) for _, e in pipeline.on_frame(m.arbitration_id, m.data, t)]
    return events


def test_a_restored_drive_holds_and_judges_as_the_one_copied():
    log = every_fault_log(PROFILES[0])
    split = len(log) // 2
    daemon = Pipeline(PROFILES, 0.0)
    run(daemon, log[:split])
    header = json.dumps(capture(daemon.drives[0]))  # as the writer writes it
    replay = Pipeline(PROFILES, 0.0)
    restore(replay.drives[0], json.loads(header))
    assert json.dumps(capture(replay.drives[0])) == header
    # from here both judge the same frames the same way, to the last bit of every value
    assert run(replay, log[split:]) == run(daemon, log[split:])
    assert json.dumps(capture(replay.drives[0])) == json.dumps(capture(daemon.drives[0]))


def test_a_checkpoint_packed_on_the_loop_unpacks_to_what_capture_gives():
    daemon = Pipeline(PROFILES, 0.0)
    run(daemon, every_fault_log(PROFILES[0])[:3000])
    drive = daemon.drives[0]
    # the very values, bit for bit: signed zeros, infinities and NaN among the floats of the rings too
    drive.diagnosis.detectors[1]._blocks.residuals[:3] = [-0.0, math.inf, math.nan]
    state = capture(drive)
    assert json.dumps(unpacked(packed(drive))) == json.dumps(state)
    # a ring of floats is kept beside the packed rest, and unpacked in its place
    rings = state["attrs"]["diagnosis"]["attrs"]["detectors"]["list"][1]["attrs"]["_blocks"]["attrs"]
    assert all(type(v) is float for v in rings["residuals"]["list"]) and len(rings["residuals"]["list"]) > 300


def test_what_the_drive_shares_stays_shared_and_module_constants_untouched():
    daemon = Pipeline(PROFILES, 0.0)
    run(daemon, every_fault_log(PROFILES[0])[:3000])
    header = json.dumps(capture(daemon.drives[0]))
    assert '{"ref": ' in header  # detectors share the drive's estimates
    replay = Pipeline(PROFILES, 0.0)
    drive = replay.drives[0]
    detectors, assembler = drive.diagnosis.detectors, drive.assembler
    before = (UNESTIMATED.passed, UNESTIMATED.reason)
    restore(drive, json.loads(header))
    # the same JSON again, references included: what was one object is one object again
    assert json.dumps(capture(drive)) == header
    # written into in place: the pipeline's own references to the drive's parts hold
    assert drive.diagnosis.detectors is detectors and drive.assembler is assembler
    assert (UNESTIMATED.passed, UNESTIMATED.reason) == before and math.isnan(UNESTIMATED.value)


def test_a_header_loads_only_classes_of_the_package():
    drive = Pipeline(PROFILES, 0.0).drives[0]
    state = capture(drive)
    state["attrs"]["diagnosis"]["attrs"]["last_sample"] = {"#": 10_000, "object": "os:system", "attrs": {}}
    with pytest.raises(StateMismatch, match="'os:system' is not a class of dcdiag_daemon"):
        restore(drive, state)


def test_what_cannot_be_copied_is_refused_with_where_it_was_found():
    drive = Pipeline(PROFILES, 0.0).drives[0]
    drive.malformed["stray"] = print
    with pytest.raises(TypeError, match=r"drive\.malformed\['stray'\]: a builtins\.builtin_function_or_method"):
        capture(drive)


def test_the_fingerprint_tells_profiles_apart():
    other = load_profiles([DRIVES / "y-axis.yaml"])[0]
    assert profile_fingerprint(PROFILES[0]) == profile_fingerprint(load_profiles([DRIVES / "x-axis.yaml"])[0])
    assert profile_fingerprint(PROFILES[0]) != profile_fingerprint(other)


def test_containers_a_new_detector_may_keep_go_and_come_back():
    from collections import Counter, deque

    from dcdiag_daemon.core.decision import FaultKind

    drive = Pipeline(PROFILES, 0.0).drives[0]
    kept = {"ring": deque([1.0, math.inf], maxlen=3), "kinds": {FaultKind.FLUX}, "pair": (0.5, None),
            "raised": deque([None, FaultKind.RESISTANCE]), "mixed": [2.0, [FaultKind.FLUX]]}  # not plain values only
    drive.malformed.update(Counter(dlc=2))
    drive.malformed["kept"] = kept
    state = json.loads(json.dumps(capture(drive)))
    fresh = Pipeline(PROFILES, 0.0).drives[0]
    restore(fresh, state)
    again = fresh.malformed["kept"]
    assert again == kept and again["ring"].maxlen == 3 and fresh.malformed["dlc"] == 2
    assert next(iter(again["kinds"])) is FaultKind.FLUX
