"""Reloads off the receive path, bounded in time, and a failure always said in one line (issue 14 item 5)."""

import threading

from dcdiag_daemon.errors import ProfileError
from dcdiag_daemon.reloader import Reloader, why


def wait_answer(reloader, now=0.0):
    for _ in range(1000):
        answer = reloader.poll(now)
        if answer is not None:
            return answer
        threading.Event().wait(0.005)
    raise AssertionError("no answer")


def test_a_reload_loads_in_its_own_thread_and_answers_once():
    loaded_in = []
    reloader = Reloader(lambda: loaded_in.append(threading.current_thread()) or "profiles")
    assert reloader.start(0.0)
    assert wait_answer(reloader) == ("profiles", None)
    assert loaded_in[0] is not threading.main_thread()
    assert reloader.poll(0.0) is None and not reloader.running


def test_a_load_that_hangs_fails_at_its_deadline_and_the_loop_goes_on():
    release = threading.Event()
    reloader = Reloader(release.wait, timeout=10.0)
    reloader.start(100.0)
    assert reloader.poll(109.9) is None  # returns at once while the loader hangs
    assert reloader.poll(110.0) == (None, "loading took longer than 10 s")
    assert reloader.start(110.0)  # another reload may start; the hung thread's answer is never used
    release.set()


def test_one_reload_at_a_time():
    release = threading.Event()
    reloader = Reloader(release.wait)
    assert reloader.start(0.0) and not reloader.start(0.0)
    release.set()
    wait_answer(reloader)


def test_a_failed_load_says_why_in_one_line():
    def bomb():
        raise RecursionError()  # what a deep enough YAML did, with no message

    reloader = Reloader(bomb)
    reloader.start(0.0)
    assert wait_answer(reloader) == (None, "RecursionError")
    assert why(ProfileError("/etc/dcdiag/x.yaml", "motor.J", "must be\na normal number")) == \
        "/etc/dcdiag/x.yaml: motor.J: must be; a normal number"
    assert why(KeyError("frames")) == "KeyError: 'frames'"
