"""RealTimeChunkExecutor on a fake episode (gcvla_testing.fakes): when a
request starts, what it snapshots and sends, where the answer takes over,
the delay tracker, stalls, blending and the control loop's period. Time is
the test's FakeClock; a request in flight returns when the test answers
it (FakeEpisode(gated=True)); nothing sleeps and nothing is timed.

FakeEpisode's chunk c has rows [c * 100 + i] * 7: an action names its
chunk and row."""

import numpy as np
import pytest

from gcvla_client import (ActionChunkBroker, DelayTracker,
                          RealTimeChunkExecutor, RtcOptions)
from gcvla_client.realtime import blend_overlap
from gcvla_testing.fakes import FakeClock, FakeEpisode

IMAGES = {"head": np.zeros((2, 2, 3), np.uint8)}


def _ticks(executor, n, start=0):
    """n ticks with state [t] at tick t -> [(action id, switched)]."""
    out = []
    for t in range(start, start + n):
        a = executor.act(IMAGES, [float(t)])
        out.append((int(a[0]), executor.last_tick.switched))
    return out


def test_deterministic_delay_switches_at_d_to_the_aligned_row():
    episode = FakeEpisode()
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="guided", delay_steps=2,
                               max_guidance_weight=5.0)
    got = _ticks(ex, 13)
    # Request at next_index 5; the old chunk's rows 5, 6 run while it is
    # "in flight"; the new chunk takes over at its row 2 (aligned with old
    # row 7), and the next request starts at its row 5 again.
    assert [a for a, _ in got] == [100, 101, 102, 103, 104, 105, 106, 202,
                                   203, 204, 205, 206, 302]
    assert [t for t, (_, sw) in enumerate(got) if sw] == [7, 12]
    assert [c["rtc"] for c in episode.calls] == [
        None, RtcOptions("guided", 5, 2, 5.0), RtcOptions("guided", 5, 2,
                                                           5.0)]
    # Each request snapshots the observation of the tick it starts at.
    assert [float(c["state"][0]) for c in episode.calls] == [0.0, 5.0, 10.0]
    assert ex.delays_used == [2, 2] and ex.delays_measured == [2, 2]


def test_delay_zero_without_rtc_is_the_synchronous_broker():
    ex = RealTimeChunkExecutor(FakeEpisode(), 5, rtc_mode="off",
                               delay_steps=0)
    broker = ActionChunkBroker(FakeEpisode(), 5)
    executed = [a for a, _ in _ticks(ex, 17)]
    assert executed == [int(broker.act(IMAGES, [0.0])[0]) for _ in range(17)]
    assert executed[:7] == [100, 101, 102, 103, 104, 200, 201]
    assert ex.replans == broker.replans == 4


def test_delay_is_clamped_to_what_is_left_and_to_s():
    episode = FakeEpisode()
    ex = RealTimeChunkExecutor(episode, 7, rtc_mode="guided_hard",
                               delay_steps=4)
    _ticks(ex, 9)
    # s = 7, H - s = 3: d = 3, not 4.
    assert episode.calls[1]["rtc"] == RtcOptions("guided_hard", 7, 3)


def test_the_snapshot_is_a_copy_taken_at_the_request_tick():
    episode = FakeEpisode()
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="off", delay_steps=1)
    image = np.zeros((2, 2, 3), np.uint8)
    for t in range(6):
        ex.act({"head": image}, [float(t)])
    image[:] = 255  # the world renders over its buffer afterwards
    assert episode.calls[1]["images"]["head"].max() == 0


def test_blend_averages_the_overlap_with_the_old_chunk():
    old = np.zeros((10, 2), np.float32)
    new = np.ones((10, 2), np.float32)
    out = blend_overlap(old, new, s=5, k=2, new_weight=0.7)
    # New rows 2..4 overlap old rows 7..9; rows from H - s = 5 are new.
    np.testing.assert_allclose(out[2:5], 0.7)
    np.testing.assert_allclose(out[5:], 1.0)
    np.testing.assert_allclose(out[:2], 1.0)  # before k: never executed
    ex = RealTimeChunkExecutor(FakeEpisode(), 5, rtc_mode="off",
                               delay_steps=2, merge="blend")
    got = [float(ex.act(IMAGES, [0.0])[0]) for _ in range(10)]
    # At the switch: 0.7 * new row 2 (202) + 0.3 * old row 7 (107).
    assert got[7] == pytest.approx(0.7 * 202 + 0.3 * 107, abs=1e-3)
    assert got[9] == pytest.approx(0.7 * 204 + 0.3 * 109, abs=1e-3)


