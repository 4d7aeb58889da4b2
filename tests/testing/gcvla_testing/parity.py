"""Parity of the server with the PyTorch reference: the cases (every GCRF
mode, placement and reader mode, missing views, truncated text, the extreme
seed), the comparison of one answer, and the runners test_parity.py and
test_export.py share."""

import json
import os

import numpy as np

import gcvla_ref

from .episode_state import decode_episode_state, episode_state_fields
from .fixtures import record_diff
from .observations import VIEWS, observation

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
    fp, _, h_flow, chunk = episode_state_fields(result.next_state)
    assert fp == fingerprint
    close("next_h_flow", h_flow, ref["next_h_flow"])
    ref_chunk = np.asarray(ref["next_previous_chunk"])
    scale = 1.0 if action_std is None else \
        np.asarray(action_std)[result.physical_dims]
    close("next_previous_chunk", chunk.reshape(ref_chunk.shape) * scale,
          ref_chunk * scale)


def reference_observation(images, state, text, options, h_flow=None,
                          seed=None):
    return gcvla_ref.Observation(
        images=images, state=state, instruction=text,
        seed=options.get("seed", seed),
        gcrf_mode=options.get("gcrf_mode", "router"),
        placement=options.get("placement", "all_steps"),
        reader_mode=options.get("reader_mode", "full"), h_flow=h_flow)


def run_parity_cases(client, policy, fingerprint, cases=None):
    """Runs every case on the server and the reference; returns the
    reference outputs by case name."""
    outputs = {}
    for name, images, state, text, options in cases or parity_cases():
        result = client.act(f"parity-{name}", images, state, text,
                            diagnostics="full", **options)
        assert result.model_fingerprint == fingerprint
        assert result.seed == options["seed"]
        ref = policy.replan(
            reference_observation(images, state, text, options))
        compare(result, ref, fingerprint, record_diff, name,
                action_std=policy.config.action_std)
        outputs[name] = ref
    return outputs


def run_parity_episode(client, policy, fingerprint, steps=5):
    """One episode: the server carries h_flow in the EpisodeState, the
    reference carries it by hand; default seeds (episode id, step)."""
    episode = client.episode("parity-episode-0", instruction="stack the cups",
                             diagnostics="full", gcrf_mode="forced_on")
    h_flow = None
    applied_any = False
    for step in range(steps):
        images, state = observation(1000 + step)
        result = episode.act(images, state)
        assert result.step == step
        assert result.seed == gcvla_ref.default_seed("parity-episode-0", step)
        ref = policy.replan(reference_observation(
            images, state, "stack the cups", {"gcrf_mode": "forced_on"},
            h_flow, result.seed))
        compare(result, ref, fingerprint, record_diff, f"episode step {step}",
                action_std=policy.config.action_std)
        _, blob_step, _ = decode_episode_state(result.next_state,
                                               "parity-episode-0")
        assert blob_step == step + 1
        applied_any |= bool(ref["correction_inf_norm"] > 0)
        h_flow = ref["next_h_flow"]
    # h_flow really was carried: it is non-zero after step 0.
    assert np.abs(h_flow).max() > 1e-4
    return applied_any
