"""Episodes survive a replica that dies or drains: replicas sharing one
--state_key_file behind nginx (deploy/nginx/gcvla-grpc.conf) or behind the
client's own round_robin (a list of addresses), while one of them is killed
with SIGKILL or stopped with SIGTERM under load.

Every scenario runs the same EPISODES open-loop episodes of STEPS steps,
each in its own thread (observations a function of episode and step only),
and checks them against a reference run on one replica: every episode
finished, its result.step went 0, 1, ..., STEPS - 1 (no step lost or
repeated), and its actions equal the reference's to 1e-4 (the batches
differ, and with them the float rounding). The statuses that a cut-off call
gets, directly and through nginx, are pinned down with the client's retry
turned off.

The replicas batch with a fixed delay, so requests wait in their queues,
and each disruption waits until the victim reports a request in flight
(gcvla_in_flight_requests): it cuts calls off instead of finding the
replica idle. Nothing here asserts a duration."""

import threading
import time

import numpy as np
import pytest

import gcvla_client
from gcvla_client import PolicyClient, RetryPolicy
from gcvla_testing.fakes import FakeRpcError
from gcvla_testing.fixtures import record_note

EPISODES = 16
STEPS = 30
DISRUPT_AFTER = EPISODES * STEPS // 3
TOLERANCE = 1e-4
CALL_TIMEOUT_S = 120.0
VIEWS = ("head", "wrist_left")
# Queued requests wait up to 20 ms for company: a killed or drained replica
# has calls in flight.
QUEUED = ("--batching=fixed_delay", "--max_queue_delay_us=20000")
# Behind nginx a draining replica keeps getting about a third of the calls
# for its whole grace period and answers them UNAVAILABLE; each retry goes
# to the next replica nginx picks, which may be the draining one again, so
# a client there needs more attempts than the default 5. Short backoffs:
# the next try goes elsewhere.
RETRY = RetryPolicy(max_attempts=30, initial_backoff_s=0.02,
                    max_backoff_s=0.25)
NO_RETRY = RetryPolicy(max_attempts=1)


def episode_observation(info, episode, step):
    """Open loop: the observation depends on (episode, step) only."""
    rng = np.random.RandomState(1000 * episode + step)
    size = info.image_size
    images = {view: rng.randint(0, 256, (size, size, 3)).astype(np.uint8)
              for view in VIEWS}
    state = rng.normal(size=info.state_dim).astype(np.float32)
    return images, state


class EpisodeRun:
    """EPISODES episodes, one thread each, over one PolicyClient; episodes
    in `streamed` go over StreamActions. `disrupt` runs once, on this
    thread, when DISRUPT_AFTER steps are done."""

    def __init__(self, address, streamed=(), disrupt=None, retry=RETRY):
        self.results = [[] for _ in range(EPISODES)]  # (step, actions)
        self.attempts = [[] for _ in range(EPISODES)]
        self.errors = {}
        self._done = 0
        self._lock = threading.Lock()
        self._reached = threading.Event()
        with PolicyClient(address, timeout=CALL_TIMEOUT_S,
                          retry=retry) as client:
            info = client.model_info()
            threads = [threading.Thread(target=self._episode,
                                        args=(client, info, i, i in streamed),
                                        daemon=True)
                       for i in range(EPISODES)]
            for thread in threads:
                thread.start()
            if disrupt is not None:
                self._reached.wait(timeout=600)
                disrupt()
            for thread in threads:
                thread.join(timeout=600)
            assert not any(t.is_alive() for t in threads), "episodes hang"

    def _episode(self, client, info, i, stream):
        try:
            with client.episode(f"failover-{i}", stream=stream,
                                instruction="stack the cups") as ep:
                for step in range(STEPS):
                    images, state = episode_observation(info, i, step)
                    r = ep.act(images, state)
                    self.results[i].append((r.step, r.raw_actions))
                    self.attempts[i].append(r.attempts)
                    with self._lock:
                        self._done += 1
                        if self._done >= DISRUPT_AFTER:
                            self._reached.set()
        except Exception as e:  # any failure fails the test, in check()
            self.errors[i] = e
            self._reached.set()

    @property
    def retried_calls(self):
        return sum(a > 1 for steps in self.attempts for a in steps)

    @property
    def max_attempts(self):
        return max(a for steps in self.attempts for a in steps)

    def check(self, reference):
        """No error, every step once and in order, the reference's
        actions."""
        assert not self.errors, {i: repr(e) for i, e in self.errors.items()}
        for i, results in enumerate(self.results):
            steps = [step for step, _ in results]
            assert steps == list(range(STEPS)), (i, steps)
            actions = np.stack([a for _, a in results])
            np.testing.assert_allclose(actions, reference[i], atol=TOLERANCE,
                                       rtol=0, err_msg=f"episode {i}")


def served(server):
    return server.served("Act") + server.served("StreamActions")


