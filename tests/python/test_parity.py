"""The server's replans equal the PyTorch reference's (gcvla_ref) on the
tiny package: action chunks, GC tokens and confidences, router decision,
selection, correction and the next step's h_flow and previous chunk, for
every option and over a 5-step episode; and real-time chunking in mixed
batches (every RTC mode beside rows without it, every GCRF mode and
placement) on a tiny package trained, by its config, for prefix mode.
Images go as RGB8 at the model size, so the server's preprocessing is the
identity."""

import concurrent.futures
import os
import subprocess

import grpc
import numpy as np
import pytest

import gcvla_client
import gcvla_ref
from gcvla_client import types
from gcvla_client._stubs import policy_pb2 as pb
from gcvla_client._stubs import policy_pb2_grpc as pb_grpc
from gcvla_testing.episode_state import episode_state_previous_chunk
from gcvla_testing.fixtures import REPO, record_diff
from gcvla_testing.observations import observation
from gcvla_testing.parity import (FLOAT_TOLERANCE, compare, rtc_package_config,
                                  run_parity_cases, run_parity_episode)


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


# ---- real-time chunking ---------------------------------------------------

# Guidance adds a backward pass through the action expert per flow step,
# whose sums the server (fused attention, chunked scores) and the reference
# order differently: the contract for RTC rows is 1e-5.
RTC_TOLERANCE = max(FLOAT_TOLERANCE, 1e-5)

# (name, gcrf_mode, placement, rtc mode, s, d, beta): one mixed batch.
RTC_CASES = [
    ("guided_router", "router", "all_steps", "guided", 3, 2, 0.0),
    ("guided_forced_all_steps", "forced_on", "all_steps", "guided", 4, 2, 2.0),
    ("guided_forced_first_step", "forced_on", "first_step_impulse", "guided",
     2, 1, 10.0),
    ("guided_forced_terminal", "forced_on", "terminal_impulse", "guided", 5,
     3, 5.0),
    ("guided_off_no_delay", "off", "all_steps", "guided", 0, 0, 0.0),
    ("hard_forced_all_steps", "forced_on", "all_steps", "guided_hard", 3, 3,
     0.0),
    ("hard_forced_terminal", "forced_on", "terminal_impulse", "guided_hard",
     2, 2, 1.0),
    ("prefix_router", "router", "all_steps", "prefix", 4, 3, 0.0),
    ("prefix_forced_first_step", "forced_on", "first_step_impulse", "prefix",
     3, 2, 0.0),
    ("prefix_forced_terminal", "forced_on", "terminal_impulse", "prefix", 5,
     1, 0.0),
    ("off_forced_all_steps", "forced_on", "all_steps", "off", 3, 2, 0.0),
    ("off_router_first_step", "router", "first_step_impulse", "off", 0, 0,
     0.0),
]
RTC_MODE_VALUES = types.enum_names(pb.RtcMode.DESCRIPTOR)


@pytest.fixture(scope="module")
def rtc_package(model_binary, work_dir):
    """tiny's weights (seed 0) under a config that says it was trained for
    prefix mode (its weights were not: the mechanics do not care)."""
    config = os.path.join(work_dir, "tiny_rtc.json")
    with open(config, "w") as f:
        f.write(rtc_package_config(REPO, max_delay_steps=3))
    out = os.path.join(work_dir, "tiny_rtc")
    if not os.path.exists(out):
        subprocess.run([model_binary, "init", "--config", config, "--seed",
                        "0", "--out", out], check=True, capture_output=True,
                       timeout=120)
    return out


@pytest.fixture(scope="module")
def batching_server(start_server, rtc_package):
    """Batches close only when all RTC_CASES are queued: one mixed batch."""
    return start_server("--model_dir", rtc_package, "--intra_op_threads", "1",
                        "--batching", "fixed_delay", "--max_batch_size",
                        str(len(RTC_CASES)), "--max_queue_delay_us",
                        "20000000")


def _rtc_request(client, name, images, state, gcrf_mode, placement, mode, s,
                 d, beta, seed, episode_state):
    request = client.build_request(
        f"rtc-{name}", images, state, "stack the cups", episode_state,
        seed=seed, gcrf_mode=gcrf_mode, placement=placement,
        diagnostics="full")
    request.options.rtc.CopyFrom(pb.RtcOptions(
        mode=RTC_MODE_VALUES[mode], executed_steps=s, delay_steps=d,
        max_guidance_weight=beta))
    return request


def _act_together(address, requests):
    """All requests at once, raw responses in order (they share a batch)."""
    with grpc.insecure_channel(address) as channel:
        stub = pb_grpc.PolicyServiceStub(channel)
        with concurrent.futures.ThreadPoolExecutor(len(requests)) as pool:
            futures = [pool.submit(stub.Act, r, timeout=120)
                       for r in requests]
            return [f.result() for f in futures]


