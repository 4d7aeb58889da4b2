"""gcvla_client against a live gcvla_server (the embedded tiny model):
the numpy API, every option, episodes and streams, error mapping with the
server's message, retries on overload, the chunk broker and the layout
adapter; the address rules, and round_robin with health checking over
several replicas."""

import concurrent.futures
import re
import socket
import threading
import time
import urllib.error
import urllib.request

import grpc
import numpy as np
import pytest

import gcvla_client
import gcvla_ref
from gcvla_client import (ActionChunkBroker, ActionLayout, PolicyClient,
                          RetryPolicy, errors)
from gcvla_client.channel import parse_address
from gcvla_testing.fakes import FakeRpcError
from gcvla_testing.fixtures import REPO, record_note
from gcvla_testing.observations import observation

TINY_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]


@pytest.fixture(scope="module")
def client(server):
    with PolicyClient(server.address, timeout=60) as c:
        yield c


@pytest.fixture(scope="module")
def obs():
    return observation(3)


def test_model_info_describes_the_tiny_package(client):
    info = client.model_info()
    assert info.config_name == "tiny"
    assert info.fingerprint.startswith("sha256:")
    assert info.config["action"]["dim_names"] == TINY_NAMES
    assert (info.image_size, info.state_dim) == (32, 8)
    assert (info.action_horizon, info.action_dim) == (10, 32)
    assert info.physical_dims == list(range(7))
    assert info.camera_slots == ["head", "wrist_left", "wrist_right"]
    assert info.flow_steps == 10
    assert info.residual_scale_epsilon == pytest.approx(0.2)


def test_act_returns_numpy_chunk_and_dataclass_diagnostics(client, obs):
    images, state = obs
    r = client.act("client-happy", images, state, "pick up the cube", seed=1)
    assert r.actions.shape == (10, 7) and r.actions.dtype == np.float32
    assert r.raw_actions.shape == (10, 32)
    assert np.array_equal(r.actions, r.raw_actions[:, :7])
    assert not r.raw_actions[:, 7:].any()
    assert np.abs(r.actions).max() > 0
    assert r.dim_names == TINY_NAMES and r.step == 0 and r.seed == 1
    assert r.gc.slot_valid.shape == (300,) and r.gc.valid_slots == 300
    assert r.gc.tokens is None  # SUMMARY is the default level
    assert r.gcrf.mode == "router" and r.gcrf.placement == "all_steps"
    assert 0 < r.gcrf.router_probability < 1
    assert r.gcrf.correction_inf_norm <= 0.2 + 1e-6
    assert r.timing.batch_size >= 1 and r.timing.total_us > 0
    assert r.next_state and r.attempts == 1


def test_diagnostics_levels(client, obs):
    images, state = obs
    none = client.act("client-diag", images, state, diagnostics="none", seed=2)
    assert none.gc is None and none.gcrf is None
    full = client.act("client-diag", images, state, diagnostics="full", seed=2)
    assert full.gc.tokens.shape == (300,)
    assert set(full.gc.magnitude_maps) == {"head", "wrist_left",
                                           "wrist_right"}
    assert full.gc.magnitude_maps["head"].shape == (10, 10)
    assert np.array_equal(none.raw_actions, full.raw_actions)


def test_options_reach_the_server(client, obs):
    images, state = obs
    for mode in ("router", "off", "forced_on"):
        for placement in ("all_steps", "terminal_impulse",
                          "first_step_impulse"):
            r = client.act("client-opts", images, state, seed=3,
                           gcrf_mode=mode, placement=placement,
                           reader_mode="head_slots_only", priority="high")
            assert (r.gcrf.mode, r.gcrf.placement) == (mode, placement)
            assert r.gcrf.intervened == (mode == "forced_on")
    default = client.act("client-seed", images, state)
    assert default.seed == gcvla_ref.default_seed("client-seed", 0)


def test_png_at_model_size_equals_rgb8_and_jpeg_and_resize_work(client, obs):
    images, state = obs
    rgb = client.act("client-enc", images, state, seed=4)
    png = client.act("client-enc", images, state, seed=4, image_encoding="png")
    assert np.array_equal(rgb.raw_actions, png.raw_actions)
    jpeg = client.act("client-enc", images, state, seed=4,
                      image_encoding="jpeg", jpeg_quality=80)
    assert jpeg.actions.shape == (10, 7)
    big = np.random.default_rng(0).integers(0, 256, (48, 64, 3), np.uint8)
    resized = client.act("client-enc", {"head": big}, state, seed=4,
                         image_encoding="jpeg")
    assert resized.gc.valid_slots == 100


