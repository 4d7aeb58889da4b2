"""Real-time chunking in the PyTorch reference (gcvla_ref) on its own: the
config.json "rtc" section read as strictly as models/model_config.cc reads
it (same messages as tests/models/config_test.cc) and written byte for byte
as gcvla-model writes it, the paper's weights, the per-token flow time a
trainer uses, and the guided and prefix modes' defining properties."""

import json
import math
import os
import subprocess

import numpy as np
import pytest
import torch

import gcvla_ref
from gcvla_ref import ConfigError, ModelConfig
from gcvla_ref import model as m
from gcvla_ref.export_package import random_state_dict
from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import observation
from gcvla_testing.parity import rtc_package_config


def _tiny(**rtc):
    with open(os.path.join(REPO, "models/configs/tiny.json")) as f:
        config = json.load(f)
    if rtc:
        config["rtc"] = rtc
    return config


def _refusal(config):
    with pytest.raises(ConfigError) as error:
        ModelConfig.from_json_dict(config)
    return str(error.value)


def test_no_rtc_section_means_the_defaults_and_writes_none():
    config = ModelConfig.from_json_dict(_tiny())
    assert config.rtc is None
    assert config.rtc_settings == {"max_guidance_weight": 10.0,
                                   "prefix_trained": False,
                                   "prefix_max_delay_steps": 0}
    with open(os.path.join(REPO, "models/configs/tiny.json")) as f:
        assert config.to_json() == f.read()  # shipped bytes unchanged


@pytest.mark.parametrize("edit,message", [
    (dict(beta=5), "unknown key rtc.beta"),
    (dict(prefix_trained=None), "rtc.prefix_trained is missing"),
    (dict(max_guidance_weight=0), "rtc.max_guidance_weight=0.0 must be in "
     "(0.0, 1000.0]"),
    (dict(prefix_trained=1), "rtc.prefix_trained must be true or false, "
     "got 1"),
    (dict(prefix_max_delay_steps=11), "rtc.prefix_max_delay_steps=11 must be "
     "in [0, 10]"),
    (dict(prefix_max_delay_steps=0), "rtc.prefix_max_delay_steps=0 must be "
     ">= 1 when rtc.prefix_trained=true"),
    (dict(prefix_trained=False), "rtc.prefix_max_delay_steps=3 must be 0 "
     "when rtc.prefix_trained=false"),
])
def test_a_bad_rtc_section_is_refused_naming_the_key(edit, message):
    rtc = {"max_guidance_weight": 10, "prefix_trained": True,
           "prefix_max_delay_steps": 3}
    for key, value in edit.items():
        if value is None:
            del rtc[key]
        else:
            rtc[key] = value
    assert _refusal(_tiny(**rtc)) == "config.json: " + message


def test_rtc_section_is_written_as_the_cpp_writes_it(model_binary, tmp_path):
    text = rtc_package_config(REPO, max_delay_steps=4, max_guidance_weight=5.5)
    (tmp_path / "config.json").write_text(text)
    subprocess.run([model_binary, "init", "--config",
                    str(tmp_path / "config.json"), "--seed", "0", "--out",
                    str(tmp_path / "pkg")], check=True, capture_output=True,
                   timeout=120)
    package = gcvla_ref.read_package(str(tmp_path / "pkg"))
    assert package.config.rtc == {"max_guidance_weight": 5.5,
                                  "prefix_trained": True,
                                  "prefix_max_delay_steps": 4}
    assert package.config.to_json() == package.config_text
    assert ('  "rtc": {\n    "max_guidance_weight": 5.5,\n'
            '    "prefix_max_delay_steps": 4,\n'
            '    "prefix_trained": true\n  },\n') in package.config_text


def test_weights_reproduce_the_papers_worked_example():
    w = m.rtc_prefix_weights(m.RTC_GUIDED, 50, 25, 5)
    assert w[:5] == [1.0] * 5
    # As the issue quotes them, to their two digits (eq. 5 gives 0.8824,
    # 0.7747, 0.6767: the quoted 0.78 is 0.7747 rounded up).
    assert w[5:8] == pytest.approx([0.88, 0.78, 0.68], abs=0.01)
    assert w[6] == pytest.approx(0.7747, abs=5e-5)
    for i in range(5, 25):
        c = (50 - 25 - i) / (50 - 25 - 5 + 1)
        assert w[i] == pytest.approx(c * (math.exp(c) - 1) / (math.e - 1),
                                     abs=1e-12)
    assert w[25:] == [0.0] * 25
    assert m.rtc_prefix_weights(m.RTC_GUIDED_HARD, 10, 4, 2) == \
        [1.0, 1.0] + [0.0] * 8
    assert m.rtc_prefix_weights(m.RTC_PREFIX, 10, 4, 2) == [0.0] * 10


