"""Helpers shared by the Python tests: observations, a status as the
client's retry rules read it, and the EpisodeState blob layout
(server/episode_state_codec.h), read here only to compare the server's
h_flow and previous chunk with the reference's."""

import hashlib
import json
import os
import struct

import numpy as np

VIEWS = ("head", "wrist_left", "wrist_right")


def observation(seed, size=32, views=VIEWS, state_scale=2.0):
    rng = np.random.default_rng(seed)
    images = {v: rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
              for v in VIEWS}
    state = (rng.normal(size=8) * state_scale).astype(np.float32)
    return {v: images[v] for v in views}, state


class FakeRpcError:
    """What gcvla_client.errors' retry rules read of a grpc.RpcError."""

    def __init__(self, code, details):
        self._code, self._details = code, details

    def code(self):
        return self._code

    def details(self):
        return self._details


def _episode_state_fields(blob, episode_id=None):
    """-> (fingerprint, step, h_flow, previous_chunk), np.float32 arrays;
    checks magic, version 3 and, given the episode id of an unsigned
    state, its sha256 tag."""
    assert blob[:4] == b"GCES", blob[:4]
    (version, auth, _key_id, n) = struct.unpack_from("<HHIH", blob, 4)
    assert version == 3
    if episode_id is not None and auth == 0:
        bound = struct.pack("<I", len(episode_id)) + episode_id.encode()
        assert hashlib.sha256(bound + blob[:-32]).digest() == blob[-32:]
    fingerprint = blob[14:14 + n].decode()
    step, count = struct.unpack_from("<qI", blob, 14 + n)
    h_flow = np.frombuffer(blob, "<f4", count, 14 + n + 12)
    at = 14 + n + 12 + 4 * count
    (chunk_count,) = struct.unpack_from("<I", blob, at)
    previous_chunk = np.frombuffer(blob, "<f4", chunk_count, at + 4)
    assert at + 4 + 4 * chunk_count + 32 == len(blob)
    return fingerprint, step, h_flow, previous_chunk


def decode_episode_state(blob, episode_id=None):
    """-> (fingerprint, step, h_flow np.float32)."""
    return _episode_state_fields(blob, episode_id)[:3]


def episode_state_previous_chunk(blob):
    """The chunk the state's response answered: normalized, H_A x physical
    dims, flattened (np.float32)."""
    return _episode_state_fields(blob)[3]


# ---- parity -----------------------------------------------------------

# The contract is 1e-4. Here the server and the reference run the same
# libtorch (Debian's 1.13, one request at a time, one thread each) on the
# same OpenBLAS kernel (the server inherits OPENBLAS_CORETYPE), and 1e-4 is
# loose enough to miss real mistakes (the tanh form of GELU moves the chunk
# by only 1e-5), so the suite holds them to 1e-6. Measured on an AMD EPYC:
# bit for bit under the Haswell, SkylakeX, Zen, Cooperlake, Sandybridge and
# Nehalem kernels; up to 2.1e-7 (q_mu) under Prescott, whose SSE3 kernel
# gives the two processes different accumulation orders. Set
# GCVLA_PARITY_TOLERANCE=1e-4 against a server on another BLAS, CPU or device.
FLOAT_TOLERANCE = float(os.environ.get("GCVLA_PARITY_TOLERANCE", "1e-6"))


def rtc_package_config(repo, max_delay_steps=3, max_guidance_weight=10):
    """models/configs/tiny.json with an "rtc" section that says the package
    was trained for prefix mode up to `max_delay_steps`."""
    with open(os.path.join(repo, "models/configs/tiny.json")) as f:
        config = json.load(f)
    config["rtc"] = {"max_guidance_weight": max_guidance_weight,
                     "prefix_trained": True,
                     "prefix_max_delay_steps": max_delay_steps}
    return json.dumps(config, indent=2)


