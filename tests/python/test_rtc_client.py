"""Real-time chunking from the Python client: the `rtc` option (typed,
checked before anything is sent, errors naming rtc.<field>), RtcDiagnostics
on ActResult, and RealTimeChunkExecutor against the real gcvla_server,
deterministic and in real time, over unary calls and a stream, and across
a replica killed mid-episode (retries and round_robin failover, as every
other step)."""

import numpy as np
import pytest

from gcvla_client import (InvalidArgument, PolicyClient, RealTimeChunkExecutor,
                          RetryPolicy, RtcDiagnostics, RtcOptions)
from gcvla_client._stubs import policy_pb2 as pb
from gcvla_testing.observations import observation

H = 10  # the tiny package's action horizon


@pytest.fixture(scope="module")
def client(server):
    with PolicyClient(server.address, timeout=60) as c:
        yield c


class Recording:
    """An Episode that keeps every ActResult its act() returned."""

    def __init__(self, episode):
        self.episode = episode
        self.results = []

    def act(self, *args, **kwargs):
        result = self.episode.act(*args, **kwargs)
        self.results.append(result)
        return result

    def reset(self, episode_id=None):
        self.episode.reset(episode_id)

    def close(self):
        self.episode.close()


def test_rtc_option_goes_on_the_wire_as_given(client):
    images, state = observation(1)
    for rtc in (RtcOptions("guided_hard", 5, 2, 4.0),
                {"mode": "guided_hard", "executed_steps": 5,
                 "delay_steps": 2, "max_guidance_weight": 4.0}):
        request = client.build_request("e", images, state, rtc=rtc)
        assert request.options.rtc == pb.RtcOptions(
            mode=pb.RTC_MODE_GUIDED_HARD, executed_steps=5, delay_steps=2,
            max_guidance_weight=4.0)
    assert not client.build_request("e", images, state).options.HasField(
        "rtc")


@pytest.mark.parametrize("rtc,error,message", [
    ({"mode": "soft"}, ValueError,
     "rtc.mode='soft'; use one of ['guided', 'guided_hard', 'off', "
     "'prefix']"),
    ({"mode": "guided", "executed_steps": 2, "delay_steps": 3}, ValueError,
     "rtc.delay_steps=3 is more than rtc.executed_steps=2"),
    ({"executed_steps": -1}, ValueError, "rtc.executed_steps=-1 must be in"),
    ({"delay_steps": 1.5}, TypeError, "rtc.delay_steps=1.5 must be an "
     "integer"),
    ({"max_guidance_weight": float("inf")}, ValueError,
     "rtc.max_guidance_weight=inf must be finite and >= 0"),
    ({"beta": 1.0}, TypeError, "rtc: unknown field(s) ['beta']"),
    ("guided", TypeError, "rtc='guided': give an RtcOptions or a dict"),
])
def test_bad_rtc_options_raise_before_sending_naming_the_field(
        client, rtc, error, message):
    images, state = observation(1)
    with pytest.raises(error) as raised:
        client.episode(rtc=rtc)
    assert message in str(raised.value)
    with pytest.raises(error):
        client.build_request("e", images, state, rtc=rtc)


def test_what_only_the_server_knows_comes_back_naming_options_rtc(client):
    images, state = observation(2)
    ep = client.episode("rtc-client-h")
    ep.act(images, state)
    with pytest.raises(InvalidArgument) as raised:
        ep.act(images, state, rtc=RtcOptions("guided", 11, 0))
    assert "options.rtc.executed_steps: 11 is outside [0, 10]" in \
        raised.value.message
    assert ep.step == 1  # a refused step does not advance the episode


def test_rtc_diagnostics_are_on_the_result(client):
    images, state = observation(3)
    ep = client.episode("rtc-client-diag", gcrf_mode="off")
    first = ep.act(images, state, rtc=RtcOptions("guided", 3, 2))
    assert first.rtc == RtcDiagnostics()  # an episode's first step
    images, state = observation(4)
    second = ep.act(images, state, rtc=RtcOptions("guided", 3, 2, 5.0))
    r = second.rtc
    assert r.applied and (r.executed_steps, r.delay_steps) == (3, 2)
    assert r.guidance_weight_max == pytest.approx(5.0)
    prefix = np.abs(second.actions[:2] - first.actions[3:5]).max()
    assert r.prefix_max_abs_error == pytest.approx(prefix, abs=1e-6)
    overlap = np.sqrt(np.mean((second.actions[2:H - 3] -
                               first.actions[5:]) ** 2))
    assert r.overlap_rms_error == pytest.approx(overlap, abs=1e-6)


def _world(t):
    """The observation at tick t (a stand-in world)."""
    return observation(100 + t)


