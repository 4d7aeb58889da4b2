"""Every bad input of the openpi websocket protocol (issue #31) through
the real gcvla_server: each is answered by one text frame
"INVALID_ARGUMENT: <key>: ..." naming the observation key at fault, the
connection stays open and the episode is unchanged (the next good
observation is answered as the step the bad one would have been); a
message over --openpi_max_message_bytes closes the connection with 1009
and a reason naming the limit. Errors are counted in gcvla_requests_total
with rpc="openpi"."""

import os

import msgpack
import numpy as np
import pytest
import websockets

from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import libero_observation
from gcvla_testing.openpi_ws import WebsocketPolicyClient, packb
from gcvla_testing.polling import wait_for

LIBERO = os.path.join(REPO, "deploy/openpi/libero.json")
IMAGE, WRIST, STATE = ("observation/image", "observation/wrist_image",
                       "observation/state")


@pytest.fixture(scope="module")
def server(start_server, tiny_package):
    return start_server("--model_dir", tiny_package, "--openpi_listen",
                        "127.0.0.1:0", "--openpi_mapping", LIBERO,
                        "--metrics_address=127.0.0.1:0",
                        "--intra_op_threads", "1")


def ndarray(dtype, shape, data):
    """A NumPy array map as a client may send it, right or wrong."""
    return {b"__ndarray__": True, b"data": data, b"dtype": dtype,
            b"shape": shape}


def nested(depth):
    value = 1
    for _ in range(depth):
        value = [value]
    return value


def good():
    return libero_observation(7)[0]


def with_key(key, value):
    return lambda obs: {**obs, key: value}


def without(key):
    return lambda obs: {k: v for k, v in obs.items() if k != key}


F4 = np.zeros(8, np.float32)
IMG = np.zeros((32, 32, 3), np.uint8)

# name -> (how the good observation is spoilt, the key the error names,
# what else the message says).
CASES = {
    "state_dtype_i2": (with_key(STATE, np.zeros(8, np.int16)), STATE,
                       '"<i2"'),
    "state_big_endian": (with_key(STATE, np.zeros(8, ">f4")), STATE,
                         '">f4"'),
    "state_bytes_mismatch": (with_key(STATE, ndarray("<f4", [8], b"\0" * 31)),
                             STATE, "31"),
    "state_two_dims": (with_key(STATE, np.zeros((2, 4), np.float32)), STATE,
                       ""),
    "state_nan": (with_key(STATE, np.array([0, 0, np.nan, 0, 0, 0, 0, 0],
                                           np.float32)), STATE, ""),
    "state_inf_in_a_list": (with_key(STATE, [0.0] * 7 + [float("inf")]),
                            STATE, ""),
    "state_too_short_for_the_index": (with_key(STATE, F4[:5]), STATE, ""),
    "state_a_string": (with_key(STATE, "0,0,0"), STATE, ""),
    "state_list_of_strings": (with_key(STATE, ["a"] * 8), STATE, ""),
    "state_missing": (without(STATE), STATE, ""),
    "image_missing": (without(IMAGE), IMAGE, ""),
    "image_float32": (with_key(IMAGE, IMG.astype(np.float32)), IMAGE,
                      '"<f4"'),
    "image_four_channels": (with_key(IMAGE, np.zeros((32, 32, 4), np.uint8)),
                            IMAGE, ""),
    "image_chw_for_hwc": (with_key(IMAGE, np.zeros((3, 32, 32), np.uint8)),
                          IMAGE, ""),
    "image_two_dims": (with_key(IMAGE, np.zeros((32, 32), np.uint8)), IMAGE,
                       ""),
    "image_five_dims": (with_key(IMAGE, ndarray("|u1", [1, 1, 4, 4, 3],
                                                b"\0" * 48)), IMAGE, ""),
    "image_bytes_mismatch": (with_key(IMAGE, ndarray("|u1", [32, 32, 3],
                                                     b"\0" * 3071)), IMAGE,
                             "3071"),
    "image_shape_overflows": (with_key(IMAGE, ndarray(
        "|u1", [2 ** 40, 2 ** 40, 3], b"\0" * 12)), IMAGE, ""),
    "image_negative_shape": (with_key(IMAGE, ndarray("|u1", [-32, 32, 3],
                                                     b"\0" * 12)), IMAGE, ""),
    "image_shape_not_ints": (with_key(IMAGE, ndarray("|u1", ["32", 32, 3],
                                                     bytes(3072))), IMAGE,
                             ""),
    "image_without_shape": (with_key(IMAGE, {b"__ndarray__": True,
                                             b"data": bytes(3072),
                                             b"dtype": "|u1"}), IMAGE, ""),
    "image_data_not_bin": (with_key(IMAGE, ndarray("|u1", [1, 1, 3],
                                                   "abc")), IMAGE, ""),
    "image_a_list": (with_key(IMAGE, IMG.tolist()), IMAGE, ""),
    "image_unknown_dtype": (with_key(IMAGE, ndarray("<q9", [1, 1, 3],
                                                    bytes(3))), IMAGE, ""),
    "optional_wrist_present_but_bad": (
        with_key(WRIST, np.zeros((32, 32, 3), np.float64)), WRIST, ""),
    "prompt_not_a_string": (with_key("prompt", 5), "prompt", ""),
    "prompt_over_the_str_limit": (with_key("prompt", "x" * (65 << 10)),
                                  "prompt", ""),
    "reset_not_a_bool": (with_key("reset", "yes"), "reset", ""),
    # Unknown keys are ignored, but count against the limits.
    "extra_nested_too_deep": (with_key("extra", nested(9)), "extra", ""),
    "extra_map_too_many_entries": (
        with_key("extra", {str(i): i for i in range(300)}), "extra", ""),
    "extra_list_too_long": (with_key("extra", list(range(5000))), "extra",
                            ""),
    "extra_str_too_long": (with_key("extra", "y" * (65 << 10)), "extra", ""),
    "extra_ext_type": (with_key("extra", msgpack.ExtType(5, b"xx")), "extra",
                       ""),
}