def parity_cases():
    """(name, images, state, instruction, options) covering every GCRF mode,
    placement and reader mode, missing views, truncated UTF-8 text and the
    extreme seed. Observation 122 / seed 22 has Q(c, mu) > Q(c, 0) on the
    tiny package, so forcing GCRF on applies a non-zero correction and the
    placements differ."""
    a_images, a_state = observation(122)
    text_a = "x" * 22
    cases = []

    def add(name, images, state, text, **options):
        cases.append((name, images, state, text, options))

    add("router", a_images, a_state, text_a, seed=22)
    add("gcrf_off", a_images, a_state, text_a, seed=22, gcrf_mode="off")
    for placement in ("all_steps", "terminal_impulse", "first_step_impulse"):
        add(f"forced_on_{placement}", a_images, a_state, text_a, seed=22,
            gcrf_mode="forced_on", placement=placement)
    for reader in ("removed", "head_slots_only", "wrist_slots_only"):
        add(f"reader_{reader}", a_images, a_state, text_a, seed=22,
            gcrf_mode="forced_on", reader_mode=reader)
    b_images, b_state = observation(7)
    add("head_only", {"head": b_images["head"]}, b_state, "open the drawer",
        seed=5, gcrf_mode="forced_on")
    add("missing_wrist_left_wrist_reader",
        {"head": b_images["head"], "wrist_right": b_images["wrist_right"]},
        b_state, "open the drawer", seed=6, gcrf_mode="forced_on",
        reader_mode="wrist_slots_only")
    add("wrist_left_only_head_reader_gated_off",
        {"wrist_left": b_images["wrist_left"]}, b_state, "open the drawer",
        seed=7, gcrf_mode="forced_on", reader_mode="head_slots_only")
    add("long_utf8_instruction_truncated", a_images, b_state,
        "pick up the red cube — and place it in the bowl, gently ünïcödé",
        seed=123456789)
    add("empty_instruction_max_seed", b_images, np.zeros(8, np.float32), "",
        seed=2 ** 64 - 1, placement="terminal_impulse", gcrf_mode="forced_on")
    return cases


def compare(result, ref, fingerprint, record, label="",
            tolerance=FLOAT_TOLERANCE, action_std=None):
    """Asserts the server's ActResult (diagnostics=full) equals the
    reference's replan output; records the largest float differences. The
    previous chunk the next state carries is normalized: with the package's
    `action_std` it is compared in action units, as the chunk is."""
    def close(name, server_value, ref_value):
        server_value = np.asarray(server_value, np.float64)
        ref_value = np.asarray(ref_value, np.float64)
        assert server_value.shape == ref_value.shape, (label, name)
        diff = float(np.abs(server_value - ref_value).max()) \
            if server_value.size else 0.0
        record(name, diff)
        assert diff <= tolerance, f"{label}: {name} differs by {diff}"

    close("action_chunk", result.raw_actions, ref["action_chunk"])
    assert np.array_equal(result.gc.tokens, ref["gc_tokens"]), label
    assert np.array_equal(result.gc.slot_valid, ref["gc_valid"]), label
    assert result.gc.valid_slots == int(ref["gc_valid"].sum())
    close("gc_confidence", result.gc.confidence, ref["gc_confidence"])
    for view, values in result.gc.magnitude_maps.items():
        v = VIEWS.index(view)
        close("gc_magnitude", values.ravel(),
              ref["gc_magnitude"][v * 100:(v + 1) * 100])
    present = {VIEWS[v] for v in range(3) if ref["gc_valid"][v * 100]}
    assert set(result.gc.magnitude_maps) == present, label
    g = result.gcrf
    close("router_probability", g.router_probability,
          ref["router_probability"])
    close("q_mu", g.q_mu, ref["q_mu"])
    close("q_zero", g.q_zero, ref["q_zero"])
    close("correction_inf_norm", g.correction_inf_norm,
          ref["correction_inf_norm"])
    assert g.router_decision == bool(ref["router_decision"]), label
    assert g.intervened == bool(ref["intervened"]), label
    assert g.mu_selected == bool(ref["mu_selected"]), label
    fp, _, h_flow, chunk = _episode_state_fields(result.next_state)
    assert fp == fingerprint
    close("next_h_flow", h_flow, ref["next_h_flow"])
    ref_chunk = np.asarray(ref["next_previous_chunk"])
    scale = 1.0 if action_std is None else \
        np.asarray(action_std)[result.physical_dims]
    close("next_previous_chunk", chunk.reshape(ref_chunk.shape) * scale,
          ref_chunk * scale)
