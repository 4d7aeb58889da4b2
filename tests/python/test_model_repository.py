"""The model repository (gcvla_server --model_repository) through the real
binary, real packages (gcvla-model init with different seeds) and the
Python client: versions swapped by polling under closed-loop load, corrupt
new versions (bad checksum, wrong shapes) that leave the old one serving,
two models in one server answering as two single-model servers (and each
in the precision its batching.json names), an episode
started on v1 finishing on v1 while new ones start on v2, and the memory a
retired version gives back once unloaded."""

import json
import os
import shutil
import subprocess
import threading
import time

import numpy as np
import pytest

from gcvla_client import FailedPrecondition, NotFound, PolicyClient
from gcvla_ref.package import manifest_json
from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import observation
TINY = os.path.join(REPO, "models/configs/tiny.json")
POLL_S = 0.2
# How long a wait may take before the test calls it a hang: every wait is
# on a condition the test polls, so a loaded machine only makes it slower.
# The switch time itself (one poll interval plus verifying, loading and
# warming a tiny package, well under a second here) is printed, not
# asserted: docs/reliability/model_repository.txt has the measurement.
HANG_S = 120.0
# Closed-loop steps each version must have answered before the test moves
# on: the swap happens under load, and both versions really served.
STEPS_PER_VERSION = 6


@pytest.fixture(scope="module")
def packages(model_binary, tmp_path_factory):
    """seed -> a tiny package directory with that seed's weights."""
    root = tmp_path_factory.mktemp("packages")
    out = {}
    for seed in (1, 2, 3):
        directory = str(root / f"seed{seed}")
        subprocess.run([model_binary, "init", "--config", TINY, "--seed",
                        str(seed), "--out", directory], check=True,
                       capture_output=True, timeout=120)
        out[seed] = directory
    return out


def fingerprint_of(package):
    import hashlib
    with open(os.path.join(package, "manifest.json"), "rb") as f:
        return "sha256:" + hashlib.sha256(f.read()).hexdigest()


def publish(package, repo, name, version):
    """Copies `package` in as `name` version `version` the way a deployment
    should: under a name the server skips, then one rename."""
    os.makedirs(os.path.join(repo, name), exist_ok=True)
    staging = os.path.join(repo, name, f".{version}.partial")
    shutil.copytree(package, staging)
    os.rename(staging, os.path.join(repo, name, str(version)))


def corrupt_checksum(package, out):
    shutil.copytree(package, out)
    path = os.path.join(out, "model.safetensors")
    data = bytearray(open(path, "rb").read())
    data[-1] ^= 0x01
    open(path, "wb").write(bytes(data))
    return out


def wrong_shapes(package, out):
    """A package whose manifest checks out but whose config promises other
    tensor shapes than its weights have."""
    shutil.copytree(package, out)
    config_path = os.path.join(out, "config.json")
    config = json.load(open(config_path))
    config["action_expert"]["mlp_dim"] //= 2
    config_bytes = (json.dumps(config, indent=2, sort_keys=True) +
                    "\n").encode()
    open(config_path, "wb").write(config_bytes)
    weights = open(os.path.join(out, "model.safetensors"), "rb").read()
    open(os.path.join(out, "manifest.json"), "w").write(
        manifest_json(config_bytes, weights))
    return out


def versions(client, name):
    for model in client.list_models():
        if model.name == name:
            return {v.version: v for v in model.versions}
    return {}


def wait_for(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"{what} not within {timeout_s} s")


