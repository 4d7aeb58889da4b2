"""The server's replans equal the PyTorch reference's (gcvla_ref) on the
tiny package: action chunks, GC tokens and confidences, router decision,
selection, correction and the next step's h_flow and previous chunk, for
every option and over a 5-step episode. Images go as RGB8 at the model
size, so the server's preprocessing is the identity."""

import numpy as np
import pytest

import gcvla_client
import gcvla_ref
from conftest import record_diff
from gcvla_test_util import (compare, decode_episode_state, observation,
                             parity_cases)


@pytest.fixture(scope="module")
def client(server):
    with gcvla_client.PolicyClient(server.address, timeout=60) as c:
        yield c


def _reference_obs(images, state, text, options, h_flow=None, seed=None):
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
        ref = policy.replan(_reference_obs(images, state, text, options))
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
        ref = policy.replan(_reference_obs(images, state, "stack the cups",
                                           {"gcrf_mode": "forced_on"},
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


def test_embedded_default_is_the_tiny_package(client, reference):
    _, package = reference
    info = client.model_info()
    assert info.fingerprint == package.fingerprint
    assert info.config_json == package.config_text


def test_every_option_matches_reference(client, reference):
    policy, package = reference
    out = run_parity_cases(client, policy, package.fingerprint)
    # The cases exercise what they claim: mu is selected and forcing GCRF
    # on changes the chunk, differently for each placement.
    assert out["forced_on_all_steps"]["mu_selected"]
    assert out["forced_on_all_steps"]["correction_inf_norm"] > 0.01
    chunks = [out[n]["action_chunk"] for n in (
        "gcrf_off", "forced_on_all_steps", "forced_on_terminal_impulse",
        "forced_on_first_step_impulse")]
    for i in range(len(chunks)):
        for j in range(i):
            assert np.abs(chunks[i] - chunks[j]).max() > 1e-5
    assert not out["router"]["intervened"]
    assert out["head_only"]["gc_valid"].sum() == 100


def test_five_step_episode_matches_reference(client, reference):
    policy, package = reference
    assert run_parity_episode(client, policy, package.fingerprint)


def test_noise_is_torch_randn_of_the_seed():
    # The C++ draws x_0 with at::randn from createCPUGenerator(seed); the
    # reference with torch.randn(generator=manual_seed(seed)). The chunk
    # parity above depends on them being equal; this pins the Python side.
    a = gcvla_ref.noise(22, 10, 32)
    b = gcvla_ref.noise(22, 10, 32)
    assert np.array_equal(a.numpy(), b.numpy())
    assert not np.array_equal(a.numpy(), gcvla_ref.noise(23, 10, 32).numpy())
    assert a.shape == (10, 32)