def test_episode_carries_state_and_reset_restarts(client, obs):
    images, state = obs
    ep = client.episode("client-episode", instruction="wipe the table")
    first = [ep.act(images, state) for _ in range(3)]
    assert [r.step for r in first] == [0, 1, 2] and ep.step == 3
    assert len({r.seed for r in first}) == 3
    ep.reset("client-episode")
    again = ep.act(images, state)
    assert again.step == 0
    assert np.array_equal(again.raw_actions, first[0].raw_actions)


def test_stream_gives_the_same_results_as_unary(client, obs):
    images, state = obs
    unary = client.episode("client-stream", diagnostics="full")
    with client.episode("client-stream", stream=True,
                        diagnostics="full") as streamed:
        for _ in range(3):
            u, s = unary.act(images, state), streamed.act(images, state)
            assert s.step == u.step
            assert np.array_equal(u.raw_actions, s.raw_actions)
            assert np.array_equal(u.gc.tokens, s.gc.tokens)
            assert u.next_state == s.next_state


def test_invalid_argument_carries_the_server_message(client, obs):
    images, _ = obs
    with pytest.raises(gcvla_client.InvalidArgument) as e:
        client.act("client-err", images, np.zeros(3))
    assert e.value.message == ("observation.state: has 3 values, expected "
                               "state_dim=8")
    assert e.value.attempts == 1  # not retried
    with pytest.raises(gcvla_client.InvalidArgument) as e:
        client.act("client-err", {"wrist_left": b"\xff\xd8garbage"},
                   np.zeros(8))
    assert e.value.message.startswith("observation.images[0] (wrist_left): "
                                      "JPEG")
    with pytest.raises(gcvla_client.InvalidArgument) as e:
        with client.episode("client-err", stream=True) as ep:
            ep.act(images, np.zeros(9))
    assert "expected state_dim=8" in e.value.message
    assert isinstance(e.value, gcvla_client.GcvlaError)


def test_edited_episode_state_is_refused(client, obs):
    images, state = obs
    r = client.act("client-blob", images, state)
    blob = bytearray(r.next_state)
    blob[-40] ^= 1
    with pytest.raises(gcvla_client.InvalidArgument) as e:
        client.act("client-blob", images, state, episode_state=bytes(blob))
    assert e.value.message.startswith("state.blob: checksum mismatch")


def test_client_side_checks_raise_python_errors(client, obs):
    images, state = obs
    with pytest.raises(TypeError, match="unknown option 'sede'"):
        client.act("e", images, state, sede=1)
    with pytest.raises(ValueError, match="gcrf_mode='sometimes'"):
        client.act("e", images, state, gcrf_mode="sometimes")
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        client.act("e", {"head": images["head"].astype(np.float32)}, state)
    with pytest.raises(ValueError, match="unknown camera view"):
        client.act("e", {"chest": images["head"]}, state)
    with pytest.raises(ValueError, match="at least one camera view"):
        client.act("e", {}, state)


def test_deadline_exceeded(client, obs):
    images, state = obs
    with pytest.raises(gcvla_client.DeadlineExceeded):
        client.act("client-deadline", images, state, timeout=1e-4)


def test_unavailable_is_retried_with_backoff_then_raised(obs):
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()  # nothing listens here now
    retry = RetryPolicy(max_attempts=3, initial_backoff_s=0.05, jitter=0.0)
    with PolicyClient(f"127.0.0.1:{port}", timeout=10, retry=retry) as c:
        start = time.monotonic()
        with pytest.raises(gcvla_client.Unavailable) as e:
            c.act("client-down", *obs)
        assert e.value.attempts == 3
        assert time.monotonic() - start >= 0.05 + 0.1  # two backoffs


def _concurrent_acts(address, retry, calls, obs):
    images, state = obs

    def one(i):
        with PolicyClient(address, timeout=30, retry=retry) as c:
            try:
                return c.act(f"overload-{i}", images, state, seed=i)
            except gcvla_client.GcvlaError as e:
                return e

    with concurrent.futures.ThreadPoolExecutor(calls) as pool:
        return list(pool.map(one, range(calls)))