def test_delay_tracker_takes_the_recent_maximum_after_the_warm_up():
    tracker = DelayTracker(window=3, warmup_requests=1, initial_steps=1)
    assert tracker.estimate(5) == 1  # nothing measured yet
    tracker.record(9)  # the warm-up: left out
    assert tracker.estimate(5) == 1
    for steps in (3, 1, 2):
        tracker.record(steps)
    assert tracker.estimate(5) == 3
    tracker.record(1)  # the 3 falls out of the window of 3
    assert tracker.estimate(5) == 2
    assert tracker.estimate(1) == 1  # clamped to what is left


def test_real_time_switches_at_the_actions_executed_meanwhile():
    episode = FakeEpisode(gated=True)
    tracker = DelayTracker(window=4, warmup_requests=1, initial_steps=1)
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="guided",
                               tracker=tracker, clock=FakeClock())
    episode.answer()  # the first step waits for its chunk
    got = _ticks(ex, 8)  # the request started at tick 5 is still out
    assert [a for a, _ in got] == [100, 101, 102, 103, 104, 105, 106, 107]
    assert ex.in_flight is not None and not ex.in_flight.done()
    episode.answer()
    ex.in_flight.result(timeout=30)
    got = _ticks(ex, 4, start=8)
    # 3 actions (105, 106, 107) ran while it was out: new row 3 is next.
    assert got == [(203, True), (204, False), (205, False), (206, False)]
    episode.answer()
    ex.in_flight.result(timeout=30)
    # Request 3 started at tick 10 (row 5 of chunk 2); the 3 measured were
    # the warm-up, so it still asked for the initial d = 1. (Read once it
    # has returned: the fake records a call on the worker's thread.)
    assert [c["rtc"].delay_steps for c in episode.calls[1:]] == [1, 1]
    got = _ticks(ex, 4, start=12)
    assert got[0] == (302, True)  # 2 ran meanwhile (205, 206)
    episode.answer()
    ex.in_flight.result(timeout=30)
    # Request 4 at tick 15 asked for the 2 measured.
    assert episode.calls[3]["rtc"] == RtcOptions("guided", 5, 2)
    assert ex.delays_measured == [3, 2]
    assert float(episode.calls[1]["state"][0]) == 5.0


def test_a_stall_waits_for_the_answer_and_counts_the_time_stood():
    episode = FakeEpisode(gated=True)
    clock = FakeClock(wait_s=0.25)
    clock.on_wait = episode.answer
    tracker = DelayTracker(warmup_requests=0)
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="off", tracker=tracker,
                               period_s=0.1, clock=clock)
    episode.answer()
    got = _ticks(ex, 11)
    # Rows 5..9 of chunk 1 ran while the answer was out; at tick 10 the
    # chunk is used up: the tick waits, then takes new row 5 (the robot
    # stood still while it waited).
    assert [a for a, _ in got][4:] == [104, 105, 106, 107, 108, 109, 205]
    assert ex.stalls == 1 and ex.last_tick.stalled and ex.last_tick.switched
    # 5 executed + ceil(0.25 / 0.1) = 3 stood: the next d is min(8, s, H-s).
    assert ex.delays_measured == [8]
    assert tracker.estimate(5) == 5


