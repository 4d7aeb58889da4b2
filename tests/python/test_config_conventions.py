"""config.json's "conventions" section in the Python reference: the same
values accepted and the same messages as models/model_config.cc (pinned in
tests/models/config_test.cc), a package without the section refused, and
an existing package's weights repackaged under a config that states it.
Pure Python: no server and no C++ binary."""

import json
import os

import pytest

from gcvla_testing.fixtures import REPO
from gcvla_ref import ConfigError, ModelConfig, read_package
from gcvla_ref.config import IMPLEMENTED_CONVENTIONS
from gcvla_ref.package import (CONFIG_FILE, MANIFEST_FILE, WEIGHTS_FILE,
                               manifest_json)

IMPLEMENTED = {
    "flow_time": "noise_at_0_data_at_1",
    "v_base_bar": "mean_masked_k0_velocity",
    "h_flow": "projected_mean_masked_x_N_and_mean_b_d",
}


def _shipped(name="tiny"):
    with open(os.path.join(REPO, "models/configs", name + ".json")) as f:
        return json.load(f)


def _refusal(config):
    with pytest.raises(ConfigError) as error:
        ModelConfig.from_json_dict(config)
    return str(error.value)


@pytest.mark.parametrize("name", ["tiny", "small", "base"])
def test_shipped_configs_state_the_implemented_conventions(name):
    raw = _shipped(name)
    assert raw["conventions"] == IMPLEMENTED
    config = ModelConfig.from_json_dict(raw)
    assert (config.flow_time, config.v_base_bar, config.h_flow) == (
        IMPLEMENTED["flow_time"], IMPLEMENTED["v_base_bar"],
        IMPLEMENTED["h_flow"])
    assert {k: v[0] for k, v in IMPLEMENTED_CONVENTIONS.items()} == IMPLEMENTED


def test_to_json_writes_the_section_and_reads_it_back():
    config = ModelConfig.from_json_dict(_shipped())
    text = config.to_json()
    assert ('  "conventions": {\n'
            '    "flow_time": "noise_at_0_data_at_1",\n'
            '    "h_flow": "projected_mean_masked_x_N_and_mean_b_d",\n'
            '    "v_base_bar": "mean_masked_k0_velocity"\n'
            '  },\n') in text
    assert ModelConfig.from_json_text(text) == config


def test_a_config_without_conventions_is_refused_saying_what_to_add():
    raw = _shipped()
    del raw["conventions"]
    assert _refusal(raw) == (
        'config.json: conventions is missing: a package must state the '
        'conventions it was trained under; this server implements '
        '"conventions": {"flow_time":"noise_at_0_data_at_1",'
        '"h_flow":"projected_mean_masked_x_N_and_mean_b_d",'
        '"v_base_bar":"mean_masked_k0_velocity"}')


@pytest.mark.parametrize("key,value,message", [
    ("flow_time", "data_at_0_noise_at_1",
     'conventions.flow_time="data_at_0_noise_at_1" is not implemented; '
     'this server implements "noise_at_0_data_at_1"'),
    ("v_base_bar", "k0_velocity_row_0",
     'conventions.v_base_bar="k0_velocity_row_0" is not implemented; '
     'this server implements "mean_masked_k0_velocity"'),
    ("h_flow", "zeros",
     'conventions.h_flow="zeros" is not implemented; this server '
     'implements "projected_mean_masked_x_N_and_mean_b_d"'),
    ("flow_time", 1, "conventions.flow_time must be a string, got 1"),
    ("tau_schedule", "uniform", "unknown key conventions.tau_schedule"),
])
def test_each_unimplemented_convention_is_refused_naming_the_field(
        key, value, message):
    raw = _shipped()
    raw["conventions"][key] = value
    assert _refusal(raw) == "config.json: " + message


def test_a_malformed_section_is_refused_naming_it():
    raw = _shipped()
    del raw["conventions"]["h_flow"]
    assert _refusal(raw) == "config.json: conventions.h_flow is missing"
    raw = _shipped()
    raw["conventions"] = "v1"
    assert _refusal(raw) == ('config.json: conventions must be an object, '
                             'got "v1"')


def _write_by_hand(directory, config_text, weights=b"\x02\x00\x00\x00\x00"
                   b"\x00\x00\x00{}"):
    """A package whose config.json is exactly `config_text` (no tensors:
    read_package checks the files and the config, not the module tree)."""
    os.makedirs(directory)
    config_bytes = config_text.encode("utf-8")
    for name, data in ((CONFIG_FILE, config_bytes), (WEIGHTS_FILE, weights),
                       (MANIFEST_FILE, manifest_json(config_bytes, weights)
                        .encode("utf-8"))):
        with open(os.path.join(directory, name), "wb") as f:
            f.write(data)


def test_read_package_loads_a_config_with_the_section_and_refuses_one_without(
        tmp_path):
    with open(os.path.join(REPO, "models/configs/tiny.json")) as f:
        tiny_text = f.read()
    _write_by_hand(str(tmp_path / "stated"), tiny_text)
    package = read_package(str(tmp_path / "stated"))
    assert package.config.flow_time == "noise_at_0_data_at_1"
    assert package.config_text == tiny_text

    old = _shipped()
    del old["conventions"]
    _write_by_hand(str(tmp_path / "old"), json.dumps(old, indent=2))
    with pytest.raises(ConfigError, match="conventions is missing"):
        read_package(str(tmp_path / "old"))


def test_repackaging_weights_keeps_them_byte_for_byte(tmp_path):
    pytest.importorskip("torch")
    from gcvla_ref.export_package import (export_package, main,
                                          random_state_dict)
    config_path = os.path.join(REPO, "models/configs/tiny.json")
    config = ModelConfig.from_json_dict(_shipped())
    first = str(tmp_path / "first")
    fingerprint = export_package(random_state_dict(config, seed=5), config,
                                 first)
    again = str(tmp_path / "again")
    assert main(["--config", config_path, "--safetensors",
                 os.path.join(first, WEIGHTS_FILE), "--out", again]) == 0
    assert read_package(again).fingerprint == fingerprint
