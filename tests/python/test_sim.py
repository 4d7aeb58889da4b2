"""gcvla_sim: the tabletop simulator and the closed-loop eval harness.

Pure-Python checks of the simulator (fixed initial states, success
predicates, the scripted expert, rendering, the interval arithmetic), then
the eval runner against the tiny gcvla_server from conftest (a tiny
protocol: the JSON's shape, its table against its own episodes, the
ablations' GCRF counts, and reproducibility)."""

import hashlib
import json
import math
import os
import tempfile

import numpy as np
import pytest

from gcvla_sim import scene as S
from gcvla_sim import (HELD_OUT_SEED, all_tasks, expert_action, get_task,
                       mcnemar_exact_p, render_depth, render_rgb,
                       render_views, wilson_interval)
from gcvla_sim import render
from gcvla_testing.fixtures import REPO

TASKS = all_tasks()


# ---- initial states ----------------------------------------------------------

def test_initial_states_are_identical_across_constructions():
    for task in TASKS:
        first = [s.to_dict() for s in task.initial_states(50)]
        again = [s.to_dict() for s in get_task(task.task_id).initial_states(
            50)]
        assert first == again, task.task_id
    # State i does not depend on how many are drawn.
    task = TASKS[0]
    assert task.initial_state(7).to_dict() == \
        task.initial_states(10)[7].to_dict()


def test_initial_states_differ_between_tasks_states_and_seeds():
    layouts = {}
    for task in TASKS:
        for i, s in enumerate(task.initial_states(50)):
            key = json.dumps([c["position"] for c in s.to_dict()["cubes"]])
            assert key not in layouts, (task.task_id, i, layouts.get(key))
            layouts[key] = (task.task_id, i)
    held_out = TASKS[0].initial_state(0, HELD_OUT_SEED).to_dict()
    assert held_out != TASKS[0].initial_state(0).to_dict()


def test_initial_states_are_valid_and_not_already_solved():
    for task in TASKS:
        for s in task.initial_states(50):
            assert not task.success(s), task.task_id
            assert s.effector.held is None and s.effector.aperture == 1.0
            xy = np.array([c.position[:2] for c in s.cubes])
            gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
            assert gaps[np.triu_indices(len(xy), 1)].min() >= 0.08
            assert np.abs(xy).max() <= S.TABLE_HALF_M - S.CUBE_HALF_M
            assert all(c.position[2] == S.CUBE_HALF_M for c in s.cubes)


# ---- expert ------------------------------------------------------------------

def _run_expert(task, scene):
    for step in range(task.max_steps):
        scene.step(expert_action(task, scene))
        if task.success(scene):
            return step + 1
    return None


def test_expert_solves_at_least_95_percent_of_every_cohort():
    for task in TASKS:
        lengths = [_run_expert(task, s) for s in task.initial_states(50)]
        solved = [n for n in lengths if n is not None]
        assert len(solved) >= 48, (task.task_id, len(solved))
        # The limits leave the expert room: its longest episode is well
        # under the family's step limit.
        assert max(solved) <= task.max_steps // 2, (task.task_id,
                                                    max(solved))


def test_expert_pushes_and_carries_the_target_cube():
    push = get_task("tabletop/push_blue_cube_to_pad")
    scene = push.initial_state(0)
    start = scene.cube("blue").position.copy()
    assert _run_expert(push, scene) is not None
    moved = scene.cube("blue").position - start
    assert np.linalg.norm(moved[:2]) > 0.05 and moved[2] == 0.0
    assert scene.cube("red").position.tolist() == \
        push.initial_state(0).cube("red").position.tolist()
    pick = get_task("tabletop/put_red_cube_on_tray")
    scene = pick.initial_state(0)
    highest = 0.0
    for _ in range(pick.max_steps):
        scene.step(expert_action(pick, scene))
        highest = max(highest, scene.cube("red").position[2])
        if pick.success(scene):
            break
    assert pick.success(scene) and highest > 0.1
    assert scene.cube("red").position[2] == pytest.approx(
        S.TRAY_HEIGHT_M + S.CUBE_HALF_M)


# ---- success predicates ------------------------------------------------------

def _scene(effector_xyz=(0.0, -0.2, 0.2), cubes=None, pad=(0.15, 0.15),
           tray=(-0.15, 0.15)):
    cubes = cubes or {"red": (0.0, 0.0), "blue": (0.1, -0.1)}
    return S.Scene(
        effector=S.Effector(np.array(effector_xyz, float)),
        cubes=[S.Cube(n, np.array([x, y, S.CUBE_HALF_M]))
               for n, (x, y) in cubes.items()],
        pads=[S.Pad("green", np.array(pad, float))],
        trays=[S.Tray("tray", np.array(tray, float))])