def test_run_keeps_the_period_and_restarts_the_schedule_after_an_overrun():
    clock = FakeClock()
    ex = RealTimeChunkExecutor(FakeEpisode(), 5, rtc_mode="off",
                               delay_steps=1, period_s=0.1, clock=clock)
    executed = []

    def observe():
        if len(executed) == 3:
            clock.t += 0.25  # a slow camera at tick 3
        return IMAGES, [0.0]

    ticks = ex.run(observe, lambda a: executed.append(int(a[0])) or
                   len(executed) == 8, ticks=20)
    assert ticks == 8 and len(executed) == 8
    # Slots 0, 0.1, 0.2, 0.3; tick 3 ends at 0.55 > 0.4: the next starts
    # at once (0.55) and the schedule continues from there.
    np.testing.assert_allclose(clock.sleeps, [0.0, 0.1, 0.2, 0.3, 0.55,
                                              0.65, 0.75, 0.85])
    assert ex.overruns == 1


def test_options_reach_each_request_and_reset_starts_over():
    episode = FakeEpisode()
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="guided", delay_steps=1)
    for t in range(6):
        ex.act(IMAGES, [float(t)], gcrf_mode="off")
    assert [c["options"] for c in episode.calls] == [{"gcrf_mode": "off"}] * 2
    ex.reset()
    assert episode.resets == 1 and ex.replans == 0
    assert int(ex.act(IMAGES, [0.0])[0]) == 100
    assert episode.calls[0]["rtc"] is None  # a new episode's first step


@pytest.mark.parametrize("kwargs,error,message", [
    ({"min_executed_steps": 0}, ValueError, "min_executed_steps=0"),
    ({"rtc_mode": "soft"}, ValueError, "rtc_mode='soft'; use one of"),
    ({"max_guidance_weight": -1.0}, ValueError,
     "rtc.max_guidance_weight=-1.0 must be finite and >= 0"),
    ({"merge": "average"}, ValueError, "merge='average'"),
    ({"delay_steps": -1}, ValueError, "delay_steps=-1"),
    ({"blend_new_weight": 1.5}, ValueError, "blend_new_weight=1.5"),
    ({"period_s": 0.0}, ValueError, "period_s=0.0 must be > 0"),
])
def test_bad_arguments_name_the_value(kwargs, error, message):
    args = {"min_executed_steps": 5, **kwargs}
    with pytest.raises(error, match=message.replace("(", r"\(")
                       .replace(")", r"\)")):
        RealTimeChunkExecutor(FakeEpisode(), **args)


def test_rtc_in_the_options_and_a_horizon_too_short_are_refused():
    ex = RealTimeChunkExecutor(FakeEpisode(), 5, delay_steps=1)
    with pytest.raises(TypeError, match="rtc is the executor's"):
        ex.act(IMAGES, [0.0], rtc=RtcOptions("guided", 5, 1))
    short = RealTimeChunkExecutor(FakeEpisode(horizon=4), 5, delay_steps=1)
    with pytest.raises(ValueError, match="min_executed_steps=5 is more than "
                       "the action horizon 4"):
        short.act(IMAGES, [0.0])
    with pytest.raises(ValueError, match="run\\(\\) needs period_s"):
        ex.run(lambda: (IMAGES, [0.0]), lambda a: False, 3)


class _FailingOnce(FakeEpisode):
    """Its second call fails as a server error would."""

    def act(self, images, state, instruction=None, rtc=None, **options):
        result = super().act(images, state, instruction, rtc, **options)
        if len(self.calls) == 2:
            raise RuntimeError("Unavailable: replica gone")
        return result


def test_a_failed_request_raises_on_arrival_and_the_next_tick_retries():
    episode = _FailingOnce()
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="guided",
                               clock=FakeClock())
    _ticks(ex, 6)  # the request of tick 5 is out (and fails)
    failing = ex.in_flight
    assert failing is not None
    failing.exception(timeout=30)
    with pytest.raises(RuntimeError, match="replica gone"):
        ex.act(IMAGES, [6.0])  # this tick hands out nothing
    # The old chunk goes on; tick 7 starts a new request from its row 6.
    assert int(ex.act(IMAGES, [7.0])[0]) == 106
    ex.in_flight.result(timeout=30)
    assert episode.calls[2]["rtc"] == RtcOptions("guided", 6, 0)
    assert int(ex.act(IMAGES, [8.0])[0]) == 301  # 1 ran meanwhile
