"""The short form of the reliability campaign (issue 14 item 7); the long form is ``python -m bench.reliability``.

The same parts as the long form, smaller, with their figures asserted: what
the fuzzers sent is counted by the fuzzers themselves (from the DBC, read
with cantools), never by the daemon's decoder.
"""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench import reliability
from dcdiag_daemon.codec import SHIPPED_DRIVES
from dcdiag_daemon.pipeline import Pipeline
from dcdiag_daemon.profiles import load_profiles

pytestmark = pytest.mark.reliability
EXAMPLES = load_profiles([SHIPPED_DRIVES])


@pytest.mark.parametrize("seed", [1, 2])
def test_fuzzed_frames_crash_nothing_alarm_no_healthy_drive_and_are_counted_exactly(seed):
    line = reliability.pipeline_fuzz(20_000, seed)
    figures = line["figures"]
    assert figures["crashes"] == 0
    assert figures["false_alarms"] == {}
    assert figures["count_mismatches"] == {}
    assert figures["fuzzed_frames"] >= 18_000 and figures["malformed_sent"] > 1000 and figures["victim_garbage"] > 100
    assert line["clean"]


def test_the_fuzzer_knows_each_drives_own_frames_from_the_dbc():
    profiles = reliability.drives.eight_drives()
    fuzzer = reliability.Fuzzer(profiles, 0)
    # drives/dcdiag.dbc: TPDO1 0x180 and TPDO2 0x280, 8 bytes each, plus the node id (1-8 here)
    assert fuzzer.own_frames == {base + node: (node - 1, 8) for base in (0x180, 0x280) for node in range(1, 9)}
    frames = [fuzzer.one(0.0) for _ in range(2000)]
    assert len(frames) == fuzzer.sent.fuzzed
    wrong_length = sum(1 for t, can_id, data, ext, remote, error in frames
                       if not (ext or remote or error) and can_id in fuzzer.own_frames and len(data) != 8)
    assert wrong_length == sum(fuzzer.sent.malformed.values()) > 0


frame = st.tuples(
    st.floats(allow_nan=True, allow_infinity=True),  # the frame's timestamp: any float at all
    st.integers(0, (1 << 29) - 1), st.binary(max_size=64), st.booleans(), st.booleans(), st.booleans())


@settings(max_examples=300, deadline=None)
@given(st.lists(frame, max_size=60))
def test_any_frames_at_any_times_never_raise_and_are_all_counted(frames):
    pipeline = Pipeline(EXAMPLES, 0.0)
    for t, can_id, data, extended, remote, error in frames:
        if error:
            pipeline.on_error_frame()
        else:
            pipeline.on_frame(can_id if extended else can_id & 0x7FF, data, t, extended, remote)
        pipeline.check_silence(t if math.isfinite(t) else 0.0)
    assert pipeline.counts.received == len(frames)


def test_kill_9_at_random_moments_loses_no_fault_and_leaves_none_latched():
    line = reliability.kill9(2, seed=3)
    figures = line["figures"]
    assert figures["kills"] == 2 and figures["raises_recorded"] > 0
    assert figures["active_in_history_at_end"] == [] and figures["drives_whose_last_alarm_is_not_a_clear"] == []
    assert figures["alarms_heard_unknown_to_the_history"] == [] and figures["unreadable_history_lines"] == 0
    assert line["clean"]


def test_a_storm_of_32_drives_with_clock_steps_and_reloads_keeps_the_bound_and_the_state():
    line = reliability.storm(6.0, seed=5)
    figures = line["figures"]
    assert figures["drives"] == 32 and figures["wall_clock_steps"] >= 2 and figures["reloads"] >= 1
    assert figures["most_alarm_frames_in_a_second"] <= figures["max_rate"] and figures["raises"] >= 24
    assert figures["false_alarms"] == [] and figures["second_raises"] == [] and figures["errors"] == 0
    assert figures["active_in_history_at_end"] == [] and figures["drives_whose_last_alarm_is_not_a_clear"] == []
    assert line["clean"]