def test_reach_needs_the_fingertips_at_the_cube():
    task = get_task("tabletop/reach_red_cube")
    top = 2 * S.CUBE_HALF_M + S.FINGER_REACH_M  # grasp point, tips on top
    assert task.success(_scene((0.0, 0.0, top)))
    assert task.success(_scene((0.029, 0.0, top + 0.0099)))
    assert not task.success(_scene((0.031, 0.0, top)))  # beside it
    assert not task.success(_scene((0.0, 0.0, top + 0.011)))  # above it
    assert not task.success(_scene((0.1, -0.1, top)))  # on the blue cube


def test_push_needs_the_cube_on_the_pad():
    task = get_task("tabletop/push_blue_cube_to_pad")
    on_pad = _scene(cubes={"red": (0.0, 0.0), "blue": (0.19, 0.11)})
    assert task.success(on_pad)
    assert not task.success(_scene(cubes={"red": (0.0, 0.0),
                                          "blue": (0.21, 0.15)}))
    assert not task.success(_scene(cubes={"red": (0.15, 0.15),
                                          "blue": (0.0, 0.0)}))
    on_pad.effector.held = "blue"  # held above the pad is not pushed there
    assert not task.success(on_pad)


def test_pick_place_needs_the_cube_released_on_the_tray():
    task = get_task("tabletop/put_red_cube_on_tray")
    scene = _scene(cubes={"red": (-0.15, 0.15), "blue": (0.1, -0.1)})
    scene.cube("red").position[2] = S.TRAY_HEIGHT_M + S.CUBE_HALF_M
    assert task.success(scene)
    scene.effector.held = "red"
    assert not task.success(scene)
    scene.effector.held = None
    scene.cube("red").position[2] = S.CUBE_HALF_M  # beside, on the table
    scene.cube("red").position[:2] = (-0.15 + S.TRAY_HALF_M + 0.03, 0.15)
    assert not task.success(scene)


def test_a_cube_cannot_be_pushed_onto_the_tray():
    scene = _scene(effector_xyz=(-0.30 + 0.04, 0.15, S.FINGER_REACH_M),
                   cubes={"red": (-0.15 - S.TRAY_HALF_M - 0.04, 0.15),
                          "blue": (0.1, -0.1)})
    scene.effector.aperture = 0.0
    for _ in range(10):
        scene.step([0.03, 0, 0, 0, 0, 0, 1.0])
    red = scene.cube("red")
    assert red.position[0] == pytest.approx(-0.15 - S.TRAY_HALF_M -
                                            S.CUBE_HALF_M)
    assert red.position[2] == S.CUBE_HALF_M


# ---- rendering ---------------------------------------------------------------

def test_views_have_the_model_image_size_and_dtypes():
    scene = TASKS[0].initial_state(0)
    for size in (32, 48):
        rgb, depth = render_views(scene, size, depth=True)
        assert sorted(rgb) == sorted(render.VIEWS) == ["head", "wrist_left"]
        for view in render.VIEWS:
            assert rgb[view].shape == (size, size, 3)
            assert rgb[view].dtype == np.uint8
            assert depth[view].shape == (size, size)
            assert depth[view].dtype == np.float32
            assert np.isfinite(depth[view]).all() and depth[view].min() > 0
            assert len(np.unique(rgb[view].reshape(-1, 3), axis=0)) > 5


def test_head_view_changes_where_a_cube_moves():
    scene = TASKS[0].initial_state(0)
    before = render_rgb(scene, "head", 32).astype(int)
    scene.cube("red").position[:2] += (0.08, 0.0)
    after = render_rgb(scene, "head", 32).astype(int)
    changed = np.abs(after - before).sum(-1) > 30
    assert 2 <= changed.sum() <= 60  # a cube is a few pixels at 32 x 32
    redness = after[..., 0] - after[..., 1:].mean(-1)
    assert (redness[changed] > 80).any()  # the red cube appeared somewhere


