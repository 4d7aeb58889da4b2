"""--precision bf16 through the real gcvla_server against the fp32 PyTorch
reference on every parity case (tests/testing/gcvla_testing/parity.py),
each quantity within the bound docs/MODELS.md "Precision" derives (the
numbers of tests/models/bf16_bound.h); ModelInfo and /metrics name the
precision; a bf16 package from gcvla_ref's export is byte-identical to
`gcvla-model convert --precision bf16`, and reads back the same in both
languages; a bad --precision is refused naming the flag.

GCVLA_PRECISION_RECORD=FILE writes the largest error and its bound per case
and quantity as JSON (docs/measured/bf16_fidelity_*.json)."""

import json
import math
import os
import subprocess
import urllib.request

import numpy as np
import pytest
import torch

import gcvla_client
import gcvla_ref
from gcvla_ref import safetensors_np
from gcvla_ref.export_package import export_package, random_state_dict
from gcvla_testing.episode_state import episode_state_fields
from gcvla_testing.fixtures import REPO, record_note
from gcvla_testing.parity import (compare, parity_cases,
                                  reference_observation)

# tests/models/bf16_bound.h
UNIT_ROUNDOFF = 2.0 ** -8
TAIL = 5.0
FILES = ("config.json", "model.safetensors", "manifest.json")


def vlm_stages(c):
    return 6 * (c.backbone_layers + c.gc_layers)


def velocity_stages(c):
    return vlm_stages(c) + 5 + 14 * c.action_layers + 2


def bf16_bound(stages, scale, through_flow):
    return (TAIL * UNIT_ROUNDOFF * math.sqrt(stages) * scale *
            (math.e if through_flow else 1.0))


def chunk_scale(config, chunk, seed):
    """max over the physical dims of |chunk - mean - std x_0|: what the flow
    computed (x_0 carries no rounding), in action units."""
    x0 = gcvla_ref.noise(seed, config.action_horizon,
                         config.action_dim).numpy()
    dims = list(config.physical_dims)
    mean = np.asarray(config.action_mean)[dims]
    std = np.asarray(config.action_std)[dims]
    chunk = np.asarray(chunk).reshape(config.action_horizon, -1)[:, dims]
    return float(np.abs(chunk - mean - std * x0[:, dims]).max())


def _tiny_config(**changes):
    with open(os.path.join(REPO, "models/configs/tiny.json")) as f:
        config = json.load(f)
    config.update(changes)
    return gcvla_ref.ModelConfig.from_json_dict(config)


@pytest.fixture(scope="module")
def random_package(work_dir):
    """Random weights (the tiny init zeroes the reader's outputs): the fp32
    package and the state dict it came from."""
    config = _tiny_config(name="tiny-random")
    state = random_state_dict(config, seed=3)
    out = os.path.join(work_dir, "precision-random")
    export_package(state, config, out)
    return out, state, config


class Bounds:
    """The bound of each compared quantity for one case."""

    def __init__(self, config, ref, seed):
        vlm, velocity = vlm_stages(config), velocity_stages(config)
        chunk = bf16_bound(velocity, chunk_scale(config, ref["action_chunk"],
                                                 seed), True)
        probability = bf16_bound(velocity, 1.0, False)
        self.of = {
            "action_chunk": chunk, "next_previous_chunk": chunk,
            "next_h_flow": bf16_bound(
                velocity, float(np.abs(ref["next_h_flow"]).max()), True),
            "gc_confidence": bf16_bound(vlm, 1.0, False),
            "gc_magnitude": bf16_bound(
                vlm, float(np.abs(ref["gc_magnitude"]).max()), False),
            "router_probability": probability,
            "q_mu": probability, "q_zero": probability,
            "correction_inf_norm": bf16_bound(
                velocity, config.residual_scale_epsilon, False),
        }


