"""Debounce and hysteresis of decisions."""

import math

import cantools
from hypothesis import given, settings
from hypothesis import strategies as st

from dcdiag_daemon.core.decision import ANY_CONDITION, Debouncer, FaultKind, Judgement, PlanConditions, Transition
from dcdiag_daemon.core.profile import DecisionSettings

from .conftest import DRIVES, make_profile

GOOD, BAD, SKIP = Judgement(True, 0.5), Judgement(False, -1.0), Judgement(None, math.nan)


def feed(debouncer, judgements):
    return [debouncer.update(j) for j in judgements]


def test_raises_on_the_m_th_failure_within_the_window():
    d = Debouncer(DecisionSettings(window=5, raise_count=3, clear_count=4))
    out = feed(d, [BAD, GOOD, BAD, GOOD, BAD])
    assert out == [None, None, None, None, Transition.RAISE]
    assert d.active and d.window_minimum == -1.0


def test_failures_that_leave_the_window_do_not_count():
    d = Debouncer(DecisionSettings(window=3, raise_count=2, clear_count=1))
    # two failures never share a window of 3: B G G B G G B
    assert feed(d, [BAD, GOOD, GOOD, BAD, GOOD, GOOD, BAD]) == [None] * 7
    assert not d.active


def test_clears_only_after_enough_good_steps_with_no_confirming_failure_among_them():
    d = Debouncer(DecisionSettings(window=3, raise_count=2, clear_count=3))
    assert feed(d, [BAD, BAD]) == [None, Transition.RAISE]  # held 2 steps, failed 2
    # each pass weighs the share failed so far: 2/2, then the window holds B G B, a confirming failure
    # (3 of 4 failed) that restarts the count; 3/4, 3/5 make 1.35 of the 3 expected failures
    assert feed(d, [GOOD, BAD, GOOD, GOOD]) == [None] * 4
    # a lone failure (one in the window) does not restart it, and counts in the share: 4 of 7; the passes
    # after it weigh 4/7, 4/8, 4/9, 4/10: 1.35 + 1.92 = 3.27 >= 3 at the fourth
    assert feed(d, [BAD, GOOD, GOOD, GOOD, GOOD]) == [None] * 4 + [Transition.CLEAR]
    assert not d.active


def test_steps_not_judged_change_nothing():
    d = Debouncer(DecisionSettings(window=3, raise_count=2, clear_count=2))
    assert feed(d, [BAD, SKIP, SKIP, SKIP, BAD]) == [None] * 4 + [Transition.RAISE]
    assert feed(d, [SKIP] * 100) == [None] * 100
    assert d.active


def test_reset_forgets_the_window_but_keeps_the_fault():
    d = Debouncer(DecisionSettings(window=3, raise_count=2, clear_count=2))
    feed(d, [BAD])
    d.reset()
    assert feed(d, [BAD]) == [None] and math.isfinite(d.window_minimum)
    feed(d, [BAD])
    assert d.active
    d.reset()
    assert d.active and math.isnan(d.window_minimum)


def test_fault_codes_match_the_dbc_value_table():
    # the alarm frame's Fault value table as cantools reads drives/dcdiag.dbc, not as the enum spells it
    fault = cantools.database.load_file(DRIVES / "dcdiag.dbc").get_message_by_name("DcdiagAlarm") \
        .get_signal_by_name("Fault")
    assert {value: str(name) for value, name in fault.choices.items()} == {k.value: k.label for k in FaultKind}


def test_a_clear_leaves_no_failures_behind_to_raise_again():
    # issue 14 item 4: window 20, raise 5, clear 10; thirty failing steps, then only passing ones.
    # Before the fix: raise (step 4), clear (39), raise (40), clear (50).  The passes weigh 30/30,
    # 30/31, ..., 30/41 (each counts in the share): 10.24 >= 10 at the twelfth, step 41 (9.46 at the 11th)
    d = Debouncer(DecisionSettings(window=20, raise_count=5, clear_count=10))
    out = feed(d, [BAD] * 30 + [GOOD] * 100)
    assert [(i, t) for i, t in enumerate(out) if t] == [(4, Transition.RAISE), (41, Transition.CLEAR)]