def wait_for_in_flight(server, timeout_s=60.0):
    """Whether the server reported a request in flight within timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if server.metric("gcvla_in_flight_requests") >= 1:
            return True
        time.sleep(0.002)
    return False


@pytest.fixture(scope="module")
def reference(start_replicas):
    """Every episode's actions, run unary on one replica."""
    (replica,) = start_replicas(1, *QUEUED)
    run = EpisodeRun(replica.address)
    replica.stop()
    assert not run.errors, run.errors
    for results in run.results:
        assert [step for step, _ in results] == list(range(STEPS))
    return [np.stack([a for _, a in results]) for results in run.results]


def kill_when_busy(victim, notes):
    def disrupt():
        notes["in_flight"] = wait_for_in_flight(victim)
        victim.kill()
        notes["served"] = served(victim)
    return disrupt


@pytest.mark.parametrize("streamed", ["unary", "half_streamed"])
def test_sigkill_behind_nginx(start_replicas, start_nginx, reference,
                              streamed):
    """Scenario A: 3 replicas behind nginx, one SIGKILLed a third of the
    way through. Unary calls it held come back as HTTP 502 (UNAVAILABLE),
    streams whose first answer went out as an RST_STREAM (INTERNAL); the
    client retries both and nginx sends the retry elsewhere."""
    replicas = start_replicas(3, *QUEUED)
    proxy = start_nginx([r.address for r in replicas])
    victim, notes = replicas[0], {}
    streams = set(range(1, EPISODES, 2)) if streamed != "unary" else set()
    run = EpisodeRun(proxy.address, streams, kill_when_busy(victim, notes))
    run.check(reference)
    assert notes["in_flight"], "the victim never had a call in flight"
    assert notes["served"] > 0, "the victim served nothing before it died"
    others = [served(r) for r in replicas[1:]]
    log = proxy.log()
    cut = (log.count("prematurely closed connection while reading "
                     "response header"),
           log.count("prematurely closed connection while reading upstream"))
    record_note(f"failover A ({streamed}, nginx, SIGKILL): victim served "
                f"{notes['served']}, others {others}; nginx cut off {cut[0]} "
                f"calls before and {cut[1]} streams after their first "
                f"answer; {run.retried_calls} calls retried, at most "
                f"{run.max_attempts} attempts")
    proxy.stop()
    for replica in replicas:
        replica.stop()


def test_sigkill_with_client_side_balancing(start_replicas, reference):
    """Scenario B: the client balances over a list of 3 replicas itself,
    half the episodes unary, half over streams; one replica SIGKILLed. Its
    calls and streams end UNAVAILABLE and are retried on the others."""
    replicas = start_replicas(3, *QUEUED)
    victim, notes = replicas[0], {}
    run = EpisodeRun([r.address for r in replicas],
                     set(range(1, EPISODES, 2)),
                     kill_when_busy(victim, notes))
    run.check(reference)
    assert notes["in_flight"], "the victim never had a call in flight"
    assert notes["served"] > 0, "the victim served nothing before it died"
    others = [served(r) for r in replicas[1:]]
    assert all(others), others
    record_note(f"failover B (half streamed, client round_robin, SIGKILL): "
                f"victim served {notes['served']}, others {others}; "
                f"{run.retried_calls} calls retried, at most "
                f"{run.max_attempts} attempts")
    for replica in replicas:
        replica.stop()


@pytest.mark.parametrize("balancer", ["nginx", "client"])
def test_rolling_update(start_replicas, start_nginx, reference, balancer):
    """Scenario C: under load, one of 3 replicas gets SIGTERM (it drains:
    NOT_SERVING, in-flight calls answered, late ones UNAVAILABLE), exits 0,
    and a replacement starts on its address. No client sees an error."""
    flags = (*QUEUED, "--grace_period_s", "3")
    replicas = start_replicas(3, *flags)
    proxy = (start_nginx([r.address for r in replicas])
             if balancer == "nginx" else None)
    victim, notes = replicas[0], {}

    def update():
        notes["in_flight"] = wait_for_in_flight(victim)
        victim.terminate()
        notes["rc"] = victim.wait(timeout_s=120)
        notes["served"] = served(victim)
        # The same address, as a restarted pod or systemd unit gets it.
        (notes["replacement"],) = start_replicas(1, *flags, "--listen",
                                                 victim.address)

    run = EpisodeRun(proxy.address if proxy else
                     [r.address for r in replicas],
                     set(range(1, EPISODES, 2)), update)
    run.check(reference)
    assert notes["rc"] == 0, victim.log()
    assert notes["in_flight"], "the victim never had a call in flight"
    assert notes["served"] > 0, "the victim served nothing before SIGTERM"
    assert "draining" in victim.log()
    refused = victim.log().count("server is draining")
    # The replacement joins the rotation (nginx: once fail_timeout is over).
    replacement = notes["replacement"]
    with PolicyClient(proxy.address if proxy else
                      [r.address for r in replicas],
                      timeout=CALL_TIMEOUT_S, retry=RETRY) as client:
        images, state = episode_observation(client.model_info(), 0, 0)
        deadline = time.monotonic() + 120
        while served(replacement) == 0 and time.monotonic() < deadline:
            client.act("after-update", images, state)
            time.sleep(0.01)
    assert served(replacement) > 0, "the replacement never got a call"
    record_note(f"failover C (half streamed, {balancer}, SIGTERM): victim "
                f"served {notes['served']}, answered {refused} late calls "
                f"UNAVAILABLE (logged), exit {notes['rc']}; "
                f"{run.retried_calls} calls retried, at most "
                f"{run.max_attempts} attempts")
    if proxy:
        proxy.stop()
    for replica in replicas + [replacement]:
        replica.stop()