def test_overload_is_resource_exhausted_and_retried(start_server, obs):
    server = start_server("--max_queue_size=1", "--batching=fixed_delay",
                          "--max_queue_delay_us=300000",
                          "--intra_op_threads", "1")
    no_retry = _concurrent_acts(server.address, RetryPolicy(max_attempts=1),
                                4, obs)
    refused = [r for r in no_retry
               if isinstance(r, gcvla_client.ResourceExhausted)]
    assert refused, no_retry
    assert "batch queue is full" in refused[0].message
    retry = RetryPolicy(max_attempts=12, initial_backoff_s=0.05,
                        max_backoff_s=0.4)
    results = _concurrent_acts(server.address, retry, 4, obs)
    assert all(isinstance(r, gcvla_client.ActResult) for r in results), results
    assert max(r.attempts for r in results) > 1


def test_broker_executes_first_n_actions_then_replans(client, obs):
    images, state = obs
    broker = ActionChunkBroker(client.episode("client-broker"),
                               actions_per_chunk=3, layout="single_arm")
    actions = [broker.act(images, state) for _ in range(7)]
    assert broker.replans == 3 and broker.episode.step == 3
    assert actions[6].shape == (7,)
    assert np.array_equal(actions[6], broker.last_result.actions[0])
    replay = client.episode("client-broker")
    chunks = [replay.act(images, state).actions for _ in range(3)]
    expected = [chunks[k // 3][k % 3] for k in range(7)]
    assert np.array_equal(np.stack(actions), np.stack(expected))


def test_layout_adapter_single_arm_and_bimanual(client, obs):
    layout = ActionLayout.from_model_info(client.model_info())
    assert layout.is_single_arm and not layout.is_bimanual
    rows = np.arange(10 * 32, dtype=np.float32).reshape(10, 32)
    assert np.array_equal(layout.single_arm(rows), rows[:, :7])
    with pytest.raises(ValueError, match="no action dims"):
        layout.bimanual(rows)
    # A bimanual package, columns deliberately out of order in the row.
    names = [f"{s}.{d}" for s in ("left", "right")
             for d in gcvla_client.ARM_DIMS]
    dims = list(range(16, 30))
    bimanual = ActionLayout(dims, names)
    assert bimanual.is_bimanual
    assert np.array_equal(bimanual.bimanual(rows), rows[:, 16:30])
    assert np.array_equal(bimanual.single_arm(rows, arm="right"),
                          rows[:, 23:30])
    back = bimanual.to_transport(bimanual.bimanual(rows), names)
    assert np.array_equal(back[:, 16:30], rows[:, 16:30])
    assert not back[:, :16].any()


def test_sim_loop_example_runs_parallel_episodes(server, capsys):
    import importlib.util
    import os
    spec = importlib.util.spec_from_file_location(
        "sim_loop", os.path.join(REPO, "client/python/examples/sim_loop.py"))
    sim_loop = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sim_loop)
    rc = sim_loop.main(["--address", server.address, "--episodes", "3",
                        "--max_steps", "8", "--actions_per_chunk", "4",
                        "--quiet", "--image_encoding", "jpeg"])
    out = capsys.readouterr().out
    assert rc == 0, out
    rows = [line.split() for line in out.splitlines()
            if line.strip()[:1].isdigit()]
    assert [r[0] for r in rows] == ["0", "1", "2"]
    assert all(r[1] == "8" and r[2] == "2" for r in rows), out
    assert "total: 24 steps" in out


# ---- several replicas -------------------------------------------------

# The string forms and every entry rule: tests/golden/address_parsing.json
# (test_golden_client_rules.py, shared with the C++ client). Here what only
# the Python client takes: a list or tuple of host:port entries.
ACCEPTED_LISTS = [
    # (address, target)
    (["localhost:1", "127.0.0.2:2"], "ipv4:127.0.0.1:1,127.0.0.2:2"),
    (("[::1]:1", "[fe80::1]:2"), "ipv6:[::1]:1,[fe80::1]:2"),
    ([" 10.0.0.1:1 ", "localhost:2"], "ipv4:10.0.0.1:1,127.0.0.1:2"),
    (["10.0.0.1:50051"], "ipv4:10.0.0.1:50051"),
]


@pytest.mark.parametrize("address,target", ACCEPTED_LISTS)
def test_a_list_of_replicas_is_one_balanced_target(address, target):
    assert parse_address(address) == (target, True)
    with PolicyClient(address) as c:  # connects lazily: nothing listens
        assert c.address == address and c.target == target


REFUSED_LISTS = [
    (["10.0.0.1", "10.0.0.2:1"],
     'address entry "10.0.0.1": expected host:port'),
    (["[::1]", "[::1]:1"], 'address entry "[::1]": expected host:port'),
    ([], "address must not be empty"),
    (["10.0.0.1:1", ""], "address has an empty entry"),
    (["10.0.0.1:1", "[::1]:2"], 'address entry "[::1]:2": a list is all '
     "IPv4 or all IPv6; mixed families need a dns:/// name"),
    (["[::1]:1", "localhost:2"], 'address entry "localhost:2": a list is '
     "all IPv4"),
    (["::1:1", "[::1]:2"], 'address entry "::1:1": an IPv6 literal needs '
     "brackets ([::1]:50051)"),
    (["[::g]:1", "[::1]:2"], 'address entry "[::g]:1": a list takes IP '
     "literals"),
    (["10.0.0.256:1", "10.0.0.1:2"], 'address entry "10.0.0.256:1": a list '
     "takes IP literals"),
    (["dns:///a:1", "10.0.0.1:2"], 'address entry "dns:///a:1": a list '
     "entry is host:port, without a scheme"),
]


@pytest.mark.parametrize("address,message", REFUSED_LISTS)
def test_list_errors_name_the_entry(address, message):
    with pytest.raises(ValueError) as e:
        PolicyClient(address)
    assert message in str(e.value)


def test_address_of_another_type_is_a_type_error():
    with pytest.raises(TypeError, match="not int"):
        PolicyClient(50051)
    with pytest.raises(TypeError, match="a list holds host:port strings"):
        PolicyClient(["10.0.0.1:1", 2])


def test_a_token_without_tls_needs_every_address_on_loopback():
    for address in (["127.0.0.1:1", "localhost:2"],
                    "127.0.0.1:1,127.0.0.2:2", ["[::1]:1", "[::1]:2"],
                    "ipv4:127.0.0.1:1,127.0.0.1:2", "dns:///localhost:1"):
        PolicyClient(address, auth_token="t0k3n").close()
    for address, target in (
            (["127.0.0.1:1", "10.0.0.1:2"], "ipv4:127.0.0.1:1,10.0.0.1:2"),
            ("ipv4:127.0.0.1:1,10.0.0.1:2", "ipv4:127.0.0.1:1,10.0.0.1:2"),
            ("dns:///robot-policy:1", "dns:///robot-policy:1")):
        with pytest.raises(ValueError, match="a bearer token without "
                           "tls_ca_file is sent only to a loopback address, "
                           f"not to {re.escape(repr(target))}"):
            PolicyClient(address, auth_token="t0k3n")


def _served(server):
    return server.served("Act") + server.served("StreamActions")


def test_calls_spread_over_every_replica_of_a_list(start_replicas, obs):
    images, state = obs
    replicas = start_replicas(2)
    with PolicyClient([r.address for r in replicas], timeout=60) as client:
        assert client.target.startswith("ipv4:127.0.0.1:")
        for i in range(400):  # round_robin: until each has answered
            if all(_served(r) for r in replicas):
                break
            client.act(f"spread-{i}", images, state)
        assert all(_served(r) for r in replicas), [r.log() for r in replicas]
        # One episode, its steps on both replicas (the states are signed
        # with the shared key), and the same answers as on one replica.
        with PolicyClient(replicas[0].address, timeout=60) as single:
            alone = single.episode("spread-episode")
            spread = client.episode("spread-episode")
            for _ in range(4):
                a, b = alone.act(images, state), spread.act(images, state)
                assert a.step == b.step
                np.testing.assert_allclose(a.raw_actions, b.raw_actions,
                                           atol=1e-4, rtol=0)
        with client.episode("spread-stream", stream=True) as ep:
            assert [ep.act(images, state).step for _ in range(3)] == [0, 1, 2]
    for r in replicas:
        r.stop()


class _StoppedDraining(Exception):
    """The harness lost its hold: the draining replica saw a 100 ms gap
    in the pinning calls (a loaded machine) and shut down."""


def _drain_and_call_the_other(start_replicas, images, state):
    """One try of test_a_draining_replica_gets_no_calls; raises
    _StoppedDraining when its precondition (the replica still draining
    throughout) failed, whatever the calls saw."""
    draining, other = start_replicas(2, "--grace_period_s", "120")
    stop = threading.Event()

    def keep_draining():
        # Calls arriving within 100 ms of each other hold the server in
        # its UNAVAILABLE phase (server/policy_server.cc Drain()).
        with PolicyClient(draining.address, timeout=10,
                          retry=RetryPolicy(max_attempts=1)) as pinned:
            while not stop.is_set():
                try:
                    pinned.act("pinned", images, state)
                except gcvla_client.GcvlaError:
                    pass

    pinners = [threading.Thread(target=keep_draining, daemon=True)
               for _ in range(3)]
    no_retry = RetryPolicy(max_attempts=1)
    try:
        with PolicyClient([draining.address, other.address], timeout=60,
                          retry=no_retry) as client:
            for i in range(400):
                if _served(draining) and _served(other):
                    break
                client.act(f"drain-{i}", images, state)
            assert _served(draining) and _served(other)
            for pinner in pinners:
                pinner.start()
            draining.terminate()
            readyz = f"http://127.0.0.1:{draining.metrics_port}/readyz"
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                try:
                    urllib.request.urlopen(readyz, timeout=5).close()
                except urllib.error.HTTPError:
                    break  # 503: NOT_SERVING
                time.sleep(0.01)
            # The health Watch reaches the client some time after /readyz
            # turns: until then a call may still land on the draining
            # replica. Wait (bounded) for ten calls in a row to be answered
            # at once.
            in_a_row, deadline = 0, time.monotonic() + 60
            while in_a_row < 10 and time.monotonic() < deadline:
                try:
                    client.act("drain-probe", images, state)
                    in_a_row += 1
                except gcvla_client.Unavailable:
                    in_a_row = 0
            before = _served(other)
            try:
                results = [client.act(f"drain-after-{i}", images, state)
                           for i in range(40)]
            except gcvla_client.GcvlaError:
                if draining.proc.poll() is not None:
                    raise _StoppedDraining() from None
                raise
            if draining.proc.poll() is not None:
                raise _StoppedDraining()
            # The replica was draining (NOT_SERVING, still answering)
            # throughout: these say health checking kept calls off it.
            assert in_a_row == 10, "health checking never skipped the replica"
            assert all(r.attempts == 1 for r in results)
            assert _served(other) - before == 40
            log = draining.log()
            assert 'episode="pinned"' in log
            assert 'error Act episode="drain-after' not in log
    finally:
        stop.set()
        for pinner in pinners:
            if pinner.is_alive():
                pinner.join(timeout=30)
    assert draining.wait(timeout_s=60) == 0
    other.stop()


def test_a_draining_replica_gets_no_calls(start_replicas, obs):
    """grpc.health.v1 health checking: once a replica says NOT_SERVING
    (here: draining after SIGTERM, kept draining by other clients' calls),
    round_robin sends it nothing, so no call needs a retry. Only a try whose
    replica stayed draining throughout counts: on a loaded machine the
    pinning calls can leave a 100 ms gap, ending the drain, and the try is
    run again with new replicas (at most three)."""
    images, state = obs
    for attempt in range(3):
        try:
            _drain_and_call_the_other(start_replicas, images, state)
            return
        except _StoppedDraining:
            record_note(f"draining test: try {attempt + 1} lost its hold on "
                        "the drain; running it again")
    pytest.fail("the replica stopped draining early in all three tries: "
                "the machine is too loaded to hold a drain")


def test_a_status_without_details_is_classified_by_its_code():
    """grpcio may give None for details (the C++ client always has a
    message; the golden file's cases give one): it counts as empty."""
    assert errors.is_retryable(FakeRpcError(grpc.StatusCode.UNAVAILABLE,
                                            None))
    assert errors.is_retryable(FakeRpcError(
        grpc.StatusCode.RESOURCE_EXHAUSTED, None))
    for code in (grpc.StatusCode.CANCELLED, grpc.StatusCode.INTERNAL):
        assert not errors.is_retryable(FakeRpcError(code, None))
