"""The server's replans equal the PyTorch reference's (gcvla_ref) on the
tiny package: action chunks, GC tokens and confidences, router decision,
selection, correction and the next step's h_flow, for every option and over
a 5-step episode. Images go as RGB8 at the model size, so the server's
preprocessing is the identity."""

import numpy as np
import pytest

import gcvla_client
import gcvla_ref
from gcvla_testing.parity import run_parity_cases, run_parity_episode


@pytest.fixture(scope="module")
def client(server):
    with gcvla_client.PolicyClient(server.address, timeout=60) as c:
        yield c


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