def reference_transitions(decision, passes):
    """The decision rule written out over the whole sequence of judged steps (one condition), by index.

    Raise at step i when, counting only steps after the last clear, at least
    raise_count of the last window steps failed; a failure while raised at
    which that holds again confirms the fault.  A pass at j weighs the share
    of failures (after the last clear) among the steps from the raise
    window's first to j - 1; clear when the passes after the last confirming
    failure weigh clear_count.
    """
    out, active, since, confirmed, raised = [], False, 0, 0, 0  # since: the first step that counts
    for i, passed in enumerate(passes):
        counted = passes[max(since, i - decision.window + 1): i + 1]
        holds = counted.count(False) >= decision.raise_count
        if not active:
            if holds:
                out.append((i, Transition.RAISE))
                active, raised, confirmed = True, i, i
        else:
            if not passed and holds:
                confirmed = i
            first = max(raised - decision.window + 1, 0)
            evidence = 0.0
            for j in range(confirmed + 1, i + 1):
                if passes[j]:
                    evidence += sum(1 for k in range(first, j) if not passes[k] and k >= since) / (j - first)
            if evidence >= decision.clear_count:
                out.append((i, Transition.CLEAR))
                active, since = False, i + 1
    return out


@st.composite
def settings_and_sequence(draw):
    window = draw(st.integers(1, 40))
    decision = DecisionSettings(window=window, raise_count=draw(st.integers(1, window)),
                                clear_count=draw(st.integers(1, 60)))
    # runs of failures and passes, so that raises and clears both happen often
    runs = draw(st.lists(st.tuples(st.booleans(), st.integers(1, 70)), max_size=12))
    return decision, [passed for passed, length in runs for _ in range(length)]


@settings(max_examples=400, deadline=None)
@given(settings_and_sequence())
def test_every_setting_decides_by_the_rule_and_raises_only_on_failures_after_the_last_clear(case):
    decision, passes = case
    d = Debouncer(decision)
    out = [(i, t) for i, t in enumerate(feed(d, [GOOD if p else BAD for p in passes])) if t]
    assert out == reference_transitions(decision, passes)
    last_clear = -1
    for i, transition in out:
        if transition is Transition.RAISE:
            failures_since_clear = passes[last_clear + 1: i + 1].count(False)
            assert failures_since_clear >= decision.raise_count
        else:
            last_clear = i


RAMP, CRUISE = 1, 2  # two conditions, as a detector names them (bits)


def test_a_fault_seen_in_ramps_clears_only_on_passing_ramps():
    d = Debouncer(DecisionSettings(window=4, raise_count=2, clear_count=3))
    bad_ramp, good_ramp, good_cruise = Judgement(False, 0.0, "", RAMP), Judgement(True, 0.0, "", RAMP), \
        Judgement(True, 0.0, "", CRUISE)
    assert feed(d, [bad_ramp, bad_ramp]) == [None, Transition.RAISE]
    # a cruise passes, a thousand steps long: no evidence, the fault stays; nor does it break a run of ramps
    assert feed(d, [good_cruise] * 1000) == [None] * 1000
    # the next move fails again: two failures in the window confirm the fault, the count starts afresh;
    # the ramps' steps so far: F F, P P F F, 4 of 6 failed
    assert feed(d, [good_ramp, good_ramp, bad_ramp, bad_ramp]) == [None] * 4
    # the passing ramps weigh 4/6, 4/7, then 4/8, 4/9, 4/10, 4/11 (each counts in the share, the cruise's
    # in its own, which never failed): 2.95 < 3; the seventh, 4/12, clears
    assert feed(d, [good_ramp, good_cruise, good_ramp, good_cruise]) == [None] * 4
    assert feed(d, [good_ramp] * 4) == [None] * 4
    assert feed(d, [good_ramp]) == [Transition.CLEAR]


def test_a_pass_not_judged_afresh_is_no_evidence_and_shows_the_fault_in_its_share():
    # a residual window that fits again while the estimator holds a jam's torque as a load
    d = Debouncer(DecisionSettings(window=4, raise_count=2, clear_count=3))
    bad, absorbed, good = Judgement(False, 0.0, "", CRUISE), Judgement(True, 0.0, "after a failure", CRUISE, False), \
        Judgement(True, 0.0, "", CRUISE)
    assert feed(d, [bad, bad]) == [None, Transition.RAISE]
    assert feed(d, [absorbed] * 1000) == [None] * 1000  # no evidence, however many
    # the share of failures: 2 + 1000 absorbed of 1002 steps; the passes afresh weigh 1002/1002, 1002/1003,
    # 1002/1004 (each counts in the share after it is weighed): 2.998 < 3, and the fourth clears
    assert feed(d, [good] * 4) == [None, None, None, Transition.CLEAR]
    # had the absorbed passes counted as passes in the share (2 of 1002 failed), three passes would weigh
    # 0.006 and the fault would clear only after some 3,000 of them