# One request waits a whole second in the queue: it is in flight when the
# replica dies.
SLOW = ("--batching=fixed_delay", "--max_queue_delay_us=1000000",
        "--max_batch_size=16")


def cut_off_status(start_replicas, start_nginx, via_nginx, stream):
    """The error a call gets, without retries, when its only replica is
    SIGKILLed while the call waits in its queue (a stream: its second
    step, after one answer went out)."""
    (replica,) = start_replicas(1, *SLOW)
    proxy = start_nginx([replica.address]) if via_nginx else None
    address = proxy.address if proxy else replica.address
    outcome = {}
    with PolicyClient(address, timeout=60, retry=NO_RETRY) as client:
        info = client.model_info()
        images, state = episode_observation(info, 0, 0)
        ep = client.episode("cut-off", stream=stream)
        if stream:
            ep.act(images, state)

        def call():
            try:
                ep.act(images, state)
            except gcvla_client.GcvlaError as e:
                outcome["error"] = e

        caller = threading.Thread(target=call, daemon=True)
        caller.start()
        assert wait_for_in_flight(replica)
        replica.kill()
        caller.join(timeout=60)
        ep.close()
    if proxy:
        proxy.stop()
    return outcome.get("error")


@pytest.mark.parametrize("via_nginx", [False, True], ids=["direct", "nginx"])
def test_statuses_of_a_call_cut_off_by_sigkill(start_replicas, start_nginx,
                                              via_nginx):
    """What the retry has to recognize: directly, UNAVAILABLE for unary
    calls and streams; through nginx, UNAVAILABLE (HTTP 502) for a unary
    call, and INTERNAL "Received RST_STREAM with error code 2" for a
    stream whose first answer went out, which the client retries as a
    transport reset (never a server's own INTERNAL answer)."""
    unary = cut_off_status(start_replicas, start_nginx, via_nginx, False)
    stream = cut_off_status(start_replicas, start_nginx, via_nginx, True)
    where = "nginx" if via_nginx else "direct"
    record_note(f"SIGKILL mid-call, {where}: unary {unary}; stream {stream}")
    assert isinstance(unary, gcvla_client.Unavailable), repr(unary)
    if via_nginx:
        assert unary.message == "Received http2 header with status: 502"
        assert isinstance(stream, gcvla_client.Internal), repr(stream)
        assert stream.message == "Received RST_STREAM with error code 2"
    else:
        assert isinstance(stream, gcvla_client.Unavailable), repr(stream)


@pytest.mark.parametrize("via_nginx", [False, True], ids=["direct", "nginx"])
def test_statuses_of_calls_that_meet_a_drain(start_replicas, start_nginx,
                                             via_nginx):
    """What a client sees, retries off, while it keeps calling a replica
    that drains (SIGTERM) and exits, as nginx keeps sending a draining
    replica its share: every refused call is UNAVAILABLE, or CANCELLED
    "CANCELLED" (gRPC's status for a call that reached the server after
    its Shutdown began and never ran, grpc/grpc#41785), and the client
    retries each of them."""
    (replica,) = start_replicas(1, *QUEUED, "--grace_period_s", "1")
    proxy = start_nginx([replica.address]) if via_nginx else None
    stop = threading.Event()
    refused = []
    with PolicyClient(proxy.address if proxy else replica.address,
                      timeout=30, retry=NO_RETRY) as client:
        images, state = episode_observation(client.model_info(), 0, 0)

        def call(c):
            while not stop.is_set():
                try:
                    client.act(f"drain-{c}", images, state)
                except gcvla_client.GcvlaError as e:
                    refused.append(e)

        callers = [threading.Thread(target=call, args=(c,), daemon=True)
                   for c in range(8)]
        for t in callers:
            t.start()
        assert wait_for_in_flight(replica)
        replica.terminate()
        assert replica.wait(timeout_s=60) == 0, replica.log()
        time.sleep(0.3)  # calls after the exit: refused at connect
        stop.set()
        for t in callers:
            t.join(timeout=60)
    seen = sorted({(e.code.name, e.message) for e in refused})
    where = "nginx" if via_nginx else "direct"
    record_note(f"drain, {where}, 8 callers, retries off: {len(refused)} "
                f"refused: {seen}")
    assert refused, "no call met the drain"
    for e in refused:
        assert gcvla_client.errors.is_retryable(
            FakeRpcError(e.code, e.message)), str(e)
    if proxy:
        proxy.stop()
