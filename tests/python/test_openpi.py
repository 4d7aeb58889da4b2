"""openpi's websocket policy protocol on gcvla_server --openpi_listen
(issue #31), through gcvla_testing.openpi_ws, a client written from the
protocol's description: the metadata on connect, answers and episodes
(steps, reset, a client-chosen episode id), the LIBERO mapping
(deploy/openpi/libero.json) on the tiny package and the ALOHA mapping
(deploy/openpi/aloha.json, CHW images, 14-d state) on a small package,
actions equal to the gRPC client's for the same episode id (hence seed),
to the float; 16 websocket episodes batching together and with gRPC
requests (polled from /metrics and the answers' batch sizes); /healthz and
plain HTTP on the same port; the connection limit (503), the message bound
(1009), the idle close and the drain close (1001). Bad observations are
test_openpi_errors.py's, keys and TLS test_openpi_security.py's."""

import os
import re
import subprocess
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
import websockets

import gcvla_ref
from gcvla_client import PolicyClient
from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import (aloha_observation,
                                        libero_observation, observation)
from gcvla_testing.openpi_ws import WebsocketPolicyClient, packb
from gcvla_testing.polling import HANG_S, wait_for

LIBERO = os.path.join(REPO, "deploy/openpi/libero.json")
ALOHA = os.path.join(REPO, "deploy/openpi/aloha.json")
DEFAULT_EPISODE_ID = re.compile(r"^openpi-[0-9a-f]{16}-\d+$")


def openpi_flags(mapping):
    return ["--openpi_listen", "127.0.0.1:0", "--openpi_mapping", mapping,
            "--metrics_address=127.0.0.1:0", "--intra_op_threads", "1"]


@pytest.fixture(scope="module")
def libero_server(start_server, tiny_package):
    # One worker: while it computes, the next requests queue and batch.
    return start_server("--model_dir", tiny_package, "--num_workers", "1",
                        *openpi_flags(LIBERO))


@pytest.fixture(scope="module")
def small_package(model_binary, work_dir):
    out = os.path.join(work_dir, "small")
    if not os.path.exists(out):
        subprocess.run([model_binary, "init", "--config",
                        os.path.join(REPO, "models/configs/small.json"),
                        "--seed", "0", "--out", out], check=True,
                       capture_output=True, timeout=300)
    return out


@pytest.fixture(scope="module")
def aloha_server(start_server, small_package):
    return start_server("--model_dir", small_package, *openpi_flags(ALOHA))


def ws(server, **kwargs):
    assert server.openpi_port, "no openpi listening line in the log"
    return WebsocketPolicyClient("127.0.0.1", server.openpi_port, **kwargs)


def grpc(server):
    return PolicyClient(server.address, timeout=HANG_S)


def http_get(server, path):
    """-> (status, body) of a plain HTTP GET on the websocket port."""
    url = f"http://127.0.0.1:{server.openpi_port}{path}"
    try:
        with urllib.request.urlopen(url, timeout=30) as reply:
            return reply.status, reply.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_startup_line_names_the_websocket_port(libero_server):
    assert libero_server.openpi_port not in (None, 0, libero_server.port)
    assert re.search(r"gcvla_server: openpi websocket listening on "
                     r"127\.0\.0\.1:\d+ \(port \d+\)", libero_server.log())


def test_metadata_describes_model_mapping_and_episode(libero_server):
    with grpc(libero_server) as client:
        info = client.model_info()
    with ws(libero_server) as policy:
        meta = policy.get_server_metadata()
    assert meta["server"] == "gcvla-serve"
    assert meta["protocol"] == "openpi-websocket"
    assert meta["mapping"] == "libero"
    assert meta["model_name"] == info.model_name
    assert meta["model_version"] == info.model_version
    assert meta["fingerprint"] == info.fingerprint
    assert meta["precision"] == info.precision == "fp32"
    assert meta["action_horizon"] == info.action_horizon == 10
    assert meta["action_dims"] == [0, 1, 2, 3, 4, 5, 6]
    assert meta["action_dim_names"] == info.dim_names[:7]
    assert meta["state_dim"] == info.state_dim == 8
    assert meta["image_size"] == info.image_size == 32
    assert DEFAULT_EPISODE_ID.match(meta["episode_id"]), meta["episode_id"]


