"""gcvla_sim.rtc_eval's logic without a server: what each execution mode
runs (naive switches at d, sync replans every s with the world paused,
blend's weights), the smoothness statistics on hand-made trajectories,
cells and their summaries, and prefix mode refused on a package not trained
for it. The episodes run the kinematic world with FakeEpisode chunks whose
every row is 0.001 * c for chunk c, so each switch is a jump of 0.001."""

import numpy as np
import pytest

from gcvla_client import ARM_DIMS, ModelInfo
from gcvla_sim import get_task, rtc_eval, smoothness
from gcvla_sim.rollout import EpisodeSpec
from gcvla_testing.fakes import FakeEpisode

REACH = get_task("tabletop/reach_red_cube")


class FakeClient:
    """What RtcPolicy reads of a PolicyClient; episodes are FakeEpisodes."""
    address = "fake"

    def __init__(self, config=None):
        self.info = ModelInfo(
            config_name="fake", fingerprint="sha256:fake", config=config or {},
            config_json="", image_size=8, resize_policy="", camera_slots=[
                "head", "wrist_left"], state_dim=8, max_instruction_bytes=64,
            action_horizon=10, action_dim=7, physical_dims=list(range(7)),
            dim_names=list(ARM_DIMS), flow_steps=10,
            residual_scale_epsilon=0.0, selection_margin=0.0,
            router_threshold=0.5)
        self.episodes = []

    def model_info(self):
        return self.info

    def episode(self, episode_id, **options):
        chunks = [np.full((10, 7), 0.001 * c, np.float32)
                  for c in range(1, 40)]
        self.episodes.append(FakeEpisode(chunks=chunks))
        return self.episodes[-1]


def _run(mode, d, steps=20):
    client = FakeClient()
    policy = rtc_eval.RtcPolicy(client, execution_horizon=5)
    spec = rtc_eval.RtcSpec(EpisodeSpec(REACH, 0, max_steps=steps),
                            rtc_eval.parse_mode(mode), d)
    return policy.run(spec), client.episodes[0]


def test_naive_asynchronous_switches_d_ticks_after_each_request():
    record, episode = _run("naive", 2)
    assert record.switch_ticks == [7, 12, 17]
    assert record.steps == 20 and not record.success
    assert record.switch_jump == pytest.approx(0.001, abs=1e-7)
    assert record.other_jump == 0.0
    assert all(c["rtc"] is None for c in episode.calls)  # RTC off


def test_sync_replans_every_s_whatever_the_cells_delay():
    record, _ = _run("sync", 3)
    assert record.switch_ticks == [5, 10, 15] and record.delay_steps == 0


def test_rtc_modes_send_s_d_and_beta():
    _, episode = _run("rtc_guided:5", 3)
    rtc = episode.calls[1]["rtc"]
    assert (rtc.mode, rtc.executed_steps, rtc.delay_steps,
            rtc.max_guidance_weight) == ("guided", 5, 3, 5.0)
    _, episode = _run("rtc_hard", 1)
    assert episode.calls[1]["rtc"].mode == "guided_hard"


def test_blend_weighs_the_new_chunk_0_7_over_the_overlap():
    record, _ = _run("blend", 2)
    # At a switch: 0.7 * 0.001 (c + 1) + 0.3 * 0.001 c, a jump of 0.0007;
    # where the overlap ends (row H - s = 5 of the new chunk) the last
    # 0.0003 comes, at a tick that is not a switch.
    assert record.switch_ticks == [7, 12, 17]
    assert record.switch_jump == pytest.approx(0.0007, abs=1e-7)
    assert record.other_jump == pytest.approx(0.0003, abs=1e-7)


def test_discontinuity_and_jerk_on_a_hand_made_trajectory():
    a = np.zeros((6, 7))
    a[:, 0] = [0.0, 0.1, 0.2, 0.6, 0.7, 0.8]  # a jump of 0.4 at tick 3
    a[4, 6] = 1.0  # the gripper's step is not motion
    a[2, 4] = 3.0  # nor a rotation (dry: ignored by the world)
    np.testing.assert_allclose(smoothness.step_changes(a),
                               [0.1, 0.1, 0.4, 0.1, 0.1])
    assert smoothness.discontinuity(a, [3]) == pytest.approx((0.4, 0.1))
    assert smoothness.discontinuity(a, [4]) == pytest.approx((0.1, 0.4))
    assert smoothness.discontinuity(a, []) == (None, pytest.approx(0.4))
    # Means: 0.4 at the one switch; (0.1 * 4) / 4 elsewhere.
    assert smoothness.discontinuity(a, [3], reduce=np.mean) == \
        pytest.approx((0.4, 0.1))
    # Second differences: 0, 0.3, -0.3, 0 -> mean |.| = 0.15.
    assert smoothness.mean_jerk(a) == pytest.approx(0.15)
    ramp = np.outer(np.arange(5), np.ones(7))  # constant acceleration
    assert smoothness.mean_jerk(ramp) == pytest.approx(0.0)
    assert smoothness.mean_jerk(a[:2]) == 0.0