def test_swap_under_closed_loop_load(packages, start_server, tmp_path):
    repo = str(tmp_path / "repo")
    publish(packages[1], repo, "arm", 1)
    server = start_server("--model_repository", repo, "--repository_poll_s",
                          str(POLL_S), "--max_batch_size", "4")
    fingerprints = {1: fingerprint_of(packages[1]),
                    2: fingerprint_of(packages[2])}
    stop = threading.Event()
    failures, wrong, steps_by_version = [], [], {1: 0, 2: 0}
    lock = threading.Lock()

    def closed_loop(worker):
        with PolicyClient(server.address, timeout=30) as client:
            episode_index = 0
            while not stop.is_set():
                episode = client.episode(f"w{worker}-{episode_index}")
                episode_index += 1
                started_on = None
                for step in range(4):
                    images, state = observation(100 * worker + step)
                    try:
                        result = episode.act(images, state)
                    except Exception as e:  # noqa: BLE001 - counted
                        failures.append(repr(e))
                        break
                    started_on = started_on or result.model_version
                    with lock:
                        steps_by_version[result.model_version] += 1
                    if (result.model_fingerprint !=
                            fingerprints[result.model_version] or
                            result.model_version != started_on):
                        wrong.append((result.model_version,
                                      result.model_fingerprint, started_on))

    workers = [threading.Thread(target=closed_loop, args=(w,))
               for w in range(3)]
    def answered(version):
        with lock:
            return steps_by_version[version] >= STEPS_PER_VERSION

    for w in workers:
        w.start()
    wait_for(lambda: answered(1) or failures, HANG_S, "steps on version 1")
    with PolicyClient(server.address) as admin:
        published = time.monotonic()
        publish(packages[2], repo, "arm", 2)
        wait_for(lambda: getattr(versions(admin, "arm").get(2), "state",
                                 None) == "serving",
                 HANG_S, "version 2 serving")
        switch_s = time.monotonic() - published
        wait_for(lambda: answered(2) or failures, HANG_S,
                 "steps on version 2")
        stop.set()
        for w in workers:
            w.join(timeout=60)
        states = {v: s.state for v, s in versions(admin, "arm").items()}
    print(f"\nswitch {switch_s:.2f} s after the rename; steps by version "
          f"{steps_by_version}")
    assert failures == []
    assert wrong == []
    assert min(steps_by_version.values()) >= STEPS_PER_VERSION
    assert states == {1: "retired", 2: "serving"}


def test_corrupt_versions_keep_the_old_one_serving(packages, start_server,
                                                  tmp_path):
    repo = str(tmp_path / "repo")
    publish(packages[1], repo, "arm", 1)
    server = start_server("--model_repository", repo,
                          "--repository_poll_s", "0",
                          "--metrics_address=127.0.0.1:0")
    images, state = observation(7)
    with PolicyClient(server.address) as client:
        for version, make, expected in (
                (2, corrupt_checksum, "checksum"),
                # Caught by the parameter count before any weight loads.
                (3, wrong_shapes, "config.json implies")):
            bad = make(packages[2], str(tmp_path / f"bad{version}"))
            publish(bad, repo, "arm", version)
            client.reload_models()
            status = versions(client, "arm")
            assert status[version].state == "failed", status
            assert expected in status[version].reason.lower(), \
                status[version].reason
            assert status[1].state == "serving"
            result = client.act("e", images, state)
            assert result.model_version == 1
            assert result.model_fingerprint == fingerprint_of(packages[1])
    # ReloadModels tries failed versions again: version 2 twice, 3 once.
    assert server.metric("gcvla_model_load_failures_total") == 3
    assert "failed" in server.log() and "checksum" in server.log()


def test_two_models_answer_as_two_single_model_servers(packages, start_server,
                                                      tmp_path):
    repo = str(tmp_path / "repo")
    publish(packages[1], repo, "arm", 1)
    publish(packages[2], repo, "gripper", 1)
    both = start_server("--model_repository", repo, "--default_model", "arm",
                        "--max_batch_size", "1")
    singles = {"arm": start_server("--model_dir", packages[1],
                                   "--max_batch_size", "1"),
               "gripper": start_server("--model_dir", packages[2],
                                       "--max_batch_size", "1")}
    for name, single in singles.items():
        with PolicyClient(both.address, model=name) as shared, \
                PolicyClient(single.address) as alone:
            assert shared.model_info().fingerprint == \
                alone.model_info().fingerprint
            a, b = shared.episode("ep"), alone.episode("ep")
            for step in range(3):
                images, state = observation(step)
                x, y = a.act(images, state, seed=5), b.act(images, state,
                                                           seed=5)
                assert x.model_name == name
                np.testing.assert_allclose(x.raw_actions, y.raw_actions,
                                           rtol=0, atol=1e-6)
                assert x.gcrf.router_probability == pytest.approx(
                    y.gcrf.router_probability, abs=1e-6)
    with PolicyClient(both.address, model="leg") as client:
        with pytest.raises(NotFound, match="model.name"):
            client.act("e", *observation(0))