def test_wrist_depth_at_the_centre_is_the_distance_to_the_table():
    scene = _scene(effector_xyz=(-0.2, -0.2, 0.15))  # nothing below it
    size = 33  # odd: the centre pixel's ray is the optical axis
    depth = render_depth(scene, "wrist_left", size)
    eye_z = 0.15 + render.WRIST_OFFSET_M[2]
    ox, oy, oz = render.WRIST_OFFSET_M
    drop = oz + S.FINGER_REACH_M  # eye to fingertips, vertically
    axis_cos_down = drop / math.sqrt(ox ** 2 + oy ** 2 + drop ** 2)
    assert depth[16, 16] == pytest.approx(eye_z / axis_cos_down, rel=1e-5)
    head = render_depth(scene, "head", size)
    assert 0.5 < head.min() < head.max() < 5.0


def test_expert_demo_records_every_tick_with_depth():
    from gcvla_sim.record import expert_demo
    task = get_task("clutter/put_blue_cube_on_tray")
    demo = expert_demo(task, 0, 32)
    ticks = len(demo.actions)
    assert demo.success and demo.seed == HELD_OUT_SEED
    assert demo.images["head"].shape == (ticks, 32, 32, 3)
    assert demo.depth["wrist_left"].shape == (ticks, 32, 32)
    assert demo.states.shape == (ticks, 8)
    assert demo.actions.shape == (ticks, 7)
    # Replaying the recorded actions from the same initial state solves it.
    scene = task.initial_state(0, HELD_OUT_SEED)
    for a in demo.actions:
        scene.step(a)
    assert task.success(scene)
    # The wrist's depth shrinks as the gripper descends onto the cube.
    centre = demo.depth["wrist_left"][:, 16, 16]
    assert centre.min() < 0.6 * centre[0]


# ---- statistics --------------------------------------------------------------

def test_wilson_interval_matches_hand_computed_values():
    # z^2 = 3.841459; 0/50: high = z^2 / (50 + z^2); 50/50: low = 50 /
    # (50 + z^2); 25/50: 0.5 -+ z sqrt(0.25/50 + z^2/1e4) / (1 + z^2/50).
    assert wilson_interval(0, 50) == (0.0, pytest.approx(0.0713467, abs=1e-6))
    assert wilson_interval(50, 50) == (pytest.approx(0.9286533, abs=1e-6),
                                       1.0)
    low, high = wilson_interval(25, 50)
    assert (low, high) == (pytest.approx(0.3664451, abs=1e-6),
                           pytest.approx(0.6335549, abs=1e-6))
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_mcnemar_exact_p_from_discordant_pairs():
    assert mcnemar_exact_p(0, 0) == 1.0
    assert mcnemar_exact_p(0, 5) == pytest.approx(2 / 32)
    assert mcnemar_exact_p(9, 1) == pytest.approx(2 * 11 / 1024)
    assert mcnemar_exact_p(3, 3) == 1.0


def _results_file(path, successes, digest="sha256:cohort"):
    """A results file (gcvla-eval --out) of ablation `off` with the given
    success per (task, initial state)."""
    episodes = [{"suite": "tabletop", "task": task, "family": "reach",
                 "initial_state": i, "ablation": "off", "success": won}
                for (task, i), won in successes.items()]
    with open(path, "w") as f:
        json.dump({"protocol": {"initial_states_sha256": digest},
                   "episodes": episodes}, f)
    return f"{path}:off"


def test_compare_gives_paired_counts_mcnemar_and_the_interval_check(
        tmp_path):
    from gcvla_sim.compare import compare
    # Task r: 10 pairs, 6 both, 2 only a, 0 only b, 2 neither; task s: 4
    # pairs, 1 both, 0 only a, 1 only b, 2 neither.
    a_wins = [1, 1, 1, 1, 1, 1, 1, 1, 0, 0]
    b_wins = [1, 1, 1, 1, 1, 1, 0, 0, 0, 0]
    a = {("r", i): bool(w) for i, w in enumerate(a_wins)}
    b = {("r", i): bool(w) for i, w in enumerate(b_wins)}
    a.update({("s", 0): True, ("s", 1): False, ("s", 2): False,
              ("s", 3): False})
    b.update({("s", 0): True, ("s", 1): True, ("s", 2): False,
              ("s", 3): False})
    out = compare(_results_file(tmp_path / "a.json", a),
                  _results_file(tmp_path / "b.json", b))
    r = out["tabletop/r"]
    assert (r["pairs"], r["both"], r["only_a"], r["only_b"], r["neither"]) \
        == (10, 6, 2, 0, 2)
    assert r["mcnemar_exact_p"] == pytest.approx(mcnemar_exact_p(2, 0))
    assert r["a"]["successes"] == 8 and r["b"]["successes"] == 6
    # 6/10 against 8/10's interval [0.490, 0.943]: inside.
    assert r["a"]["ci95"] == list(wilson_interval(8, 10))
    assert r["b_inside_a_ci95"] is True
    s = out["tabletop/s"]
    assert (s["both"], s["only_a"], s["only_b"], s["neither"]) == \
        (1, 0, 1, 2)
    total = out["all"]
    assert (total["pairs"], total["both"], total["only_a"], total["only_b"],
            total["neither"]) == (14, 7, 2, 1, 4)
    assert total["delta_pp"] == pytest.approx(100.0 * (1 - 2) / 14)
    # 0/10 against 8/10: outside.
    c = {("r", i): False for i in range(10)}
    c.update({("s", i): False for i in range(4)})
    far = compare(_results_file(tmp_path / "a.json", a),
                  _results_file(tmp_path / "c.json", c))
    assert far["tabletop/r"]["b_inside_a_ci95"] is False
    with pytest.raises(ValueError, match="different cohorts"):
        compare(_results_file(tmp_path / "a.json", a),
                _results_file(tmp_path / "d.json", b, digest="sha256:other"))


