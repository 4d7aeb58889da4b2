"""export_package: PyTorch state dict + config -> a package the server
loads. The init weights re-exported give a byte-identical package (same
fingerprint); random weights exported from PyTorch pass `gcvla-model
verify`, serve with `--model_dir`, and keep exact parity."""

import filecmp
import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import torch

import gcvla_client
import gcvla_ref
from gcvla_ref.export_package import export_package, random_state_dict
from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import observation
from gcvla_testing.parity import run_parity_cases, run_parity_episode

FILES = ("config.json", "model.safetensors", "manifest.json")


def _tiny_config(**changes):
    with open(os.path.join(REPO, "models/configs/tiny.json")) as f:
        config = json.load(f)
    config.update(changes)
    return config


def test_config_to_json_is_the_canonical_form(tiny_package):
    for path in (os.path.join(REPO, "models/configs/tiny.json"),
                 os.path.join(tiny_package, "config.json")):
        with open(path, encoding="utf-8") as f:
            text = f.read()
        assert gcvla_ref.ModelConfig.from_json_text(text).to_json() == text
    config = _tiny_config()
    config["gcrf"]["selection_margin"] = 0  # an int where a float goes
    config["normalization"]["action_std"][0] = 0.1
    text = gcvla_ref.ModelConfig.from_json_dict(config).to_json()
    assert '"selection_margin": 0.0\n' in text
    assert '      0.1,\n' in text


def test_reexported_init_weights_are_byte_identical(reference, tiny_package,
                                                    work_dir):
    policy, package = reference
    out = os.path.join(work_dir, "tiny-reexported")
    fingerprint = export_package(policy.model.state_dict(), package.config,
                                 out)
    assert fingerprint == package.fingerprint
    for name in FILES:
        assert filecmp.cmp(os.path.join(out, name),
                           os.path.join(tiny_package, name), shallow=False)


def test_state_dict_keys_are_the_package_tensor_names(reference):
    policy, package = reference
    keys = set(policy.model.state_dict())
    assert keys == set(package.tensors)
    assert "vlm.blocks.0.attn.q_proj.weight" in keys
    assert not any(k.endswith(("physical_mask", "state_mean", "action_std"))
                   for k in keys)


def test_export_refuses_a_bad_state_dict(reference, work_dir):
    policy, package = reference
    state = dict(policy.model.state_dict())
    out = os.path.join(work_dir, "refused")
    missing = dict(state)
    del missing["gcrf.value.fc2.bias"]
    with pytest.raises(ValueError, match="missing tensor 'gcrf.value.fc2.bias'"):
        export_package(missing, package.config, out)
    wrong = dict(state, **{"vlm.text_pos": torch.zeros(31, 64)})
    with pytest.raises(ValueError, match="'vlm.text_pos' has shape"):
        export_package(wrong, package.config, out)
    double = dict(state, **{"vlm.text_pos": state["vlm.text_pos"].double()})
    with pytest.raises(ValueError, match="torch.float32"):
        export_package(double, package.config, out)
    extra = dict(state, **{"vlm.extra": torch.zeros(1)})
    with pytest.raises(ValueError, match="unexpected tensor 'vlm.extra'"):
        export_package(extra, package.config, out)
    assert not os.path.exists(out)


def test_tampered_package_is_refused(tiny_package, model_binary, work_dir):
    bad = os.path.join(work_dir, "tampered")
    shutil.copytree(tiny_package, bad)
    with open(os.path.join(bad, "model.safetensors"), "r+b") as f:
        f.seek(-3, os.SEEK_END)
        f.write(b"\x00\x01\x02")
    with pytest.raises(gcvla_ref.PackageError,
                       match="checksum mismatch for model.safetensors"):
        gcvla_ref.read_package(bad)
    verify = subprocess.run([model_binary, "verify", bad], capture_output=True,
                            timeout=120)
    assert verify.returncode != 0
    assert b"checksum mismatch for model.safetensors" in verify.stderr


