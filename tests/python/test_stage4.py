"""Stage 4 (GCRF post-training) from rollout logs: the loader
(gcvla_ref.rollouts: joins, de-duplication, crashed writers' last
lines, errors) and the trainer (gcvla_ref.stage4) on synthetic logs in the
server's format, written from a tiny package's own GCRF with a planted
rule:

    success = c[0] > 0 or (b = 1 and z . u > 0)

(the base policy succeeds where the first context feature is positive; an
intervention whose latent points along u rescues the other contexts). The
value head must learn it, the residual policy must turn towards u where
the base fails, and the router must learn to intervene there. Only the
router, residual and value tensors may change in the exported package.
Pure Python except the last test (GCVLA_SERVER_BINARY: the server loads
and serves the trained package exactly)."""

import json
import os
import subprocess
import zlib

import numpy as np
import pytest
import torch

import gcvla_client
import gcvla_ref
from gcvla_ref import stage4
from gcvla_ref.export_package import export_package, random_state_dict
from gcvla_ref.rollouts import load_rollouts
from gcvla_testing.fixtures import REPO
from gcvla_testing.observations import observation

C, L = 96, 320  # tiny: 3 * gcrf.context_part_dim, action horizon * dim
T0 = 1_750_000_000_000_000
TRAINED = ("gcrf.router.", "gcrf.residual.", "gcrf.value.")


def _shard(seq, pid=4242, stamp="20250101T000000Z"):
    return f"rollouts-{stamp}-{pid}-{seq:06d}.jsonl"


def _write(directory, name, records, tail=b""):
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, name), "wb") as f:
        for r in records:
            f.write(json.dumps(r, separators=(",", ":")).encode() + b"\n")
        f.write(tail)


def _vector(n, *key):
    rng = np.random.default_rng(zlib.crc32(repr(key).encode()))
    return rng.normal(size=n).astype(np.float32).tolist()


def _step(episode, step, t, fingerprint="sha256:test", tenant="lab",
          **changes):
    record = dict(
        kind="step", tenant=tenant, episode_id=episode, step=step,
        fingerprint=fingerprint,
        gcrf_mode="forced_on", sigma=0.5, context=_vector(C, episode, step),
        mu=_vector(L, "mu", episode, step),
        latent=_vector(L, "z", episode, step), intervened=True,
        router_decision=False, router_probability=0.25, q_mu=0.5,
        q_zero=-0.5, mu_selected=True, time_unix_us=t)
    record.update(changes)
    return record


def _outcome(episode, success, t, tenant="lab"):
    return dict(kind="outcome", tenant=tenant, episode_id=episode,
                success=success, time_unix_us=t)


# ---- the loader ------------------------------------------------------