def _rtc_step(client, address, policy, images, state, seed, states,
              histories):
    """One step of every case as one mixed batch on the server and in the
    reference; `histories` are the reference's (h_flow, previous chunk) of
    each case, carried by hand. -> (raw responses, reference outputs)."""
    requests, observations = [], []
    for (name, gcrf, placement, mode, s, d, beta), blob, (h_flow, chunk) in \
            zip(RTC_CASES, states, histories):
        requests.append(_rtc_request(client, name, images, state, gcrf,
                                     placement, mode, s, d, beta, seed, blob))
        observations.append(gcvla_ref.Observation(
            images=images, state=state, instruction="stack the cups",
            seed=seed, gcrf_mode=gcrf, placement=placement, rtc_mode=mode,
            executed_steps=s, delay_steps=d, max_guidance_weight=beta,
            previous_chunk=chunk, h_flow=h_flow))
    responses = _act_together(address, requests)
    return responses, policy.replan_batch(observations)


def _compare_rtc(response, ref, config, fingerprint, label):
    result = types.ActResult.from_proto(response)
    compare(result, ref, fingerprint, record_diff, label, RTC_TOLERANCE,
            config.action_std)
    rtc = response.rtc
    assert rtc.applied == bool(ref["rtc_applied"]), label
    for name in ("prefix_max_abs_error", "overlap_rms_error",
                 "guidance_weight_max"):
        diff = abs(getattr(rtc, name) - float(ref["rtc_" + name]))
        record_diff("rtc_" + name, diff)
        assert diff <= RTC_TOLERANCE, f"{label}: rtc.{name} differs by {diff}"


def test_rtc_in_mixed_batches_matches_reference(batching_server,
                                                rtc_package):
    policy, package = gcvla_ref.load_policy(rtc_package)
    with gcvla_client.PolicyClient(batching_server.address,
                                   timeout=120) as client:
        # Step 0 asks for RTC too, and has no previous chunk: not applied.
        images, state = observation(122)
        responses, refs = _rtc_step(
            client, batching_server.address, policy, images, state, 22,
            [b""] * len(RTC_CASES), [(None, None)] * len(RTC_CASES))
        for case, response, ref in zip(RTC_CASES, responses, refs):
            assert response.timing.batch_size == len(RTC_CASES)
            assert not response.rtc.applied
            _compare_rtc(response, ref, package.config, package.fingerprint,
                         f"{case[0]} step 0")
        # Step 1: the previous chunk comes from the state on the server and
        # from the reference's own step 0 here.
        states = [r.next_state.blob for r in responses]
        histories = [(ref["next_h_flow"], ref["next_previous_chunk"])
                     for ref in refs]
        # The same scene again, another x_0: on it every forced-on row's
        # Q(c, mu) > Q(c, 0), so the GCRF residual enters the guidance.
        responses, refs = _rtc_step(client, batching_server.address, policy,
                                    images, state, 24, states, histories)
    by_name = {}
    for case, response, ref in zip(RTC_CASES, responses, refs):
        name, _, _, mode, s, d, beta = case
        assert response.timing.batch_size == len(RTC_CASES)
        assert response.step == 1
        _compare_rtc(response, ref, package.config, package.fingerprint,
                     f"{name} step 1")
        assert response.rtc.applied == (mode != "off"), name
        if mode != "off":
            assert (response.rtc.executed_steps,
                    response.rtc.delay_steps) == (s, d), name
        by_name[name] = (response, ref)
    # The cases exercise what they claim: the correction is applied, the
    # guided rows use their beta (10 by default), PREFIX rows hold Y.
    for name, (_, ref) in by_name.items():
        if "forced" in name:
            assert ref["correction_inf_norm"] > 0.01, name
    assert by_name["guided_router"][0].rtc.guidance_weight_max == 10.0
    assert by_name["guided_forced_all_steps"][0].rtc.guidance_weight_max == 2.0
    for name in ("prefix_router", "prefix_forced_first_step",
                 "prefix_forced_terminal"):
        assert by_name[name][0].rtc.prefix_max_abs_error == 0.0, name
        assert by_name[name][0].rtc.overlap_rms_error > 0.0, name
    # The next state carries this answer's chunk, x_N on the physical dims.
    for name, (response, ref) in by_name.items():
        chunk = episode_state_previous_chunk(response.next_state.blob)
        assert np.abs(chunk - ref["final_x"][:, :7].ravel()).max() <= \
            RTC_TOLERANCE, name


@pytest.mark.parametrize("kernel", ["openblas", "onednn"])
def test_every_option_matches_reference_on_each_fp32_kernel(
        kernel, start_server, reference):
    """--fp32_matmul forced each way (the default, auto, mixes the two by
    product size): both stay within the parity tolerances of the fp32
    reference."""
    served = start_server("--intra_op_threads", "1", "--fp32_matmul", kernel)
    assert f"fp32 matmul kernel {kernel}\n" in served.log()
    policy, package = reference
    with gcvla_client.PolicyClient(served.address, timeout=60) as c:
        run_parity_cases(c, policy, package.fingerprint)


def test_bad_fp32_matmul_flag_is_refused_naming_it(server_binary):
    run = subprocess.run([server_binary, "--listen", "127.0.0.1:0",
                          "--fp32_matmul", "mkl"], capture_output=True,
                         timeout=60)
    assert run.returncode == 1
    assert (b"--fp32_matmul: fp32_matmul must be auto, openblas or onednn, "
            b"got 'mkl'" in run.stderr)