# ---- the eval runner ---------------------------------------------------------

def test_ablation_presets_and_custom_specs():
    from gcvla_sim.rollout import parse_ablation
    assert parse_ablation("reader_removed") == (
        "reader_removed", {"gcrf_mode": "off", "reader_mode": "removed"})
    assert parse_ablation("mine=gcrf_mode:forced_on+placement:"
                          "terminal_impulse") == (
        "mine", {"gcrf_mode": "forced_on", "placement": "terminal_impulse"})
    for bad in ("nope", "x=gcrf_mode:sometimes", "x=seed:3"):
        with pytest.raises(ValueError):
            parse_ablation(bad)


def _eval(argv, capsys):
    from gcvla_sim import eval as gcvla_eval
    out = os.path.join(tempfile.mkdtemp(prefix="gcvla_sim_"), "r.json")
    assert gcvla_eval.main(argv + ["--out", out, "--quiet"]) == 0
    printed = capsys.readouterr().out
    with open(out) as f:
        return json.load(f), printed


TINY_PROTOCOL = ["--suites", "clutter", "--tasks",
                 "reach_yellow_cube,put_blue_cube_on_tray",
                 "--initial_states", "2", "--max_steps", "12",
                 "--actions_per_chunk", "5"]


def test_eval_against_the_tiny_server(server, capsys):
    results, printed = _eval(TINY_PROTOCOL + [
        "--address", server.address, "--ablations", "router,forced_on",
        "--episodes_in_parallel", "4"], capsys)
    assert results["format"] == "gcvla-sim-eval/1"
    assert results["model"]["config_name"] == "tiny"
    assert results["model"]["fingerprint"].startswith("sha256:")
    protocol = results["protocol"]
    assert protocol["suites"] == {"clutter": ["reach_yellow_cube",
                                              "put_blue_cube_on_tray"]}
    assert protocol["initial_state_seed"] == 1000
    assert set(protocol["ablations"]) == {"router", "forced_on"}
    episodes = results["episodes"]
    assert len(episodes) == 2 * 2 * 2
    for e in episodes:
        assert set(e) >= {"suite", "task", "initial_state", "ablation",
                          "success", "steps", "replans",
                          "router_interventions", "episode_id"}
        # Chunks of 5 executed actions: one replan per 5 ticks.
        assert e["replans"] == math.ceil(e["steps"] / 5)
        assert e["episode_id"] == (f"gcvla-sim/1000/clutter/{e['task']}/"
                                   f"{e['initial_state']:03d}")
        if e["ablation"] == "forced_on":
            assert e["router_interventions"] == e["replans"]
    table = results["table"]
    assert table["columns"] == ["router", "forced_on"]
    for row in table["tasks"]:
        for ablation, cell in row["cells"].items():
            mine = [e for e in episodes if e["task"] == row["task"] and
                    e["ablation"] == ablation]
            assert cell["episodes"] == len(mine) == 2
            assert cell["successes"] == sum(e["success"] for e in mine)
            assert cell["ci95"] == list(wilson_interval(cell["successes"],
                                                        2))
            assert cell["router_interventions"] == sum(
                e["router_interventions"] for e in mine)
    overall = table["mean_over_suites"]["cells"]["router"]
    assert overall["episodes"] == 4
    assert [c["ablation"] for c in results["comparisons"]] == ["forced_on"]
    assert results["timings"]["replans"] == sum(e["replans"]
                                                for e in episodes)
    assert "mean over suites" in printed and "reach_yellow_cube" in printed


