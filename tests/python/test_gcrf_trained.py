"""config.json gcrf.trained (#30): a package whose GCRF keeps its
initialization says `"trained": false`, both loaders (models/model_config.cc,
gcvla_ref/config.py) accept it strictly and write it back the same, and the
server then serves a request that leaves its GCRF mode unset with GCRF off,
while an explicit `router` still runs the router. The shipped recipe
package says so; a Stage-4 package does not."""

import json
import os
import subprocess

import numpy as np
import pytest

from gcvla_ref.config import ModelConfig

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TINY = os.path.join(REPO, "models", "configs", "tiny.json")


def _tiny(**gcrf):
    with open(TINY, encoding="utf-8") as f:
        d = json.load(f)
    d["gcrf"].update(gcrf)
    return d


def test_python_loader_reads_and_writes_the_field():
    assert ModelConfig.from_json_dict(_tiny()).gcrf_trained is True
    assert '"trained"' not in ModelConfig.from_json_dict(_tiny()).to_json()
    c = ModelConfig.from_json_dict(_tiny(trained=False))
    assert c.gcrf_trained is False
    assert '"selection_margin": 0.0,\n    "trained": false\n' in c.to_json()
    assert ModelConfig.from_json_dict(_tiny(trained=True)).gcrf_trained
    for bad in (0, "false", None):
        with pytest.raises(ValueError, match="gcrf.trained must be true or "
                           "false"):
            ModelConfig.from_json_dict(_tiny(trained=bad))


def _init(model_binary, tmp_path, name, config):
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(config))
    out = tmp_path / name
    return subprocess.run([model_binary, "init", "--config", str(path),
                           "--seed", "0", "--out", str(out)],
                          capture_output=True, text=True, timeout=120), out


def test_cpp_loader_agrees_and_refuses_a_non_boolean(model_binary, tmp_path):
    done, out = _init(model_binary, tmp_path, "untrained",
                      _tiny(trained=False))
    assert done.returncode == 0, done.stderr
    written = (out / "config.json").read_text()
    assert written == ModelConfig.from_json_text(written).to_json()
    assert json.loads(written)["gcrf"]["trained"] is False
    done, out = _init(model_binary, tmp_path, "default", _tiny())
    assert done.returncode == 0, done.stderr
    assert "trained" not in json.loads((out / "config.json").read_text())[
        "gcrf"]
    done, _ = _init(model_binary, tmp_path, "bad", _tiny(trained=1))
    assert done.returncode != 0
    assert "gcrf.trained must be true or false, got 1" in done.stderr + \
        done.stdout


def _modes(address, mode):
    """(router_decision, intervened) of 30 fixed requests."""
    from gcvla_client import PolicyClient
    out = []
    with PolicyClient(address, timeout=30) as client:
        info = client.model_info()
        rng = np.random.default_rng(0)
        for i in range(30):
            images = {"head": rng.integers(0, 255, (info.image_size,
                                                    info.image_size, 3),
                                           dtype=np.uint8)}
            options = {} if mode is None else {"gcrf_mode": mode}
            r = client.act(f"trained-flag/{i}", images,
                           np.zeros(info.state_dim, np.float32),
                           "reach the red cube", **options)
            out.append((r.gcrf.router_decision, r.gcrf.intervened))
    return out


def test_an_untrained_gcrf_is_off_unless_asked_for(model_binary,
                                                   start_server, tmp_path):
    # router_threshold 0: the router fires on every request (p >= 0).
    _, untrained = _init(model_binary, tmp_path, "untrained",
                         _tiny(trained=False, router_threshold=0.0))
    _, trained = _init(model_binary, tmp_path, "trained",
                       _tiny(router_threshold=0.0))
    served = {name: start_server("--model_dir", str(path),
                                 "--intra_op_threads", "1")
              for name, path in (("untrained", untrained),
                                 ("trained", trained))}
    # Unset mode on a trained package: the router's, applied.
    assert _modes(served["trained"].address, None) == [(True, True)] * 30
    # Unset on an untrained one: the router still decides (diagnostics),
    # nothing is applied ...
    assert _modes(served["untrained"].address, None) == [(True, False)] * 30
    # ... unless the request asks for the router by name, or forces it.
    for mode in ("router", "forced_on"):
        assert _modes(served["untrained"].address, mode) == \
            [(True, True)] * 30
    assert _modes(served["trained"].address, "off") == [(True, False)] * 30


def test_the_shipped_recipe_package_says_its_gcrf_is_untrained():
    path = os.path.join(REPO, "sim", "packages", "tiny-sim-reach",
                        "config.json")
    with open(path, encoding="utf-8") as f:
        assert ModelConfig.from_json_text(f.read()).gcrf_trained is False