def _deterministic_run(client, stream, episode_id, ticks=14, d=2):
    episode = Recording(client.episode(episode_id, stream=stream,
                                       gcrf_mode="off"))
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="guided_hard",
                               delay_steps=d)
    actions = [ex.act(*_world(t)) for t in range(ticks)]
    ex.close()
    episode.close()
    return np.array(actions), episode.results, ex


@pytest.mark.parametrize("stream", [False, True], ids=["unary", "stream"])
def test_deterministic_executor_joins_chunks_at_the_delay(client, stream):
    actions, results, ex = _deterministic_run(client, stream,
                                              "rtc-client-det")
    assert len(results) == ex.replans == 3
    assert [r.step for r in results] == [0, 1, 2]
    assert not results[0].rtc.applied
    for old, new in zip(results, results[1:]):
        assert new.rtc.applied
        assert (new.rtc.executed_steps, new.rtc.delay_steps) == (5, 2)
        # The hard mask pulls the new chunk's rows 0, 1 onto the old rows
        # 5, 6 the robot ran meanwhile; the reported error is that gap.
        gap = np.abs(new.actions[:2] - old.actions[5:7]).max()
        assert new.rtc.prefix_max_abs_error == pytest.approx(gap, abs=1e-6)
    # Ticks 0-6 from chunk 1, 7-11 from chunk 2 (its rows 2-6), 12-13 from
    # chunk 3 (rows 2, 3).
    np.testing.assert_array_equal(actions[:7], results[0].actions[:7])
    np.testing.assert_array_equal(actions[7:12], results[1].actions[2:7])
    np.testing.assert_array_equal(actions[12:], results[2].actions[2:4])


def test_stream_and_unary_give_the_same_run(client):
    unary, _, _ = _deterministic_run(client, False, "rtc-client-same")
    streamed, _, _ = _deterministic_run(client, True, "rtc-client-same")
    np.testing.assert_array_equal(unary, streamed)


def test_real_time_executor_keeps_acting_while_requests_are_out(client):
    """A real control loop at 20 ms (no assertion on time: what the loop
    sent and switched to is checked against what the server answered)."""
    episode = Recording(client.episode("rtc-client-rt", gcrf_mode="off"))
    ex = RealTimeChunkExecutor(episode, 5, rtc_mode="guided", period_s=0.02)
    executed = []
    ex.run(lambda: _world(len(executed)), executed.append, ticks=40)
    # A request may still be out when the loop ends: close() waits for its
    # answer (recorded) but nothing executes it.
    outstanding = int(ex.in_flight is not None)
    ex.close()
    episode.close()
    assert len(executed) == 40
    results = episode.results
    assert len(results) >= 3 and ex.replans == len(results) - outstanding
    for r, d in zip(results[1:], ex.delays_used):
        s = r.rtc.executed_steps
        assert r.rtc.applied and s >= 5
        assert r.rtc.delay_steps == d <= min(s, H - s)
    # Every answer after the first was measured on arrival, warm-up
    # included; d from the third request on is the recent maximum.
    assert len(ex.delays_measured) == ex.replans - 1
    if len(results) >= 4:
        s = results[3].rtc.executed_steps
        assert ex.delays_used[2] == min(s, H - s, ex.delays_measured[1])


@pytest.mark.parametrize("stream", [False, True], ids=["unary", "stream"])
def test_executor_survives_a_replica_killed_mid_episode(start_replicas,
                                                        stream):
    replicas = start_replicas(2)
    with PolicyClient([r.address for r in replicas], timeout=60,
                      retry=RetryPolicy(max_attempts=8)) as c:
        episode = Recording(c.episode("rtc-client-failover", stream=stream,
                                      gcrf_mode="off"))
        ex = RealTimeChunkExecutor(episode, 5, rtc_mode="guided",
                                   delay_steps=1)
        for t in range(11):
            ex.act(*_world(t))
        # Kill the replica that answered last (a stream's own replica).
        served = [r.served("Act") + r.served("StreamActions")
                  for r in replicas]
        victim = replicas[int(np.argmax(served))]
        survivor = replicas[1 - int(np.argmax(served))]
        before = max(served) + min(served)
        victim.kill()
        for t in range(11, 27):
            ex.act(*_world(t))
        ex.close()
        episode.close()
    results = episode.results
    assert len(results) == 6 and [r.step for r in results] == list(range(6))
    assert all(r.rtc.applied for r in results[1:])
    # Requests 0-2 before the kill, 3-5 after it, all on the survivor (it
    # continues the episode: the replicas share the state key).
    assert before == 3
    assert survivor.served("Act") + survivor.served("StreamActions") == \
        min(served) + 3