def compare_bf16(result, ref, config, seed, label, gc_probs):
    """Each quantity of a bf16 answer against the fp32 reference, within its
    bound; a discrete decision may differ only where the reference sits
    within the bound of its threshold. Returns name -> (error, bound)."""
    bounds = Bounds(config, ref, seed).of
    out = {}

    def record(name, error):
        out[name] = (float(error), bounds[name])

    # The same comparison as the fp32 parity, but with each quantity's
    # bound as its tolerance (compare() asserts exact discrete outputs).
    g = result.gcrf
    router_close = abs(float(ref["router_probability"]) -
                       config.router_threshold) <= bounds["router_probability"]
    gap = float(ref["q_mu"]) - float(ref["q_zero"]) - config.selection_margin
    selection_close = abs(gap) <= bounds["q_mu"] + bounds["q_zero"]
    if not router_close:
        assert g.router_decision == bool(ref["router_decision"]), label
    if not selection_close:
        assert g.mu_selected == bool(ref["mu_selected"]), label
    flipped = (g.router_decision != bool(ref["router_decision"]) and
               g.intervened != bool(ref["intervened"])) or \
        g.mu_selected != bool(ref["mu_selected"])
    tokens_equal = np.array_equal(result.gc.tokens, ref["gc_tokens"])
    out["gc_tokens_differing"] = int(
        (np.asarray(result.gc.tokens) != np.asarray(ref["gc_tokens"])).sum())
    assert np.array_equal(result.gc.slot_valid, ref["gc_valid"]), label
    scalars = {"router_probability": g.router_probability, "q_mu": g.q_mu,
               "q_zero": g.q_zero}
    for name, value in scalars.items():
        record(name, abs(float(value) - float(ref[name])))
    record("gc_confidence", np.abs(np.asarray(result.gc.confidence) -
                                   ref["gc_confidence"]).max())
    magnitude = np.zeros_like(ref["gc_magnitude"])
    for view, values in result.gc.magnitude_maps.items():
        v = gcvla_ref.VIEW_NAMES.index(view)
        magnitude[v * 100:(v + 1) * 100] = values.ravel()
    present = np.asarray(ref["gc_valid"], bool)
    record("gc_magnitude",
           np.abs(magnitude - ref["gc_magnitude"])[present].max())
    if not flipped:
        # A flipped decision changes the correction: what follows it is
        # another answer, not a rounded one.
        record("correction_inf_norm", abs(g.correction_inf_norm -
                                          float(ref["correction_inf_norm"])))
        record("action_chunk", np.abs(np.asarray(result.raw_actions) -
                                      ref["action_chunk"]).max())
        _, _, h_flow, chunk = episode_state_fields(result.next_state)
        record("next_h_flow", np.abs(np.asarray(h_flow) -
                                     ref["next_h_flow"]).max())
        ref_chunk = np.asarray(ref["next_previous_chunk"])
        std = np.asarray(config.action_std)[result.physical_dims]
        record("next_previous_chunk", np.abs(
            (chunk.reshape(ref_chunk.shape) - ref_chunk) * std).max())
    for name, value in out.items():
        if name == "gc_tokens_differing":
            continue
        error, bound = value
        assert error <= bound, f"{label}: {name} differs by {error} > {bound}"
    if not tokens_equal:
        # A GC token is an argmax: it may flip only where the fp32
        # probabilities of the two codes lie within twice the confidence
        # bound of each other (each moved by at most the bound).
        served = np.asarray(result.gc.tokens)
        expected = np.asarray(ref["gc_tokens"])
        for slot in np.flatnonzero(served != expected):
            gap = (gc_probs[slot, expected[slot]] -
                   gc_probs[slot, served[slot]])
            assert gap <= 2 * bounds["gc_confidence"], \
                f"{label}: GC slot {slot} flipped at an fp32 gap of {gap}"
    out["flipped_decision"] = bool(flipped)
    return out


def metrics_text(server):
    url = f"http://127.0.0.1:{server.metrics_port}/metrics"
    with urllib.request.urlopen(url, timeout=10) as reply:
        return reply.read().decode()


def run_cases(client, policy, config, fingerprint, package_label):
    record = {}
    largest = {}
    # The reference's GC probabilities (300 x K) of the replan just run.
    logits = []
    hook = policy.model.gc_head.proj.register_forward_hook(
        lambda module, inputs, output: logits.append(output))
    for name, images, state, text, options in parity_cases():
        result = client.act(f"bf16-{name}", images, state, text,
                            diagnostics="full", **options)
        assert result.model_fingerprint == fingerprint
        logits.clear()
        ref = policy.replan(reference_observation(images, state, text,
                                                  options))
        gc_probs = logits[-1][0].softmax(-1).numpy()
        errors = compare_bf16(result, ref, config, options["seed"], name,
                              gc_probs)
        record[name] = {k: (v if not isinstance(v, tuple) else
                            {"error": v[0], "bound": v[1]})
                        for k, v in errors.items()}
        chunk = errors.get("action_chunk")
        if chunk:
            largest[name] = chunk
    for name, (error, bound) in sorted(largest.items()):
        record_note(f"bf16 {package_label} {name}: |chunk - fp32| "
                    f"{error:.3g} (bound {bound:.3g}, {error / bound:.1%})")
    hook.remove()
    return record


