"""The Stage-4 rollout loop through the real server (tiny model): a server
with --rollout_log_dir and --rollout_sigma logs one record per computed
request and one per ReportOutcome; gcvla_ref.rollouts reads them back
labeled, with the same router probabilities and Q values the responses
carried and latents sampled around mu. With tokens of two tenants, one
cannot label the other's episode (PERMISSION_DENIED) and its steps under
the same episode id stay its own in what the loader reads; a flood of
reports is RESOURCE_EXHAUSTED."""

import hashlib
import os
import time

import numpy as np
import pytest

from gcvla_client import PolicyClient, RetryPolicy, errors
from gcvla_ref.rollouts import load_rollouts
from gcvla_testing.observations import observation


def wait_for_rollouts(log_dir, ready, timeout_s=60):
    """The log as load_rollouts reads it once ready(rollouts) holds: the
    server's writer thread writes records after the calls are answered.
    The deadline is only a hang guard."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            rollouts = load_rollouts(str(log_dir))
            if ready(rollouts):
                return rollouts
        except ValueError:  # no shard yet
            rollouts = None
        if time.monotonic() > deadline:
            return rollouts
        time.sleep(0.05)  # a poll, not a timed wait

SIGMA = 0.3
EPISODES, STEPS = 4, 5


@pytest.fixture(scope="module")
def collected(start_server, tmp_path_factory):
    """Four forced-on episodes of five steps on a collecting server; the
    even ones succeed. -> (log directory, {episode id: [results]})."""
    log_dir = tmp_path_factory.mktemp("rollouts")
    server = start_server("--rollout_log_dir", str(log_dir),
                          "--rollout_sigma", str(SIGMA))
    results = {}
    with PolicyClient(server.address, timeout=60) as client:
        for e in range(EPISODES):
            episode = client.episode(f"collect-{e}", gcrf_mode="forced_on",
                                     stream=e % 2 == 1)
            images, state = observation(e)
            results[episode.episode_id] = [
                episode.act(images=images, state=state)
                for _ in range(STEPS)]
            episode.report_outcome(e % 2 == 0)
            episode.close()
        # A step sent twice (a retry) is computed and logged twice, with
        # the same latent; the loader keeps one.
        images, state = observation(0)
        again = client.act("collect-0", images, state,
                           gcrf_mode="forced_on",
                           episode_state=results["collect-0"][-2].next_state)
        assert np.array_equal(again.actions, results["collect-0"][-1].actions)
        # A relabel: the last outcome wins.
        client.report_outcome("collect-3", True)
        client.report_outcome("collect-3", False)
    wait_for_rollouts(log_dir, lambda r: len(r.step) == EPISODES * STEPS and
                      r.duplicate_steps == 1 and r.episodes == EPISODES)
    return log_dir, results


def test_every_computed_request_is_logged_with_its_diagnostics(collected):
    log_dir, results = collected
    rollouts = load_rollouts(str(log_dir))
    assert len(rollouts.step) == EPISODES * STEPS
    assert rollouts.duplicate_steps == 1
    assert rollouts.unlabeled_steps == 0
    assert rollouts.episodes == EPISODES
    assert rollouts.successful_episodes == 2
    assert rollouts.context.shape[1] == 96
    for i, (episode_id, step) in enumerate(zip(rollouts.episode_id,
                                               rollouts.step)):
        result = results[episode_id][step]
        assert result.step == step
        assert rollouts.success[i] == (episode_id in ("collect-0",
                                                      "collect-2"))
        assert rollouts.intervened[i]  # forced on
        assert rollouts.sigma[i] == pytest.approx(SIGMA)
        assert rollouts.router_probability[i] == pytest.approx(
            result.gcrf.router_probability, abs=1e-7)
        assert rollouts.q_mu[i] == pytest.approx(result.gcrf.q_mu, abs=1e-6)
        assert rollouts.q_zero[i] == pytest.approx(result.gcrf.q_zero,
                                                   abs=1e-6)


def test_collection_samples_the_latent_around_mu(collected):
    log_dir, _ = collected
    rollouts = load_rollouts(str(log_dir))
    eps = (rollouts.latent - rollouts.mu) / SIGMA
    assert abs(eps.mean()) < 0.05
    assert eps.std() == pytest.approx(1.0, abs=0.05)
    # Each request has its own draw.
    assert not np.allclose(eps[0], eps[1])


def test_report_outcome_without_a_log_is_failed_precondition(server):
    with PolicyClient(server.address, timeout=30) as client:
        with pytest.raises(errors.FailedPrecondition,
                           match="--rollout_log_dir"):
            client.report_outcome("ep", True)


# ---- two tenants -------------------------------------------------------

LAB_TOKEN = "lab-client-token-0123456789abcdef"
OTHER_TOKEN = "other-client-token-0123456789abcdef"  # its own tenant
SHARED_ID = "shared-ep"


@pytest.fixture(scope="module")
def two_tenants(start_server, tmp_path_factory):
    """A logging server with a token of tenant "lab" and one without
    tenant= (its own, digest-named tenant). -> (server, log directory)."""
    work = tmp_path_factory.mktemp("tenants")
    tokens = work / "tokens.txt"
    tokens.write_text(f"{LAB_TOKEN} client tenant=lab\n"
                      f"{OTHER_TOKEN} client\n")
    os.chmod(tokens, 0o600)
    log_dir = work / "rollouts"
    server = start_server("--rollout_log_dir", str(log_dir),
                          "--auth_token_file", str(tokens),
                          "--report_outcomes_per_second_per_tenant", "5")
    return server, log_dir


def _client(server, token, **kw):
    return PolicyClient(server.address, timeout=60, auth_token=token, **kw)


def test_a_tenant_cannot_label_or_overwrite_anothers_episode(two_tenants):
    server, log_dir = two_tenants
    other_tenant = hashlib.sha256(OTHER_TOKEN.encode()).hexdigest()[:8]
    images, state = observation(0)
    with _client(server, LAB_TOKEN) as lab, \
            _client(server, OTHER_TOKEN) as other:
        episode = lab.episode(SHARED_ID, gcrf_mode="forced_on")
        ran = [episode.act(images=images, state=state) for _ in range(3)]
        lab.report_outcome(SHARED_ID, True)
        # The other tenant ran nothing under this id: it may not label it.
        with pytest.raises(errors.PermissionDenied,
                           match="another tenant ran this episode"):
            other.report_outcome(SHARED_ID, False)
        # Its own steps under the same id (from step 0), and one sent with
        # lab's last state, are served as its own episode...
        mine = other.episode(SHARED_ID, gcrf_mode="forced_on")
        for _ in range(3):
            mine.act(images=images, state=state)
        other.act(SHARED_ID, images, state, gcrf_mode="forced_on",
                  episode_state=ran[1].next_state)
        # ... which it may label.
        other.report_outcome(SHARED_ID, False)

    def ready(r):
        return r.episodes == 2 and len(r.step) == 6 and r.duplicate_steps == 1
    r = wait_for_rollouts(log_dir, ready)
    assert r is not None and ready(r), r
    assert r.episode_id == [SHARED_ID] * 6
    lab_rows = [i for i in range(len(r)) if r.tenant[i] == "lab"]
    other_rows = [i for i in range(len(r)) if r.tenant[i] == other_tenant]
    assert [int(r.step[i]) for i in lab_rows] == [0, 1, 2]
    assert [int(r.step[i]) for i in other_rows] == [0, 1, 2]
    for i, response in zip(lab_rows, ran):
        # lab's records are lab's own: its values, its label.
        assert bool(r.success[i]) is True
        assert r.q_mu[i] == pytest.approx(response.gcrf.q_mu, abs=1e-6)
    assert not any(r.success[i] for i in other_rows)
    # The other tenant's step 2, sent twice (in its own episode and with
    # lab's state), is deduplicated within its own tenant only.
    assert r.duplicate_steps == 1


def test_a_flood_of_reports_is_resource_exhausted(two_tenants):
    server, _ = two_tenants
    images, state = observation(1)
    refused = accepted = 0
    with _client(server, LAB_TOKEN, retry=RetryPolicy(max_attempts=1)) as lab:
        lab.act("flood-ep", images, state)
        start = time.monotonic()
        for _ in range(40):  # 5 a second allowed, a burst of 5
            try:
                lab.report_outcome("flood-ep", True)
                accepted += 1
            except errors.ResourceExhausted as e:
                assert "--report_outcomes_per_second_per_tenant" in str(e)
                refused += 1
        elapsed_s = time.monotonic() - start
    assert refused >= 1
    assert accepted <= 5 + 5 * elapsed_s + 1, (accepted, elapsed_s)