def test_a_fault_seen_in_one_condition_stays_raised_through_passes_in_another_and_clears_where_it_shows():
    # issue 12 item 5: a fault at the feed speed (FEED) that a rapid (RAPID) and the ramps between
    # (RAMP) do not show; a window of 10, 5 to raise, 20 to clear
    d = Debouncer(DecisionSettings(window=10, raise_count=5, clear_count=20))
    FEED, RAPID = 4, 8
    feed_fails, feed_passes = Judgement(False, 0.0, "", FEED), Judgement(True, 0.0, "", FEED)
    move = [Judgement(True, 0.0, "", RAMP)] * 30 + [Judgement(True, 0.0, "", RAPID)] * 500 \
        + [Judgement(True, 0.0, "", RAMP)] * 30
    # at the feed the fault fails one step in two: F P F P ... for 100 steps
    at_feed = [feed_fails, feed_passes] * 50
    out = feed(d, at_feed)
    assert out.index(Transition.RAISE) == 8 and out.count(Transition.RAISE) == 1  # the fifth failure
    for _ in range(20):  # twenty cycles of a move and the feed, the fault still there: raised throughout
        assert feed(d, move + at_feed) == [None] * (len(move) + len(at_feed))
    assert d.active
    # the moves' 560 passes a cycle weighed nothing.  The feed's share: its 21 x 100 steps, 1050 failed,
    # the last a pass after the last confirming failure (the 50th of the 21st feed), which weighed
    # 1050/2099.  The fault gone, the feed passes, each weighing 1050/(2100 + k) for the k-th before it:
    # 40 of them and that one weigh 20.3 >= 20 (39: 19.8)
    assert feed(d, move) == [None] * len(move)
    out = feed(d, [feed_passes] * 40)
    assert out == [None] * 39 + [Transition.CLEAR]


def test_a_failure_while_active_adds_its_condition_and_a_pass_of_condition_0_is_no_evidence():
    d = Debouncer(DecisionSettings(window=2, raise_count=1, clear_count=2))
    good_cruise, nothing = Judgement(True, 0.0, "", CRUISE), Judgement(True, 0.0, "", 0)
    assert feed(d, [Judgement(False, 0.0, "", RAMP), Judgement(False, 0.0, "", CRUISE)]) == [Transition.RAISE, None]
    assert feed(d, [nothing] * 50) == [None] * 50  # neither evidence nor counted in a share
    # the cruise held 1 step, failed 1: the passes weigh 1/1, 1/2, 1/3, 1/4: 2.08 >= 2 at the fourth
    assert feed(d, [good_cruise] * 4) == [None] * 3 + [Transition.CLEAR]


def test_a_fault_carried_over_without_a_failure_clears_on_any_pass_but_one_of_condition_0():
    d = Debouncer(DecisionSettings(window=2, raise_count=1, clear_count=2))
    d.active = True  # as DriveDiagnosis.carry_over sets it
    assert feed(d, [Judgement(True, 0.0, "", 0), Judgement(True, 0.0, "", CRUISE),
                    Judgement(True, 0.0, "", ANY_CONDITION)]) == [None, None, Transition.CLEAR]


def test_the_plans_condition_by_hand():
    # Isermann's motor: kM I_max / J = 0.33 * 8 / 1.92e-3 = 1375 rad/s^2; 5 % of it over T = 1 ms is a
    # change of 0.06875 rad/s per step; the octaves of the nominal 150 rad/s down to omega_min = 8:
    # from 75, 37.5, 18.75, 9.375 and 8 rad/s, and below 8 (at rest): six bands; two directions times three
    # motions times six bands, 36 bits: ((direction * 3) + motion) * 6 + band
    c = PlanConditions(make_profile())
    assert c.steady_change == 0.06875 and c.edges == [75.0, 37.5, 18.75, 9.375, 8.0]
    assert c.bands == 6 and c.count == 36
    assert c.of(10.0, 10.06) == 1 << 3  # forwards, steady, 9.375 to 18.75
    assert c.of(8.5, 8.5) == 1 << 4  # forwards, steady, 8 to 9.375
    assert c.of(0.0, 0.0) == 1 << 5  # steady, at rest
    assert c.of(80.0, 80.07) == 1 << 6  # forwards, speeding up, at or above 75
    assert c.of(-80.0, -80.07) == 1 << (4 * 6)  # |omega*| rises: backwards (3 + 1) speeding up, band 0
    assert c.of(10.0, 9.93) == 1 << (2 * 6 + 3)  # forwards, slowing down, 9.375 to 18.75
    assert c.of(-10.0, -10.0) == 1 << (3 * 6 + 3)  # backwards, steady, 9.375 to 18.75
    assert c.of(math.nan, 100.0) == 1 << 0  # a plan not known before: steady
    assert c.of(0.0, math.nan) == 1 << 5  # a plan not known: forwards, steady, at rest
