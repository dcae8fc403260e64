"""Debounce and hysteresis of decisions."""

import math

import cantools
from hypothesis import given, settings
from hypothesis import strategies as st

from dcdiag_daemon.core.decision import Debouncer, FaultKind, Judgement, Transition
from dcdiag_daemon.core.profile import DecisionSettings

from .conftest import DRIVES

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


def test_clears_only_after_a_run_of_good_steps():
    d = Debouncer(DecisionSettings(window=2, raise_count=2, clear_count=3))
    assert feed(d, [BAD, BAD]) == [None, Transition.RAISE]
    # a failure inside the run restarts it
    assert feed(d, [GOOD, GOOD, BAD, GOOD, GOOD]) == [None] * 5
    assert feed(d, [GOOD]) == [Transition.CLEAR]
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
    # Before the fix: raise (step 4), clear (39), raise (40), clear (50).
    d = Debouncer(DecisionSettings(window=20, raise_count=5, clear_count=10))
    out = feed(d, [BAD] * 30 + [GOOD] * 100)
    assert [(i, t) for i, t in enumerate(out) if t] == [(4, Transition.RAISE), (39, Transition.CLEAR)]


def reference_transitions(decision, passes):
    """The decision rule written out over the whole sequence of judged steps, by index.

    Raise at step i when, counting only steps after the last clear, at least
    raise_count of the last window steps failed; clear when the last
    clear_count steps, all after the raise, passed.
    """
    out, active, since = [], False, 0  # since: the first step that counts (after the last clear / raise)
    for i, passed in enumerate(passes):
        if not active:
            counted = passes[max(since, i - decision.window + 1): i + 1]
            if counted.count(False) >= decision.raise_count:
                out.append((i, Transition.RAISE))
                active, since = True, i + 1
        else:
            run = passes[since: i + 1]
            if len(run) >= decision.clear_count and all(run[-decision.clear_count:]):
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