def test_answers_carry_actions_timing_model_and_steps(libero_server):
    obs, _, _ = libero_observation(1)
    with ws(libero_server) as policy:
        meta = policy.get_server_metadata()
        answers = [policy.infer(obs) for _ in range(3)]
    for step, a in enumerate(answers):
        actions = a["actions"]
        assert isinstance(actions, np.ndarray)
        assert actions.dtype == np.float32 and actions.shape == (10, 7)
        assert np.isfinite(actions).all()
        assert a["episode_id"] == meta["episode_id"] and a["step"] == step
        timing = a["server_timing"]
        assert set(timing) >= {"infer_ms", "queue_ms", "preprocess_ms",
                               "compute_ms", "batch_size"}
        assert timing["batch_size"] >= 1
        assert timing["infer_ms"] >= timing["compute_ms"] > 0
        assert a["model"] == {"name": meta["model_name"],
                              "version": meta["model_version"],
                              "fingerprint": meta["fingerprint"]}
        gcrf = a["gcrf"]
        assert 0.0 <= gcrf["router_probability"] <= 1.0
        assert isinstance(gcrf["intervened"], bool)
        assert 0.0 <= gcrf["correction_inf_norm"] <= 0.2 + 1e-6  # epsilon
    # Replans of one episode differ (x_0 is seeded per step).
    assert not np.array_equal(answers[0]["actions"], answers[1]["actions"])


def test_each_connection_is_a_new_episode(libero_server):
    obs, _, _ = libero_observation(2)
    with ws(libero_server) as a, ws(libero_server) as b:
        ids = {a.get_server_metadata()["episode_id"],
               b.get_server_metadata()["episode_id"]}
        assert a.infer(obs)["step"] == 0 and b.infer(obs)["step"] == 0
    assert len(ids) == 2


def test_reset_starts_step_zero_with_a_new_episode_id(libero_server):
    obs, _, _ = libero_observation(3)
    with ws(libero_server) as policy:
        first = [policy.infer(obs) for _ in range(2)]
        reset = policy.infer({**obs, "reset": True})
        after = policy.infer(obs)
        named = policy.infer({**obs, "reset": True,
                              "episode_id": "reset-named"})
        named_next = policy.infer(obs)
    assert [a["step"] for a in first] == [0, 1]
    assert reset["step"] == 0 and after["step"] == 1
    assert reset["episode_id"] != first[0]["episode_id"]
    assert DEFAULT_EPISODE_ID.match(reset["episode_id"])
    assert after["episode_id"] == reset["episode_id"]
    assert (named["episode_id"], named["step"]) == ("reset-named", 0)
    assert (named_next["episode_id"], named_next["step"]) == ("reset-named",
                                                              1)
    # "reset": false is an ordinary step.
    with ws(libero_server) as policy:
        policy.infer(obs)
        assert policy.infer({**obs, "reset": False})["step"] == 1


def grpc_views(images, wrist):
    return {"head": images["head"],
            **({"wrist_left": images["wrist_left"]} if wrist else {})}


# How each parity case sends the same observation: view size (and width),
# the wrist view, the prompt, the state as a float32 array, a float64 array
# or a plain list, the ndarray maps keyed by bin (openpi's) or by str.
PARITY_CASES = {
    "both_views": {},
    "head_only_no_prompt": {"wrist": False, "prompt": False},
    "list_state_224": {"size": 224, "state": "list"},
    "f8_state_str_keys_48x40": {"size": 48, "width": 40, "state": "<f8",
                                "str_keys": True},
}