def client(server):
    return WebsocketPolicyClient("127.0.0.1", server.openpi_port)


def expect_error(policy, frame, key, also=""):
    reply = policy.infer_raw(frame)
    assert isinstance(reply, str), "expected a text frame, got binary"
    assert reply.startswith("INVALID_ARGUMENT: "), reply
    if key:
        assert key in reply, f"{key!r} not named in {reply!r}"
    assert also in reply, f"{also!r} not in {reply!r}"
    return reply


# The limits are checked on the message's bytes before anything is
# allocated for them, and still name the key at fault (above) and the limit
# (here): the number each case's error gives.
LIMIT_CASES = {
    "extra_ext_type": "ext types", "extra_list_too_long": "4096",
    "extra_map_too_many_entries": "256", "extra_nested_too_deep": "8",
    "extra_str_too_long": "65536", "prompt_over_the_str_limit": "65536"}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_observation_is_answered_and_the_episode_goes_on(server, case):
    spoil, key, also = CASES[case]
    with client(server) as policy:
        first = policy.infer(good())
        expect_error(policy, packb(spoil(good())), key, also)
        after = policy.infer(good())
    assert after["step"] == first["step"] + 1 == 1
    assert after["episode_id"] == first["episode_id"]


@pytest.mark.parametrize("case", sorted(LIMIT_CASES))
def test_over_a_limit_is_answered_and_the_episode_goes_on(server, case):
    spoil, key, _ = CASES[case]
    with client(server) as policy:
        first = policy.infer(good())
        expect_error(policy, packb(spoil(good())), f"observation: {key}",
                     LIMIT_CASES[case])
        after = policy.infer(good())
    assert (after["episode_id"], after["step"]) == (first["episode_id"], 1)


@pytest.mark.parametrize("episode_id", ["", "e" * 129, 17],
                         ids=["empty", "129_bytes", "not_a_string"])
def test_bad_episode_id_on_the_first_step(server, episode_id):
    with client(server) as policy:
        meta = policy.get_server_metadata()
        expect_error(policy, packb({**good(), "episode_id": episode_id}),
                     "episode_id")
        answer = policy.infer({**good(), "episode_id": "e" * 128})
    assert (answer["episode_id"], answer["step"]) == ("e" * 128, 0)
    assert meta["episode_id"] != answer["episode_id"]


def test_episode_id_after_the_first_step_is_refused(server):
    with client(server) as policy:
        first = policy.infer({**good(), "episode_id": "named-once"})
        expect_error(policy, packb({**good(), "episode_id": "named-once"}),
                     "episode_id")
        expect_error(policy, packb({**good(), "episode_id": "another"}),
                     "episode_id")
        after = policy.infer(good())
    assert (first["episode_id"], first["step"]) == ("named-once", 0)
    assert (after["episode_id"], after["step"]) == ("named-once", 1)


@pytest.mark.parametrize("frame", [
    packb([1, 2, 3]), packb(5), packb("observation"), packb(None),
    b"\xc1", b"", packb(good())[:-10], packb(good()) + b"\x00"],
    ids=["list", "int", "str", "nil", "never_used_byte", "empty",
         "truncated", "trailing_byte"])
def test_a_message_that_is_not_one_map_is_refused(server, frame):
    with client(server) as policy:
        reply = expect_error(policy, frame, "")
        assert "observation" in reply or "message" in reply, reply
        assert policy.infer(good())["step"] == 0


def test_errors_are_counted_with_rpc_openpi(server):
    before = server.metric("gcvla_requests_total", rpc="openpi",
                           code="INVALID_ARGUMENT")
    with client(server) as policy:
        for _ in range(3):
            expect_error(policy, packb(without(STATE)(good())), STATE)
        policy.infer(good())
    wait_for(lambda: server.metric("gcvla_requests_total", rpc="openpi",
                                   code="INVALID_ARGUMENT") - before == 3,
             "three errors counted")


def test_a_message_over_the_limit_closes_with_1009(server):
    with client(server) as policy:
        policy.infer(good())
        too_big = packb({**good(), "extra": bytes(16 << 20)})
        assert len(too_big) > 16777216
        with pytest.raises(websockets.exceptions.ConnectionClosed) as e:
            policy.send_raw(too_big)
            policy.recv_raw()
    assert e.value.code == 1009, (e.value.code, e.value.reason)
    assert "16777216" in e.value.reason, e.value.reason
    # The server goes on serving.
    with client(server) as policy:
        assert policy.infer(good())["step"] == 0
