"""wait_for: the tests' one way to wait for something the server does
(a metric, a gauge, a log line they do not race): poll a condition, with a
generous deadline only as a hang guard."""

import time

HANG_S = 120.0


def wait_for(condition, what, timeout_s=HANG_S):
    """Polls condition() until it holds; AssertionError naming `what` if
    it has not within timeout_s (a hang guard, not a timing claim)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what}: not within {timeout_s} s"
        time.sleep(0.02)  # the poll interval, not a timed wait