@pytest.mark.parametrize("case", sorted(PARITY_CASES))
def test_libero_actions_equal_grpc_for_the_same_episode(libero_server, case):
    """Same episode id, same views, state and prompt: the same seed per
    step (a function of episode id and step), the same actions to the
    float, step after step. Run one request at a time, so both sides are
    computed alone (batch 1)."""
    c = PARITY_CASES[case]
    wrist, with_prompt = c.get("wrist", True), c.get("prompt", True)
    _, images, state = libero_observation(4, size=c.get("size", 32))
    images = {k: np.ascontiguousarray(v[:, :c.get("width", v.shape[1])])
              for k, v in images.items()}
    obs = {"observation/image": images["head"],
           "observation/state": {"list": [float(x) for x in state],
                                 "<f8": state.astype(np.float64)}.get(
                                     c.get("state"), state)}
    if wrist:
        obs["observation/wrist_image"] = images["wrist_left"]
    if with_prompt:
        obs["prompt"] = "open the drawer"
    episode_id = f"parity-{case}"
    first = {**obs, "episode_id": episode_id}
    if c.get("str_keys"):
        first = str_keyed(first)
    steps = 4
    with ws(libero_server) as policy:
        answers = [policy.infer(first)] + [policy.infer(obs)
                                           for _ in range(steps - 1)]
    with grpc(libero_server) as client:
        episode = client.episode(
            episode_id, instruction="open the drawer" if with_prompt else "")
        expected = [episode.act(grpc_views(images, wrist), state)
                    for _ in range(steps)]
    for step, (a, r) in enumerate(zip(answers, expected)):
        assert (a["episode_id"], a["step"]) == (episode_id, step)
        assert r.step == step
        assert r.seed == gcvla_ref.default_seed(episode_id, step)
        np.testing.assert_array_equal(a["actions"], r.actions)
        assert a["actions"].dtype == np.float32
        assert np.float32(a["gcrf"]["router_probability"]) == \
            np.float32(r.gcrf.router_probability)
        assert a["gcrf"]["intervened"] == r.gcrf.intervened
        assert a["model"]["fingerprint"] == r.model_fingerprint
    assert not np.array_equal(answers[0]["actions"], answers[1]["actions"])


def str_keyed(obs):
    """obs with its ndarray maps keyed by str instead of bin (the spec
    accepts both)."""
    out = {}
    for key, value in obs.items():
        if isinstance(value, np.ndarray):
            value = {"__ndarray__": True, "data": value.tobytes(),
                     "dtype": value.dtype.str, "shape": list(value.shape)}
        out[key] = value
    return out


def batch_histogram(server):
    return (server.metric("gcvla_batch_size_sum"),
            server.metric("gcvla_batch_size_count"))


def batched_since(server, before):
    """A batch of more than one request has run since `before`: the
    histogram's sum grew by more than its count."""
    total, batches = batch_histogram(server)
    return total - before[0] > batches - before[1]


