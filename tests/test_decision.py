"""Debounce and hysteresis of decisions."""

import math

from dcdiag_daemon.core.decision import Debouncer, FaultKind, Judgement, Transition
from dcdiag_daemon.core.profile import DecisionSettings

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
    # drives/dcdiag.dbc: VAL_ 254 Fault 0 "cleared" 1 "unidentifiable" ... 5 "bus"
    assert [(k.value, k.label) for k in FaultKind] == [
        (0, "cleared"), (1, "unidentifiable"), (2, "measuring_system"),
        (3, "limit_exceeded"), (4, "no_data"), (5, "bus")]