def test_each_model_answers_in_its_batching_json_precision(packages,
                                                          start_server,
                                                          tmp_path):
    """One package as two models, "arm" with batching.json precision bf16
    and "cam" without (the server's --precision fp32): each answers as a
    single-model server in its precision does, and says so."""
    repo = str(tmp_path / "repo")
    publish(packages[1], repo, "arm", 1)
    publish(packages[1], repo, "cam", 1)
    with open(os.path.join(repo, "arm", "batching.json"), "w") as f:
        f.write('{"precision": "bf16"}\n')
    both = start_server("--model_repository", repo, "--default_model", "arm",
                        "--precision", "fp32", "--max_batch_size", "1")
    singles = {p: start_server("--model_dir", packages[1], "--precision", p,
                               "--max_batch_size", "1")
               for p in ("fp32", "bf16")}
    with PolicyClient(both.address) as client:
        listed = {m.name: m.versions[0].precision
                  for m in client.list_models()}
    assert listed == {"arm": "bf16", "cam": "fp32"}
    chunks = {}
    for name, precision in (("arm", "bf16"), ("cam", "fp32")):
        with PolicyClient(both.address, model=name) as shared, \
                PolicyClient(singles[precision].address) as alone:
            assert shared.model_info().precision == precision
            assert alone.model_info().precision == precision
            images, state = observation(0)
            x = shared.episode("ep").act(images, state, seed=5)
            y = alone.episode("ep").act(images, state, seed=5)
            assert x.model_name == name
            np.testing.assert_allclose(x.raw_actions, y.raw_actions,
                                       rtol=0, atol=1e-6)
            chunks[name] = np.asarray(x.raw_actions)
    # The two precisions really differ: bf16 weights round the fp32 ones.
    assert np.max(np.abs(chunks["arm"] - chunks["cam"])) > 1e-5


def test_episode_on_v1_finishes_on_v1_then_is_told(packages, start_server,
                                                   tmp_path):
    repo = str(tmp_path / "repo")
    publish(packages[1], repo, "arm", 1)
    server = start_server("--model_repository", repo, "--repository_poll_s",
                          "0", "--retired_idle_s", "1.5")
    with PolicyClient(server.address) as client:
        old = client.episode("old")
        assert old.act(*observation(0)).model_version == 1
        publish(packages[2], repo, "arm", 2)
        client.reload_models()
        assert client.episode("new").act(*observation(0)).model_version == 2
        for step in range(1, 4):
            result = old.act(*observation(step))
            assert (result.model_version, result.step) == (1, step)
        # Idle past --retired_idle_s: unloaded, and the episode is told
        # which version serves now.
        wait_for(lambda: 1 not in versions(client, "arm"), HANG_S,
                 "version 1 unloaded")
        with pytest.raises(FailedPrecondition,
                           match="started on version 1 of model arm.*"
                                 "serves version 2"):
            old.act(*observation(9))


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_unloading_a_version_returns_its_memory(model_binary, start_server,
                                                tmp_path):
    """Measured on `small` packages (weights large enough to see over the
    process's own noise)."""
    small = os.path.join(REPO, "models/configs/small.json")
    packages = []
    for seed in (1, 2):
        directory = str(tmp_path / f"small{seed}")
        subprocess.run([model_binary, "init", "--config", small, "--seed",
                        str(seed), "--out", directory], check=True,
                       capture_output=True, timeout=300)
        packages.append(directory)
    weights_kib = os.path.getsize(
        os.path.join(packages[0], "model.safetensors")) // 1024
    repo = str(tmp_path / "repo")
    publish(packages[0], repo, "arm", 1)
    server = start_server("--model_repository", repo, "--repository_poll_s",
                          "0", "--retired_idle_s", "1",
                          "--max_batch_size", "2")
    with PolicyClient(server.address, timeout=60) as client:
        info = client.model_info()
        images = {v: np.zeros((info.image_size, info.image_size, 3),
                              np.uint8) for v in info.camera_slots}
        client.act("e", images, np.zeros(info.state_dim, np.float32))
        one = rss_kib(server.pid)
        publish(packages[1], repo, "arm", 2)
        client.reload_models()
        two = rss_kib(server.pid)
        wait_for(lambda: 1 not in versions(client, "arm"), HANG_S,
                 "version 1 unloaded")
        # The listing drops a version before its weights are freed and
        # trimmed; the server logs the unload once both are done.
        wait_for(lambda: "model arm version 1 unloaded" in server.log(), HANG_S,
                 "version 1 freed")
        after = rss_kib(server.pid)
    print(f"\nRSS: one version {one} KiB, two {two} KiB, after unloading "
          f"v1 {after} KiB; weights {weights_kib} KiB per version")
    assert two - one > weights_kib // 2  # the second version is resident
    # ... and unloading the first gives at least half its weights back.
    assert two - after > weights_kib // 2