def test_loader_joins_dedups_and_skips_crashed_lines(tmp_path):
    d = str(tmp_path)
    first, second, third = _shard(1, pid=9), _shard(1, pid=10), _shard(2)
    _write(d, first, [
        _step("a", 0, T0 + 1), _step("a", 1, T0 + 2), _step("b", 0, T0 + 3),
        # a later outcome in an earlier file wins over an earlier one in a
        # later file: last by time, then file order.
        _outcome("b", False, T0 + 90),
        _step("c", 0, T0 + 4),  # no outcome: unlabeled
    ])
    # pid 10 sorts after pid 9 (numerically; not as text).
    _write(d, second, [
        _outcome("a", False, T0 + 10),
        _step("a", 1, T0 + 20),  # a retry: logged twice, identical
        _outcome("a", True, T0 + 30),
        _outcome("b", True, T0 + 80),
        _outcome("d", True, T0 + 40),  # outcome without steps
    ], tail=b'{"kind":"step","tenant":"lab","episode_id":"a","st')  # crash
    # A last line that ends in '\n' but is half a record (also skipped),
    # and files that are not shards (ignored).
    _write(d, third, [_step("b", 1, T0 + 5)], tail=b'{"kind":"outc\n')
    _write(d, "notes.txt", [{"kind": "nonsense"}])
    _write(d, "rollouts-latest.jsonl", [{"kind": "nonsense"}])

    r = load_rollouts(d)
    assert [os.path.basename(f) for f in r.files] == [first, second, third]
    assert list(zip(r.episode_id, r.step.tolist())) == [
        ("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    assert r.success.tolist() == [True, True, False, False]
    assert (r.episodes, r.successful_episodes) == (2, 1)
    assert (r.unlabeled_steps, r.unlabeled_episodes) == (1, 1)
    assert (r.duplicate_steps, r.skipped_lines) == (1, 2)
    assert r.outcomes_without_steps == 1
    assert r.fingerprints == {"sha256:test"} and len(r) == 4
    assert r.context.shape == (4, C) and r.context.dtype == np.float32
    assert r.mu.shape == r.latent.shape == (4, L)
    assert r.latent.dtype == np.float32 and r.step.dtype == np.int64
    assert r.intervened.dtype == bool and r.intervened.all()
    assert np.array_equal(r.context[1], np.float32(_vector(C, "a", 1)))
    assert np.array_equal(r.latent[3], np.float32(_vector(L, "z", "b", 1)))
    assert r.q_mu.tolist() == [0.5] * 4 and r.sigma.tolist() == [0.5] * 4
    assert r.time_unix_us[1] == T0 + 20  # the retry's record was kept
    assert stage4.load_rollouts is load_rollouts  # what the trainer reads with


def test_loader_never_lets_one_tenants_records_replace_anothers(tmp_path):
    """Tenant "mallory" steps and reports under "lab"'s episode id, later:
    lab's steps keep their values and label, mallory's are its own."""
    d = str(tmp_path)
    _write(d, _shard(1), [
        _step("a", 0, T0 + 1, q_mu=1.0), _step("a", 1, T0 + 2, q_mu=1.0),
        _outcome("a", True, T0 + 3),
        _step("a", 0, T0 + 10, tenant="mallory", q_mu=-9.0),
        _outcome("a", False, T0 + 11, tenant="mallory"),
        _outcome("b", False, T0 + 12, tenant="mallory"),  # lab's b: unlabeled
        _step("b", 0, T0 + 4),
    ])
    r = load_rollouts(d)
    assert list(zip(r.tenant, r.episode_id, r.step.tolist())) == [
        ("lab", "a", 0), ("lab", "a", 1), ("mallory", "a", 0)]
    assert r.q_mu.tolist() == [1.0, 1.0, -9.0]
    assert r.success.tolist() == [True, True, False]
    assert r.duplicate_steps == 0 and r.episodes == 2
    assert r.unlabeled_steps == 1 and r.outcomes_without_steps == 1


def test_loader_keeps_the_last_of_differing_duplicates(tmp_path):
    d = str(tmp_path)
    _write(d, _shard(2), [_step("a", 0, T0 + 5, q_mu=1.0)])
    _write(d, _shard(3), [_step("a", 0, T0 + 1, q_mu=2.0),
                          _outcome("a", True, T0 + 9)])
    r = load_rollouts(d)
    assert r.q_mu.tolist() == [1.0] and r.duplicate_steps == 1


def _refusal(tmp_path, records, match, **dims):
    d = str(tmp_path / "log")
    _write(d, _shard(1), records)
    with pytest.raises(ValueError, match=match):
        load_rollouts(d, **dims)


def test_loader_errors_name_file_line_and_field(tmp_path):
    with pytest.raises(ValueError, match=f"{tmp_path}.* has no shard"):
        load_rollouts(str(tmp_path))
    with pytest.raises(ValueError, match="cannot list"):
        load_rollouts(str(tmp_path / "absent"))
    path = str(tmp_path / "log" / _shard(1))
    missing = _step("a", 1, T0)
    del missing["q_mu"]
    _refusal(tmp_path, [_step("a", 0, T0), missing],
             rf"{path}:2: step record has no field 'q_mu'")
    _refusal(tmp_path, [_step("a", 0, T0, mu=[0.0] * (L - 1))],
             rf"{path}:1: field 'mu' has 319 values, expected 320",
             context_dim=C, latent_dim=L)
    # Without the widths the first step record sets them.
    _refusal(tmp_path, [_step("a", 0, T0), _step("a", 1, T0,
                                                 latent=[0.0] * 10)],
             rf"{path}:2: field 'latent' has 10 values, expected 320")
    _refusal(tmp_path, [_step("a", 0, T0, context=[0.0] * 95)],
             rf"{path}:1: field 'context' has 95 values, expected 96",
             context_dim=C, latent_dim=L)
    _refusal(tmp_path, [dict(_step("a", 0, T0), step=True)],
             rf"{path}:1: field 'step' must be an integer")
    _refusal(tmp_path, [_step("a", 0, T0, gcrf_mode="sometimes")],
             rf"{path}:1: field 'gcrf_mode' must be \"router\"")
    _refusal(tmp_path, [_step("a", 0, T0, latent=[None] * L)],
             rf"{path}:1: field 'latent' must be finite 32-bit floats")
    _refusal(tmp_path, [_outcome("a", "yes", T0)],
             rf"{path}:1: field 'success' must be true or false")
    _refusal(tmp_path, [{"kind": "episode"}],
             rf"{path}:1: unknown record kind \"episode\"")
    _refusal(tmp_path, [_step("a", 0, T0),
                        _step("b", 0, T0, fingerprint="sha256:other")],
             r"mixes model packages: sha256:other \(first at .*:2\), "
             r"sha256:test \(first at .*:1\)")
    d = str(tmp_path / "torn")  # only a last line may be torn
    _write(d, _shard(1), [_step("a", 0, T0)],
           tail=b"{not json\n" + json.dumps(_step("a", 1, T0)).encode() +
           b"\n")
    with pytest.raises(ValueError, match=rf"{_shard(1)}:2: not a valid JSON"):
        load_rollouts(d)


# ---- the trainer on a planted rule ------------------------------------


def _direction():
    """u: unit vector along action dim 0 of every horizon row."""
    u = np.zeros(L, np.float32)
    u[0::32] = 1.0
    return u / np.linalg.norm(u)


def _planted_log(directory, package_dir, episodes=400, steps=3, sigma=0.5,
                 seed=0):
    """Half the episodes ran GCRF forced on with sampled latents
    z = mu + sigma * eps (eps reflected across u's hyperplane to the
    episode's side), half ran with GCRF off; the records carry the
    package's own mu, Q and router values for the logged contexts. Split
    over two shards (outcomes of the first shard's episodes in the
    second), with retried steps, unlabeled episodes and a torn last
    line."""
    policy, package = gcvla_ref.load_policy(package_dir)
    gcrf = policy.model.gcrf
    u = _direction()
    rng = np.random.default_rng(seed)
    shards = ([], [])
    t = T0
    for e in range(episodes):
        base_ok, side = rng.choice([-1.0, 1.0], 2)
        on = e % 2 == 0
        c = rng.normal(size=(steps, C)).astype(np.float32)
        c[:, 0] = base_ok * (0.5 + np.abs(c[:, 0]))
        with torch.no_grad():
            ct = torch.from_numpy(c)
            mu = gcrf.residual(ct)
            q_mu = gcrf.value(torch.cat([ct, mu], 1)).squeeze(1)
            q_zero = gcrf.value(torch.cat([ct, torch.zeros_like(mu)],
                                          1)).squeeze(1)
            p = gcrf.router(ct).squeeze(1).sigmoid()
        mu = mu.numpy()
        out = shards[e * 2 // episodes]
        for k in range(steps):
            selected = bool(q_mu[k] > q_zero[k])
            if on:
                z = mu[k] + sigma * rng.normal(size=L).astype(np.float32)
                if np.sign(z @ u) != side:
                    z = z - 2.0 * (z @ u) * u
            else:
                z = mu[k] if selected else np.zeros(L, np.float32)
            t += 1000
            out.append(dict(
                kind="step", tenant="lab", episode_id=f"ep{e:04d}", step=k,
                fingerprint=package.fingerprint,
                gcrf_mode="forced_on" if on else "off",
                sigma=sigma if on else 0.0, context=c[k].tolist(),
                mu=mu[k].tolist(), latent=z.astype(np.float32).tolist(),
                intervened=on, router_decision=bool(p[k] >= 0.5),
                router_probability=float(p[k]), q_mu=float(q_mu[k]),
                q_zero=float(q_zero[k]), mu_selected=selected,
                time_unix_us=t))
        success = bool(base_ok > 0 or (on and side > 0))
        shards[1].append(_outcome(f"ep{e:04d}", success, t + 1))
    retried = [dict(r, time_unix_us=r["time_unix_us"] + 1)
               for r in shards[0][:5]]
    unlabeled = [_step(f"open{i}", 0, t + i, fingerprint=package.fingerprint)
                 for i in range(3)]
    _write(directory, _shard(1), shards[0])
    _write(directory, _shard(2), shards[1] + retried + unlabeled,
           tail=b'{"kind":"outcome","tenant":"lab","episode_id":"open0",'
                b'"succ')
    return u


OPTIONS = dict(seed=0, epochs=15, lr=3e-3, batch_size=64)


@pytest.fixture(scope="module")
def planted(work_dir):
    torch.set_num_threads(1)
    with open(os.path.join(REPO, "models/configs/tiny.json")) as f:
        config = gcvla_ref.ModelConfig.from_json_dict(json.load(f))
    package_dir = os.path.join(work_dir, "stage4-base")
    export_package(random_state_dict(config, seed=4), config, package_dir)
    log_dir = os.path.join(work_dir, "stage4-log")
    u = _planted_log(log_dir, package_dir)
    out = os.path.join(work_dir, "stage4-trained")
    lines = []
    report = stage4.train_stage4(package_dir, log_dir, out,
                                 stage4.Stage4Options(**OPTIONS),
                                 log=lines.append)
    return package_dir, log_dir, out, report, lines, u


def _probe(package_dir, u):
    """Mean mu . u and router probability where the base fails (c0 < 0)
    and where it succeeds, over fresh contexts."""
    policy, _ = gcvla_ref.load_policy(package_dir)
    gcrf = policy.model.gcrf
    c = torch.randn(1000, C, generator=torch.Generator().manual_seed(1))
    c[:, 0] = c[:, 0].abs() + 0.5
    c[:500, 0] *= -1.0
    with torch.no_grad():
        mu_u = gcrf.residual(c) @ torch.from_numpy(u)
        p = gcrf.router(c).squeeze(1).sigmoid()
    return (float(mu_u[:500].mean()), float(mu_u[500:].mean()),
            float(p[:500].mean()), float(p[500:].mean()))


def test_trainer_learns_the_planted_rule(planted):
    package_dir, _, out, report, lines, u = planted
    counts = report["counts"]
    assert counts["labeled_steps"] == 1200 and counts["episodes"] == 400
    assert (counts["duplicate_steps"], counts["skipped_lines"],
            counts["unlabeled_steps"]) == (5, 1, 3)
    assert (counts["train_steps"], counts["heldout_steps"]) == (960, 240)
    assert counts["heldout_episodes"] == 80
    assert counts["policy_rows"] > 400 and counts["margin_rows"] > 250
    # The log's values came from batches of 3, the check's from one batch
    # of 1200: the same math, GEMMs blocked differently (last bits).
    assert max(report["log_consistency_max_abs_diff"].values()) < 1e-5
    # Losses printed per epoch, and the value loss goes down.
    assert sum(line.startswith("epoch ") for line in lines) == 15
    epochs = report["epochs"]
    assert epochs[-1]["value"] < 0.5 * epochs[0]["value"]
    before, after = report["heldout_before"], report["heldout_after"]
    assert after["value_bce"] < before["value_bce"]
    # Held out (other episodes): well above the majority class.
    assert after["value_accuracy"] >= after["majority_accuracy"] + 0.1, after
    assert after["value_accuracy"] >= before["value_accuracy"] + 0.2
    # The residual turns towards u where the base fails; the router
    # learns to intervene there rather than where the base succeeds.
    mu_fail_0, _, p_fail_0, p_ok_0 = _probe(package_dir, u)
    mu_fail_1, _, p_fail_1, p_ok_1 = _probe(out, u)
    assert mu_fail_1 > mu_fail_0 + 0.4, (mu_fail_0, mu_fail_1)
    assert p_fail_1 - p_ok_1 > (p_fail_0 - p_ok_0) + 0.1
    assert after["mu_selected_fraction"] > 0.9


def test_only_the_gcrf_heads_change_in_the_exported_package(planted):
    package_dir, _, out, report, _, _ = planted
    base = gcvla_ref.read_package(package_dir)
    trained = gcvla_ref.read_package(out)  # verifies sizes and sha256
    assert trained.fingerprint == report["package"]["out"]
    assert trained.fingerprint != base.fingerprint
    assert trained.config_text == base.config_text
    assert set(trained.tensors) == set(base.tensors)
    changed = sorted(n for n in base.tensors
                     if base.tensors[n].tobytes() !=
                     trained.tensors[n].tobytes())
    expected = sorted(n for n in base.tensors if n.startswith(TRAINED))
    assert changed == expected == report["trained_tensors"]
    assert len(expected) == 12
    with open(os.path.join(out, stage4.REPORT_FILE)) as f:
        assert json.load(f)["package"]["in"] == base.fingerprint
    gcvla_ref.load_policy(out)  # the model's name/shape/finite checks


def test_trainer_is_deterministic(planted, work_dir):
    package_dir, log_dir, out, report, _, _ = planted
    again = os.path.join(work_dir, "stage4-again")
    report2 = stage4.train_stage4(package_dir, log_dir, again,
                                  stage4.Stage4Options(**OPTIONS),
                                  log=lambda line: None)
    assert report2["package"]["out"] == report["package"]["out"]
    assert report2["epochs"] == report["epochs"]


def test_trainer_refuses_a_log_of_another_package(planted, tmp_path):
    package_dir, log_dir, _, _, _, _ = planted
    other = str(tmp_path / "other")
    with open(os.path.join(REPO, "models/configs/tiny.json")) as f:
        config = gcvla_ref.ModelConfig.from_json_dict(json.load(f))
    other_fp = export_package(random_state_dict(config, seed=5), config,
                              other)
    with pytest.raises(ValueError, match=r"written by package sha256:\w+, "
                       rf"not by {other} \({other_fp}\)"):
        stage4.train_stage4(other, log_dir, str(tmp_path / "out"))
    with pytest.raises(ValueError, match="is the input package"):
        stage4.train_stage4(package_dir, log_dir, package_dir + "/.")
    # Contexts the package does not map to the logged mu: not its log.
    package = gcvla_ref.read_package(package_dir)
    bad = str(tmp_path / "bad-log")
    _write(bad, _shard(1), [_step("a", 0, T0,
                                  fingerprint=package.fingerprint),
                            _outcome("a", True, T0 + 1)])
    with pytest.raises(ValueError, match="does not reproduce the logged"):
        stage4.train_stage4(package_dir, bad, str(tmp_path / "out"))
    assert not os.path.exists(str(tmp_path / "out"))


def test_cli_without_the_client_package_on_the_path(planted, tmp_path):
    package_dir, log_dir, _, _, _, _ = planted
    out = str(tmp_path / "cli")
    run = subprocess.run(
        ["/usr/bin/python3", "-m", "gcvla_ref.stage4", "--package",
         package_dir, "--rollouts", log_dir, "--out", out, "--epochs", "2",
         "--threads", "1"], capture_output=True, timeout=120,
        env=dict(os.environ, PYTHONPATH=os.path.join(REPO, "models/python")))
    assert run.returncode == 0, run.stderr
    stdout = run.stdout.decode()
    assert "epoch 2/2: value " in stdout
    assert gcvla_ref.read_package(out).fingerprint in stdout
    refused = subprocess.run(
        ["/usr/bin/python3", "-m", "gcvla_ref.stage4", "--package",
         package_dir, "--rollouts", str(tmp_path), "--out", out],
        capture_output=True, timeout=120,
        env=dict(os.environ, PYTHONPATH=os.path.join(REPO, "models/python")))
    assert refused.returncode == 1
    assert b"has no shard" in refused.stderr


def test_trained_package_verifies_and_serves(planted, start_server):
    if not os.environ.get("GCVLA_SERVER_BINARY"):
        pytest.skip("GCVLA_SERVER_BINARY not set")
    _, _, out, report, _, _ = planted
    fingerprint = report["package"]["out"]
    model_binary = os.environ.get("GCVLA_MODEL_BINARY")
    if model_binary:
        verify = subprocess.run([model_binary, "verify", out],
                                capture_output=True, timeout=120)
        assert verify.returncode == 0, verify.stderr
        assert fingerprint.encode() in verify.stdout
    policy, _ = gcvla_ref.load_policy(out)
    served = start_server("--model_dir", out, "--intra_op_threads", "1")
    applied = 0
    with gcvla_client.PolicyClient(served.address, timeout=60) as client:
        assert client.model_info().fingerprint == fingerprint
        for i, mode in enumerate(("router", "forced_on", "off")):
            images, state = observation(300 + i)
            result = client.act(f"stage4-{mode}", images, state, "reach",
                                seed=40 + i, gcrf_mode=mode,
                                diagnostics="full")
            assert result.model_fingerprint == fingerprint
            ref = policy.replan(gcvla_ref.Observation(
                images=images, state=state, instruction="reach",
                seed=40 + i, gcrf_mode=mode))
            g = result.gcrf
            # Relative: the trained value head's logits are ~10, where
            # 1e-6 absolute is an ulp (the parity suites use 1e-6 on the
            # tiny init, whose values are ~0.1).
            for name, value in (("q_mu", g.q_mu), ("q_zero", g.q_zero),
                                ("router_probability",
                                 g.router_probability),
                                ("correction_inf_norm",
                                 g.correction_inf_norm),
                                ("action_chunk", result.raw_actions)):
                expected = np.asarray(ref[name], np.float64)
                assert np.allclose(value, expected, rtol=1e-5,
                                   atol=1e-6), (mode, name)
            assert g.intervened == bool(ref["intervened"]), mode
            assert g.mu_selected == bool(ref["mu_selected"]), mode
            applied += bool(ref["intervened"] and ref["mu_selected"])
    assert applied >= 1  # the trained residual was applied at least once