def test_eval_is_reproducible_with_one_episode_in_flight(server, capsys):
    # One request per batch: the server's answers, and so the trajectories,
    # are bitwise the same run to run. (With several episodes in flight a
    # batched row can differ from the unbatched one in the last float bits.)
    argv = TINY_PROTOCOL + ["--address", server.address, "--ablations",
                            "off", "--episodes_in_parallel", "1"]
    first, _ = _eval(argv, capsys)
    second, _ = _eval(argv, capsys)
    assert [e["final_state"] for e in first["episodes"]] == \
        [e["final_state"] for e in second["episodes"]]
    assert first["protocol"]["initial_states_sha256"] == \
        second["protocol"]["initial_states_sha256"]


def test_server_seeds_follow_the_episode_ids(server):
    # The harness leaves seeds unset: the server derives x_0's seed from
    # (episode_id, step) as sha256(id + "\0" + step)[:8], little-endian.
    from gcvla_client import PolicyClient
    from gcvla_sim.rollout import EpisodeSpec, state_vector
    task = get_task("tabletop/reach_red_cube")
    spec = EpisodeSpec(task=task, initial_state=3)
    scene = task.initial_state(3)
    with PolicyClient(server.address, timeout=60) as client:
        episode = client.episode(spec.episode_id,
                                 instruction=task.instruction)
        for step in range(2):
            r = episode.act(render_views(scene, 32), state_vector(scene, 8))
            digest = hashlib.sha256(
                f"{spec.episode_id}\0{step}".encode()).digest()
            assert r.seed == int.from_bytes(digest[:8], "little")


def test_expert_mode_needs_no_server(capsys):
    results, printed = _eval(["--expert", "--suites", "tabletop",
                              "--initial_states", "5"], capsys)
    assert results["model"] == {"policy": "expert"}
    assert results["table"]["columns"] == ["expert"]
    cell = results["table"]["mean_over_suites"]["cells"]["expert"]
    assert (cell["successes"], cell["episodes"]) == (15, 15)
    assert all(e["replans"] == 0 for e in results["episodes"])


def test_eval_reports_outcomes_into_the_rollout_log(start_server, tmp_path,
                                                    capsys):
    """--report_outcomes labels every episode in a Stage-4 log: the loader
    joins each episode's steps to the success the eval recorded."""
    from gcvla_ref.rollouts import load_rollouts
    log_dir = tmp_path / "rollouts"
    served = start_server("--intra_op_threads", "1", "--rollout_log_dir",
                          str(log_dir), "--rollout_sigma", "0.3")
    results, _ = _eval(TINY_PROTOCOL + [
        "--address", served.address, "--ablations", "forced_on",
        "--report_outcomes"], capsys)
    rollouts = load_rollouts(str(log_dir))
    episodes = results["episodes"]
    assert rollouts.episodes == len(episodes) == 4
    assert rollouts.unlabeled_steps == 0
    replans = sum(e["replans"] for e in episodes)
    assert len(rollouts.success) == replans
    by_id = {e["episode_id"]: e["success"] for e in episodes}
    for episode_id, success in zip(rollouts.episode_id, rollouts.success):
        assert bool(success) == by_id[episode_id]
    assert (rollouts.sigma == np.float32(0.3)).all()


SHIPPED_REACH = os.path.join(REPO, "sim", "packages", "tiny-sim-reach")


def test_shipped_reach_policy_reaches_the_cube_when_served(start_server,
                                                           capsys):
    """sim/packages/tiny-sim-reach (gcvla_sim.train's result) served by
    gcvla_server, closed loop on held-out states: the trained policy
    reaches the red cube where random weights do not (95 % in the
    recipe's PyTorch evaluation; a rate, not bits, so it holds on any
    CPU)."""
    served = start_server("--model_dir", SHIPPED_REACH,
                          "--intra_op_threads", "1")
    results, _ = _eval([
        "--address", served.address, "--suites", "tabletop", "--tasks",
        "reach_red_cube", "--seed", "3000", "--initial_states", "8",
        "--ablations", "off", "--episodes_in_parallel", "4"], capsys)
    assert results["model"]["config_name"] == "tiny-sim-reach"
    successes = sum(e["success"] for e in results["episodes"])
    assert len(results["episodes"]) == 8
    assert successes >= 6, results["episodes"]