def test_sixteen_websocket_episodes_batch_together(libero_server):
    """16 connections in closed loop until the server has run a batch of
    more than one of them (the batch-size histogram on /metrics, and the
    answers' own batch_size): every answer counted with rpc="openpi", the
    connections gauge follows them."""
    requests_before = libero_server.metric("gcvla_requests_total",
                                           rpc="openpi")
    before = batch_histogram(libero_server)
    obs = [libero_observation(100 + i)[0] for i in range(16)]
    batched = threading.Event()
    answers = [[] for _ in range(16)]
    errors = []
    clients = [ws(libero_server) for _ in range(16)]

    def run(i):
        try:
            deadline = time.monotonic() + HANG_S
            while not batched.is_set() and time.monotonic() < deadline:
                answers[i].append(clients[i].infer(obs[i]))
        except Exception as e:  # reported by the main thread
            errors.append(e)

    try:
        wait_for(lambda: libero_server.metric("gcvla_openpi_connections")
                 == 16, "16 connections in the gauge")
        threads = [threading.Thread(target=run, args=(i,)) for i in range(16)]
        for t in threads:
            t.start()
        wait_for(lambda: errors or batched_since(libero_server, before),
                 "a batch of more than one request")
        batched.set()
        for t in threads:
            t.join(HANG_S)
    finally:
        batched.set()
        for c in clients:
            c.close()
    assert not errors, errors
    sizes = [a["server_timing"]["batch_size"] for run in answers for a in run]
    assert max(sizes) > 1, sizes
    for i, run in enumerate(answers):
        assert [a["step"] for a in run] == list(range(len(run))), i
    assert len({run[0]["episode_id"] for run in answers if run}) == \
        sum(1 for run in answers if run)
    wait_for(lambda: libero_server.metric(
        "gcvla_requests_total", rpc="openpi") - requests_before ==
        len(sizes), f"{len(sizes)} answers counted with rpc=openpi")
    wait_for(lambda: libero_server.metric("gcvla_openpi_connections") == 0,
             "the gauge back to 0 once the clients closed")
    assert libero_server.metric("gcvla_openpi_connections_total",
                                outcome="accepted") >= 16


def test_websocket_and_grpc_requests_batch_together(libero_server):
    """One websocket episode among gRPC episodes: a websocket answer from a
    batch of two or more can only have batched with gRPC requests."""
    stop = threading.Event()
    errors = []

    def grpc_episode(i):
        try:
            images, state = observation(200 + i)
            with grpc(libero_server) as client:
                episode = client.episode(f"mixed-grpc-{i}")
                deadline = time.monotonic() + HANG_S
                while not stop.is_set() and time.monotonic() < deadline:
                    episode.act(images, state)
        except Exception as e:
            errors.append(e)

    threads = [threading.Thread(target=grpc_episode, args=(i,))
               for i in range(8)]
    for t in threads:
        t.start()
    obs, _, _ = libero_observation(300)
    sizes = []
    try:
        with ws(libero_server) as policy:
            deadline = time.monotonic() + HANG_S
            while not errors and time.monotonic() < deadline:
                sizes.append(policy.infer(obs)["server_timing"]["batch_size"])
                if sizes[-1] >= 2:
                    break
    finally:
        stop.set()
        for t in threads:
            t.join(HANG_S)
    assert not errors, errors
    assert sizes and sizes[-1] >= 2, sizes


def test_healthz_and_plain_http_on_the_websocket_port(libero_server):
    assert http_get(libero_server, "/healthz") == (200, b"ok\n")
    assert http_get(libero_server, "/no-such-page")[0] == 404
    assert http_get(libero_server, "/")[0] == 426


def test_aloha_mapping_chw_images_and_14_dims(aloha_server):
    with grpc(aloha_server) as client:
        info = client.model_info()
    obs, hwc, state = aloha_observation(5, size=48)
    with ws(aloha_server) as policy:
        meta = policy.get_server_metadata()
        answers = [policy.infer({**obs, "episode_id": "aloha-parity"}),
                   policy.infer(obs)]
        # The wrists are optional: without the right one, the slot is
        # masked (and the answer differs from the one with it).
        no_right = {**obs, "images": {k: v for k, v in obs["images"].items()
                                      if k != "cam_right_wrist"}}
        masked = policy.infer({**no_right, "reset": True,
                               "episode_id": "aloha-masked"})
    assert meta["mapping"] == "aloha"
    assert meta["state_dim"] == info.state_dim == 14
    assert meta["action_dims"] == list(range(14))
    assert meta["action_dim_names"] == info.dim_names
    assert meta["image_size"] == info.image_size == 64
    with grpc(aloha_server) as client:
        episode = client.episode("aloha-parity", instruction="fold the towel")
        expected = [episode.act(hwc, state) for _ in range(2)]
        alone = client.act("aloha-masked", {k: hwc[k] for k in
                                            ("head", "wrist_left")}, state,
                           "fold the towel")
        all_three = client.act("aloha-masked", hwc, state, "fold the towel")
    for a, r in zip(answers, expected):
        assert a["actions"].shape == (10, 14)
        np.testing.assert_array_equal(a["actions"], r.actions)
    np.testing.assert_array_equal(masked["actions"], alone.actions)
    assert not np.array_equal(masked["actions"], all_three.actions)


