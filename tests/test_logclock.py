"""The log clock: outliers counted and ignored, steps back absorbed, gaps kept (issue 14 item 3)."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from dcdiag_daemon.logclock import LogClock


def run(clock, stamps, clocks=None):
    """(time, frame index) of every frame, in the order they come out: judged at once or released.

    ``clocks``, if given, gets the clock's reading after each frame.
    """
    out = []
    for i, stamp in enumerate(stamps):
        t = clock.stamp(stamp, i)
        if t == t:
            out.append((t, i))
        out.extend(clock.ready)
        clock.ready.clear()
        if clocks is not None:
            clocks.append(clock.now)
    clock.release()
    out.extend(clock.ready)
    clock.ready.clear()
    return out


def ms(n, start=0.0):
    """n frames 1 ms apart."""
    return [start + k * 1e-3 for k in range(n)]


def test_steady_frames_keep_their_own_times():
    stamps = ms(50, 100.0)
    clock = LogClock()
    assert run(clock, stamps) == [(t, i) for i, t in enumerate(stamps)]
    assert (clock.outliers, clock.steps_back, clock.leaps_forward) == (0, 0, 0)


def test_one_frame_an_hour_ahead_is_an_outlier_at_the_clocks_time():
    stamps = ms(20, 100.0) + [3700.0] + ms(20, 100.020)
    clock = LogClock()
    out = run(clock, stamps)
    assert [i for _, i in out] == list(range(41))  # nothing lost, nothing out of order
    assert out[20] == (stamps[19], 20)  # the time of the frame before it
    assert clock.outliers == 1 and clock.now == stamps[-1]


def test_frames_without_a_time_are_outliers_too():
    stamps = ms(5, 10.0) + [math.inf, math.nan, -math.inf] + ms(5, 10.005)
    clock = LogClock()
    out = run(clock, stamps)
    assert [t for t, _ in out[5:8]] == [stamps[4]] * 3 and clock.outliers == 3


def test_a_frame_without_a_time_before_any_other_is_dropped_and_counted():
    clock = LogClock()
    assert math.isnan(clock.stamp(math.inf, "x")) and clock.outliers == 1 and not clock.ready


def test_a_step_back_of_the_recording_clock_is_absorbed():
    # 100 frames from 100 s, then the recorder's clock is set back 30 s and frames go on 1 ms apart
    stamps = ms(100, 100.0) + ms(100, 100.1 - 30.0)
    clock = LogClock()
    out = run(clock, stamps)
    times = [t for t, _ in out]
    assert [i for _, i in out] == list(range(200))
    assert all(b >= a for a, b in zip(times, times[1:]))  # the clock never goes back
    assert math.isclose(clock.offset, 30.0 - 1e-3, abs_tol=1e-9)  # frame 100 lands at the clock's 100.099
    assert math.isclose(times[-1], 100.099 + 99e-3, abs_tol=1e-9)
    assert (clock.steps_back, clock.outliers) == (1, 0)


def test_a_silent_stretch_is_time_that_passed():
    stamps = ms(50, 100.0) + ms(50, 110.0)  # the bus quiet for 10 s
    clock = LogClock()
    out = run(clock, stamps)
    assert out == [(t, i) for i, t in enumerate(stamps)]
    assert (clock.leaps_forward, clock.outliers, clock.offset) == (1, 0, 0.0)


def test_a_foreign_clock_interleaved_never_takes_over():
    stamps = []
    for k in range(100):
        stamps += [100.0 + k * 1e-3, 5000.0 + k * 1e-3]  # every other frame from a node with its own clock
    clock = LogClock()
    out = run(clock, stamps)
    assert clock.outliers == 100 and clock.leaps_forward == clock.steps_back == 0
    assert max(t for t, _ in out) == stamps[-2]


def test_a_leap_too_short_to_confirm_at_the_end_is_outliers():
    stamps = ms(30, 100.0) + ms(5, 4000.0)
    clock = LogClock()
    out = run(clock, stamps)
    assert clock.outliers == 5 and [t for t, _ in out[30:]] == [stamps[29]] * 5


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(99.0, 101.0)), max_size=80))
def test_every_frame_comes_out_once_in_order_at_a_finite_time_and_the_clock_never_goes_back(stamps):
    clocks = []
    out = run(LogClock(), stamps, clocks)
    first_timed = next((i for i, s in enumerate(stamps) if math.isfinite(s)), len(stamps))
    assert [i for _, i in out] == list(range(first_timed, len(stamps)))  # those before any time are dropped
    assert all(math.isfinite(t) for t, _ in out)
    known = [c for c in clocks if c == c]
    assert all(b >= a for a, b in zip(known, known[1:]))
