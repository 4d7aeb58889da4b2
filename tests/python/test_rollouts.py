"""The Stage-4 rollout loop through the real server (tiny model): a server
with --rollout_log_dir and --rollout_sigma logs one record per computed
request and one per ReportOutcome; gcvla_ref.rollouts reads them back
labeled, with the same router probabilities and Q values the responses
carried and latents sampled around mu."""

import numpy as np
import pytest

from gcvla_client import PolicyClient, errors
from gcvla_ref.rollouts import load_rollouts
from gcvla_testing.observations import observation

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