def test_cells_run_sync_once_and_summaries_count_what_they_say():
    modes = [rtc_eval.parse_mode(m) for m in ("sync", "naive", "rtc_prefix")]
    specs = rtc_eval.build_specs([REACH], 2, modes, [0, 1, 2], 1000, {},
                                 skip={("rtc_prefix", 2)})
    assert [s.ablation for s in specs[:6]] == [
        "sync", "naive/d0", "naive/d1", "naive/d2", "rtc_prefix/d0",
        "rtc_prefix/d1"]
    assert len(specs) == 12
    records = [rtc_eval.RtcRecord("t", i, "naive", 1, "e", ok, steps, 3,
                                  switch, other, 0.5)
               for i, (ok, steps, switch, other) in enumerate([
                   (True, 10, 0.2, 0.1), (True, 20, 0.4, 0.1),
                   (False, 40, 0.6, None)])]
    cell = rtc_eval.summarize_cell(records)
    assert (cell["successes"], cell["episodes"]) == (2, 3)
    assert cell["ticks_to_success_mean"] == 15.0
    assert cell["switch_jump_mean"] == pytest.approx(0.4)
    assert cell["switch_jump_max"] == pytest.approx(0.6)
    assert cell["other_jump_mean"] == pytest.approx(0.1)
    assert cell["switch_to_other_ratio"] == pytest.approx(4.0)
    assert cell["ci95"] == pytest.approx([0.2077, 0.9385], abs=1e-4)


def test_cells_are_paired_against_sync_by_initial_state():
    def rec(mode, d, i, ok):
        return rtc_eval.RtcRecord("t", i, mode, d, "e", ok, 10, 2, 0.1, 0.1,
                                  0.0)
    sync = [rec("sync", 0, i, True) for i in range(8)]
    naive = [rec("naive", 2, i, i < 2) for i in range(8)]
    modes = [rtc_eval.parse_mode("sync"), rtc_eval.parse_mode("naive")]
    cells = rtc_eval.aggregate(sync + naive, modes, [2])
    assert "vs_sync" not in cells[0]
    assert cells[1]["vs_sync"] == {"pairs": 8, "reference_only": 6,
                                   "cell_only": 0,
                                   "mcnemar_exact_p": pytest.approx(
                                       2 / 2 ** 6)}


def test_prefix_mode_needs_a_package_trained_for_it():
    modes = [rtc_eval.parse_mode("rtc_prefix")]
    with pytest.raises(ValueError, match="package 'fake' .sha256:fake. was "
                       "not trained for training-time RTC"):
        rtc_eval.prefix_skips(FakeClient().info, modes, [0, 1])
    trained = FakeClient({"rtc": {"prefix_trained": True,
                                  "prefix_max_delay_steps": 2}}).info
    assert rtc_eval.prefix_skips(trained, modes, [0, 1, 2, 3, 4]) == {
        ("rtc_prefix", 3), ("rtc_prefix", 4)}


@pytest.mark.parametrize("text,message", [
    ("smooth", "mode 'smooth': modes are sync"),
    ("rtc_guided:x", "beta 'x' is not a number"),
    ("rtc_guided:-1", "beta must be finite and >= 0"),
    ("naive:2", "mode 'naive:2'"),
])
def test_bad_mode_names_the_text(text, message):
    with pytest.raises(ValueError, match=message):
        rtc_eval.parse_mode(text)


def test_markdown_table_has_a_row_per_mode_and_a_column_per_delay():
    cells = [{"mode": "sync", "delay_steps": 0, "paused": True,
              **rtc_eval.summarize_cell([rtc_eval.RtcRecord(
                  "t", 0, "sync", 0, "e", True, 12, 3, 0.1, 0.05, 0.01)])}]
    for d in (1, 2):
        cells.append({"mode": "naive", "delay_steps": d, "paused": False,
                      **rtc_eval.summarize_cell([rtc_eval.RtcRecord(
                          "t", 0, "naive", d, "e", False, 40, 8, 0.3, 0.05,
                          0.02)])})
    text = rtc_eval.format_markdown(cells, [1, 2])
    assert "| sync (world paused) | 1/1 [21, 100] · 12.0 | 1/1 [21, 100] " \
        "· 12.0 |" in text
    assert "| naive | 0/1 [0, 79] · – | 0/1 [0, 79] · – |" in text
    assert "| naive | 0.3000 / 0.0500 | 0.3000 / 0.0500 |" in text


@pytest.mark.parametrize("name", ["rtc_reach.json", "rtc_random.json",
                                  "rtc_reach_prefix.json"])
def test_docs_tables_are_the_committed_results(name):
    """docs/EVAL.md holds `rtc_eval --tables docs/eval/NAME` verbatim."""
    import json
    import os
    repo = os.path.join(os.path.dirname(__file__), "..", "..")
    with open(os.path.join(repo, "docs", "eval", name)) as f:
        tables = rtc_eval.markdown_from_results(json.load(f))
    with open(os.path.join(repo, "docs", "EVAL.md")) as f:
        assert tables in f.read(), f"docs/EVAL.md lacks the tables of {name}"
