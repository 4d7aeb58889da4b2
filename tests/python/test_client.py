"""gcvla_client against a live gcvla_server (the embedded tiny model):
the numpy API, every option, episodes and streams, error mapping with the
server's message, retries on overload, the chunk broker and the layout
adapter."""

import concurrent.futures
import socket
import time

import numpy as np
import pytest

import gcvla_client
import gcvla_ref
from gcvla_client import (ActionChunkBroker, ActionLayout, PolicyClient,
                          RetryPolicy)
from gcvla_test_util import observation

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
    from conftest import REPO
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