@pytest.fixture(scope="module")
def limits_server(start_server, tiny_package):
    return start_server("--model_dir", tiny_package, "--stream_idle_timeout_s",
                        "1", "--openpi_max_connections", "2",
                        "--openpi_max_message_bytes", "1048576",
                        *openpi_flags(LIBERO))


def test_connections_over_the_limit_are_refused(limits_server):
    before = limits_server.metric("gcvla_openpi_connections_total",
                                  outcome="over_limit")
    with ws(limits_server) as a, ws(limits_server) as b:
        wait_for(lambda: limits_server.metric("gcvla_openpi_connections")
                 == 2, "two connections")
        # --helpfull: "more are refused 503".
        with pytest.raises(websockets.exceptions.InvalidStatusCode) as e:
            ws(limits_server)
        assert e.value.status_code == 503
        obs, _, _ = libero_observation(21)
        assert a.infer(obs)["step"] == 0 and b.infer(obs)["step"] == 0
    wait_for(lambda: limits_server.metric(
        "gcvla_openpi_connections_total", outcome="over_limit") - before == 1,
        "one over_limit")
    wait_for(lambda: limits_server.metric("gcvla_openpi_connections") == 0,
             "both closed")


def test_message_bound_follows_the_flag(limits_server):
    obs, _, _ = libero_observation(22)
    with ws(limits_server) as policy:
        with pytest.raises(websockets.exceptions.ConnectionClosed) as e:
            policy.infer({**obs, "extra": bytes(1 << 20)})
    assert e.value.code == 1009 and "1048576" in e.value.reason, \
        (e.value.code, e.value.reason)


def test_an_idle_connection_is_closed_1001(limits_server):
    """--stream_idle_timeout_s 1: the next frame the client reads is the
    close (the test waits on it, not on a clock)."""
    with ws(limits_server) as policy:
        policy.infer(libero_observation(23)[0])
        with pytest.raises(websockets.exceptions.ConnectionClosed) as e:
            policy.recv_raw()
    assert e.value.code == 1001 and "idle timeout" in e.value.reason, \
        (e.value.code, e.value.reason)


def test_drain_closes_connections_1001(start_server, tiny_package):
    server = start_server("--model_dir", tiny_package, *openpi_flags(LIBERO))
    with ws(server) as policy:
        policy.infer(libero_observation(24)[0])
        server.terminate()
        with pytest.raises(websockets.exceptions.ConnectionClosed) as e:
            policy.recv_raw()
    assert e.value.code == 1001, (e.value.code, e.value.reason)
    assert server.wait(timeout_s=60) == 0, server.log()


def test_aloha_mapping_errors_name_the_nested_key(aloha_server):
    obs, hwc, state = aloha_observation(6, size=48)
    hwc_high = {**obs, "images": {**obs["images"], "cam_high": hwc["head"]}}
    no_high = {**obs, "images": {k: v for k, v in obs["images"].items()
                                 if k != "cam_high"}}
    with ws(aloha_server) as policy:
        for bad, key in ((hwc_high, "cam_high"), (no_high, "cam_high"),
                         ({**obs, "images": "none"}, "images"),
                         ({**obs, "state": state[:8]}, "state"),
                         ({**obs, "state": np.append(state, 0)}, "state")):
            reply = policy.infer_raw(packb(bad))
            assert isinstance(reply, str) and reply.startswith(
                "INVALID_ARGUMENT: ") and key in reply, reply
        assert policy.infer(obs)["step"] == 0