@pytest.mark.parametrize("which", ["tiny", "random"])
def test_bf16_serves_within_the_bound_of_the_fp32_reference(
        which, tiny_package, reference, random_package, start_server):
    torch.set_num_threads(1)
    if which == "tiny":
        policy, package = reference
        directory, config = tiny_package, package.config
    else:
        directory, _, config = random_package
        policy, package = gcvla_ref.load_policy(directory)
    served = start_server("--model_dir", directory, "--precision", "bf16",
                          "--intra_op_threads", "1",
                          "--metrics_address=127.0.0.1:0")
    assert "precision bf16" in served.log()
    with gcvla_client.PolicyClient(served.address, timeout=60) as client:
        info = client.model_info()
        assert info.precision == "bf16"
        assert info.fingerprint == package.fingerprint
        record = run_cases(client, policy, config, package.fingerprint,
                           which)
    text = metrics_text(served)
    assert 'precision="bf16"} 1' in text
    assert 'precision="fp32"' not in text
    # bf16 really served: some answer is not the fp32 one.
    assert max(r["action_chunk"]["error"] for r in record.values()
               if "action_chunk" in r) > 1e-6
    path = os.environ.get("GCVLA_PRECISION_RECORD")
    if path:
        with open(f"{path}.{which}.json", "w") as f:
            json.dump({"package": which, "config": config.name,
                       "unit_roundoff": UNIT_ROUNDOFF, "tail": TAIL,
                       "vlm_stages": vlm_stages(config),
                       "velocity_stages": velocity_stages(config),
                       "cases": record}, f, indent=1, sort_keys=True)


def test_fp32_is_the_default_and_says_so(server):
    with gcvla_client.PolicyClient(server.address, timeout=60) as client:
        assert client.model_info().precision == "fp32"


def test_bad_precision_flag_is_refused_naming_it(server_binary):
    run = subprocess.run([server_binary, "--listen", "127.0.0.1:0",
                          "--precision", "fp16"], capture_output=True,
                         timeout=60)
    assert run.returncode == 1
    assert (b'--precision: precision "fp16" is not one of "fp32", "bf16"'
            in run.stderr)


def test_bf16_export_is_gcvla_model_convert(random_package, model_binary,
                                            work_dir):
    fp32_dir, state, config = random_package
    exported = os.path.join(work_dir, "precision-exported-bf16")
    fingerprint = export_package(state, config, exported, precision="bf16")
    converted = os.path.join(work_dir, "precision-converted-bf16")
    run = subprocess.run([model_binary, "convert", fp32_dir, "--precision",
                          "bf16", "--out", converted], capture_output=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    assert fingerprint.encode() in run.stdout
    for name in FILES:
        with open(os.path.join(exported, name), "rb") as a, \
                open(os.path.join(converted, name), "rb") as b:
            assert a.read() == b.read(), name
    # BF16 exactly where a bf16 server multiplies in bf16; read back
    # (widened) as the rounded fp32 values.
    with open(os.path.join(exported, "model.safetensors"), "rb") as f:
        data = f.read()
    (header_len,) = np.frombuffer(data[:8], "<u8")
    header = json.loads(data[8:8 + int(header_len)])
    bf16_names = set(gcvla_ref.GcvlaPolicy(config).bf16_tensor_names())
    assert len(bf16_names) > 20
    for name, entry in header.items():
        if name != "__metadata__":
            assert entry["dtype"] == ("BF16" if name in bf16_names else
                                      "F32"), name
    package = gcvla_ref.read_package(exported)
    for name, value in state.items():
        dtype = "BF16" if name in bf16_names else "F32"
        expected = safetensors_np.round_to(value.numpy(), dtype)
        assert np.array_equal(package.tensors[name], expected), name
    # And back to fp32: every tensor F32, the bf16 values widened.
    back = os.path.join(work_dir, "precision-back-fp32")
    run = subprocess.run([model_binary, "convert", exported, "--precision",
                          "fp32", "--out", back], capture_output=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    widened = gcvla_ref.read_package(back)
    for name in state:
        assert widened.tensors[name].dtype == np.float32
        assert np.array_equal(widened.tensors[name], package.tensors[name])


def test_a_bf16_package_serves_in_fp32_as_the_reference_reads_it(
        random_package, start_server, work_dir):
    _, state, config = random_package
    exported = os.path.join(work_dir, "precision-bf16-for-fp32")
    fingerprint = export_package(state, config, exported, precision="bf16")
    torch.set_num_threads(1)
    policy, package = gcvla_ref.load_policy(exported)
    served = start_server("--model_dir", exported, "--intra_op_threads", "1")
    with gcvla_client.PolicyClient(served.address, timeout=60) as client:
        assert client.model_info().precision == "fp32"
        for name, images, st, text, options in parity_cases()[:4]:
            result = client.act(f"widened-{name}", images, st, text,
                                diagnostics="full", **options)
            ref = policy.replan(reference_observation(images, st, text,
                                                      options))
            compare(result, ref, fingerprint, lambda *_: None, name,
                    action_std=config.action_std)


def test_export_takes_a_bf16_state_dict_and_refuses_bad_precision(
        random_package, work_dir):
    _, state, config = random_package
    halved = {k: v.to(torch.bfloat16) for k, v in state.items()}
    out = os.path.join(work_dir, "precision-from-bf16-state")
    export_package(halved, config, out, precision="bf16")
    package = gcvla_ref.read_package(out)
    for name, value in halved.items():
        assert np.array_equal(package.tensors[name],
                              value.to(torch.float32).numpy()), name
    with pytest.raises(ValueError, match="precision 'fp16' is not one of"):
        export_package(state, config, out, precision="fp16")