def test_guidance_weight_cap_is_the_papers():
    assert m.guidance_weight_cap(0.0) == math.inf
    for k in range(1, 10):
        tau = k / 10
        r2 = (1 - tau) ** 2 / (tau ** 2 + (1 - tau) ** 2)
        assert m.guidance_weight_cap(tau) == pytest.approx(
            (1 - tau) / (tau * r2), rel=1e-12)
    assert m.guidance_weight_cap(0.5) == pytest.approx(2.0)


@pytest.fixture(scope="module")
def policy():
    torch.set_num_threads(1)
    config = ModelConfig.from_json_dict(_tiny(
        max_guidance_weight=10, prefix_trained=True, prefix_max_delay_steps=3))
    model = m.GcvlaPolicy(config)
    model.load_state_dict(random_state_dict(config, 0))
    return gcvla_ref.ReferencePolicy(model)


def _obs(**options):
    images, state = observation(9)
    options.setdefault("seed", 4)
    return gcvla_ref.Observation(images=images, state=state,
                                 gcrf_mode="forced_on", **options)


def test_per_token_flow_time_at_the_step_time_is_the_step_velocity(policy):
    model = policy.model
    batch = gcvla_ref.build_batch(policy.config, [_obs(), _obs(seed=5)])
    with torch.inference_mode():
        _, _, prefix = model.encode_prefix(batch)
        x = batch["noise"]
        expert = model.action_expert
        for k in range(10):
            tau = k / 10
            v = expert.velocity(x, tau, prefix, model.reader)
            per_token = torch.full(x.shape[:2], tau, dtype=torch.float64)
            per_row = torch.full(x.shape[:1], tau, dtype=torch.float64)
            for t in (per_token, per_row):
                diff = expert.velocity(x, t, prefix, model.reader) - v
                assert diff.abs().max() <= 1e-6
            # A clean token (tau_i = 1) changes the chunk's velocity.
            clean = per_token.clone()
            clean[:, 0] = 1.0
            diff = expert.velocity(x, clean, prefix, model.reader) - v
            assert diff.abs().max() > 1e-4


def test_guided_machinery_with_zero_weights_is_mode_off(policy):
    first = policy.replan(_obs())
    obs = [_obs(rtc_mode="guided", executed_steps=3, delay_steps=2,
                previous_chunk=first["next_previous_chunk"]),
           _obs(seed=6)]
    batch = gcvla_ref.build_batch(policy.config, obs)
    batch["rtc"]["weight"].zero_()
    zero = policy.model.act(batch)
    batch["rtc"]["mode"].zero_()
    off = policy.model.act(batch)
    assert torch.equal(zero["final_x"], off["final_x"])
    assert float(zero["rtc_guidance_weight_max"][0]) == 10.0


def test_larger_beta_pulls_the_prefix_closer(policy):
    first = policy.replan(_obs())
    errors = [float(policy.replan(_obs(
        rtc_mode="guided", executed_steps=3, delay_steps=2,
        max_guidance_weight=beta, previous_chunk=first["next_previous_chunk"],
        seed=7))["rtc_prefix_max_abs_error"]) for beta in (0.5, 2.0, 10.0)]
    assert errors[0] > errors[1] > errors[2]


def test_prefix_rows_hold_the_previous_actions(policy):
    first = policy.replan(_obs())
    out = policy.replan(_obs(rtc_mode="prefix", executed_steps=4,
                             delay_steps=3,
                             previous_chunk=first["next_previous_chunk"]))
    assert np.array_equal(out["final_x"][:3, :7],
                          first["next_previous_chunk"][4:7])
    assert float(out["rtc_prefix_max_abs_error"]) == 0.0
    assert bool(out["rtc_applied"])