@pytest.fixture(scope="module")
def pytorch_package(work_dir):
    # A non-zero margin and another threshold, so the selection rule and
    # the router are exercised away from the tiny defaults.
    raw = _tiny_config(name="tiny-pytorch")
    raw["gcrf"].update(selection_margin=-0.002, router_threshold=0.54)
    config = gcvla_ref.ModelConfig.from_json_dict(raw)
    out = os.path.join(work_dir, "tiny-pytorch")
    fingerprint = export_package(random_state_dict(config, seed=3), config,
                                 out)
    return out, fingerprint


def test_pytorch_package_verifies_serves_and_matches(
        pytorch_package, model_binary, start_server, server):
    out, fingerprint = pytorch_package
    verify = subprocess.run([model_binary, "verify", out], capture_output=True,
                            timeout=120)
    assert verify.returncode == 0, verify.stderr
    assert fingerprint.encode() in verify.stdout
    torch.set_num_threads(1)
    policy, package = gcvla_ref.load_policy(out)
    assert package.fingerprint == fingerprint
    served = start_server("--model_dir", out, "--intra_op_threads", "1")
    with gcvla_client.PolicyClient(served.address, timeout=60) as client:
        info = client.model_info()
        assert (info.config_name, info.fingerprint) == ("tiny-pytorch",
                                                        fingerprint)
        outputs = run_parity_cases(client, policy, fingerprint)
        run_parity_episode(client, policy, fingerprint, steps=3)
        # Random weights exercise what the tiny init cannot: the router
        # fires on its own (and not always), and the reader (zero-initialized
        # in tiny) acts.
        assert not outputs["router"]["intervened"]
        routed = outputs["long_utf8_instruction_truncated"]
        assert routed["intervened"] and routed["mu_selected"]
        assert routed["correction_inf_norm"] > 0.01
        full = outputs["forced_on_all_steps"]["action_chunk"]
        for mode in ("removed", "head_slots_only", "wrist_slots_only"):
            assert np.abs(outputs[f"reader_{mode}"]["action_chunk"] -
                          full).max() > 1e-4
        # An EpisodeState from the tiny server belongs to another model.
        images, state = observation(5)
        with gcvla_client.PolicyClient(server.address, timeout=60) as tiny:
            blob = tiny.act("cross-model", images, state).next_state
        with pytest.raises(gcvla_client.FailedPrecondition) as e:
            client.act("cross-model", images, state, episode_state=blob)
        assert "start a new episode" in e.value.message


def test_export_cli_writes_a_package(work_dir):
    out = os.path.join(work_dir, "cli-export")
    run = subprocess.run(
        ["/usr/bin/python3", "-m", "gcvla_ref.export_package", "--config",
         os.path.join(REPO, "models/configs/tiny.json"), "--random_seed", "1",
         "--out", out], capture_output=True, timeout=120,
        env=dict(os.environ, PYTHONPATH=os.path.join(REPO, "models/python")))
    assert run.returncode == 0, run.stderr
    package = gcvla_ref.read_package(out)
    assert package.fingerprint.encode() in run.stdout
    assert len(package.tensors) == 174


def test_floats_print_as_nlohmann_prints_them():
    # nlohmann::json(double).dump() for each value, recorded from the C++.
    from gcvla_ref.canonical_json import dumps_compact, shortest_float32
    expected = {0.05: "0.05", 1e-4: "0.0001", 1e-5: "1e-05",
                1.5e-5: "1.5e-05", 1e15: "1e+15", 1e16: "1e+16",
                123456.0: "123456.0", -0.0: "-0.0", 12345678.0: "12345678.0",
                1.5e15: "1.5e+15", 0.00012: "0.00012",
                3.4028235e+38: "3.4028235e+38"}
    for value, text in expected.items():
        assert dumps_compact(shortest_float32(value)) == text, value
    assert dumps_compact(shortest_float32(0.1)) == "0.1"  # not 0.10000000149
