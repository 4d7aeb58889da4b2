"""gcvla_sim's MuJoCo world (sim/mujoco, gcvla_sim.mujoco_world): the
physics holds grasps by friction only, moves cubes only through contact,
the three cameras see what they should, a seed replays bitwise on one
machine, and the scripted expert meets its rate.

Needs gcvla_mujoco, which the CMake build makes (build/sim/mujoco) when
libmujoco-dev is installed (deploy/install-deps.sh installs it), on
PYTHONPATH (ctest python_mujoco_world sets it); without it the test fails,
naming what to build.
Bitwise comparisons are between two runs of the same computation in this
process (docs/TESTING.md): never across machines.
"""

import json
import os

import numpy as np
import pytest

from gcvla_sim import scene as S
from gcvla_sim import eval as sim_eval
from gcvla_sim.mujoco_expert import expert_action
from gcvla_sim.mujoco_world import MujocoWorld, VIEWS
from gcvla_sim.tasks import FAMILIES, all_tasks, cohort_digest, get_task
from gcvla_testing.fixtures import REPO

HOVER = 0.12


def _scene(cubes, effector=(0.0, -0.15, 0.18), yaw=0.0):
    """A tabletop Scene: cubes {name: (x, y, yaw)}, pad and tray out of
    the way at the far corners."""
    return S.Scene(
        S.Effector(np.array(effector, float), yaw, 1.0),
        [S.Cube(n, np.array([x, y, S.CUBE_HALF_M]), cy)
         for n, (x, y, cy) in cubes.items()],
        [S.Pad("green", np.array([0.2, 0.2]))],
        [S.Tray("tray", np.array([-0.2, 0.2]))])


def _world(scene):
    return MujocoWorld("tabletop").reset_to(scene)


def _move_to(world, xyz, gripper, ticks=12):
    for _ in range(ticks):
        d = np.asarray(xyz) - world.grasp_point()
        world.step([*np.clip(d, -0.04, 0.04), 0, 0, 0, gripper])


def test_grasped_cube_stays_in_the_fingers_through_a_lift_and_falls_when_they_open():
    world = _world(_scene({"red": (0.05, 0.0, 0.0), "blue": (-0.15, -0.1, 0.0)}))
    _move_to(world, (0.05, 0.0, HOVER), -1)
    _move_to(world, (0.05, 0.0, S.CUBE_HALF_M + 0.003), -1)
    assert world.finger_contacts("red") == 0  # open fingers straddle it
    for _ in range(4):
        world.step([0, 0, 0, 0, 0, 0, 1])  # close
    assert world.gripped("red")
    _move_to(world, (0.05, 0.0, HOVER), 1, ticks=15)
    cube, _ = world.cube_pose("red")
    grasp = world.grasp_point()
    assert grasp[2] == pytest.approx(HOVER, abs=0.005)
    # Lifted 10 cm with the fingers, by friction alone: no weld, no snap.
    assert cube[2] > 0.10
    assert abs(cube[2] - (grasp[2] - 0.003)) < 0.006
    assert world.sim.contact_between("cube_red", "world")[0] == 0
    held_z = cube[2]
    for _ in range(10):  # hold still: it does not creep out
        world.step([0, 0, 0, 0, 0, 0, 1])
    assert abs(world.cube_pose("red")[0][2] - held_z) < 0.002
    for _ in range(12):  # open: it falls and lands on the table
        world.step([0, 0, 0, 0, 0, 0, -1])
    cube, _ = world.cube_pose("red")
    assert cube[2] == pytest.approx(S.CUBE_HALF_M, abs=0.002)
    assert world.finger_contacts("red") == 0
    assert world.sim.contact_between("cube_red", "world")[0] > 0


def test_a_push_moves_a_cube_only_through_contact():
    world = _world(_scene({"red": (0.0, 0.0, 0.0), "blue": (-0.2, -0.15, 0.0)}))
    red0 = world.cube_pose("red")[0].copy()
    blue0 = world.cube_pose("blue")[0].copy()
    # Shut gripper lowered beside the cube, 6 cm off: nothing touches it.
    _move_to(world, (0.0, -0.06, HOVER), 1)
    _move_to(world, (0.0, -0.06, 0.025), 1)
    assert world.sim.contact_between("finger_left", "cube_red")[0] == 0
    # (z settles by 0.05 mm into its contact with the table.)
    assert np.abs(world.cube_pose("red")[0][:2] - red0[:2]).max() < 1e-6
    touched = still = 0
    for _ in range(10):  # push along +y at 1.5 cm per tick
        before = world.cube_pose("red")[0].copy()
        world.step([0, 0.015, 0.0, 0, 0, 0, 1])
        contact = sum(world.sim.contact_between(f, "cube_red")[0]
                      for f in ("finger_left", "finger_right"))
        moved = np.linalg.norm(world.cube_pose("red")[0][:2] - before[:2])
        touched += contact > 0  # (a pushed cube slides ahead: often 0)
        # The fingers' front faces (4 mm thick, 9 mm ahead of the grasp
        # point at yaw 0) short of the cube's back face all tick long: the
        # cube has not moved.
        front = world.grasp_point()[1] + 0.009
        if front < before[1] - S.CUBE_HALF_M - 1e-3:
            still += 1
            assert moved < 1e-6
    red1 = world.cube_pose("red")[0]
    assert still >= 1 and touched >= 1
    assert red1[1] - red0[1] > 0.05  # pushed 5+ cm along y
    assert abs(red1[0] - red0[0]) < 0.02
    assert red1[2] == pytest.approx(S.CUBE_HALF_M, abs=0.002)  # slid
    assert np.abs(world.cube_pose("blue")[0][:2] - blue0[:2]).max() < 1e-6


def _visible(world, view, size=48):
    ids = world.sim.render(view, size, 1, segmentation=True)[2]
    return {name: int((ids == world.sim.geom_id(f"cube_{name}")).sum())
            for name in world.cubes}


def test_each_camera_sees_the_cubes_it_should():
    # Red under the gripper, blue at the table's far left corner.
    world = _world(_scene({"red": (0.1, 0.05, 0.0), "blue": (-0.24, 0.2, 0.0)},
                          effector=(0.1, 0.05, 0.09)))
    head = _visible(world, "head")
    assert head["red"] > 0 and head["blue"] > 0  # the head sees the table
    for view in ("wrist_left", "wrist_right"):
        seen = _visible(world, view)
        assert seen["red"] > 20, (view, seen)  # the cube between the fingers
        assert seen["blue"] == 0, (view, seen)  # 35 cm off, out of view
    # The wrist cameras ride on the gripper: over blue, they see blue.
    _move_to(world, (-0.24, 0.2, 0.09), -1, ticks=20)
    for view in ("wrist_left", "wrist_right"):
        seen = _visible(world, view)
        assert seen["blue"] > 20 and seen["red"] == 0, (view, seen)
    # Three distinct views, RGB uint8 at the asked size.
    images = [world.render_rgb(v, 32) for v in VIEWS]
    assert all(i.shape == (32, 32, 3) and i.dtype == np.uint8
               for i in images)
    assert not np.array_equal(images[0], images[1])
    assert not np.array_equal(images[1], images[2])
    depth = world.render_depth("head", 40)
    assert depth.shape == (40, 40) and 0.5 < depth.min() < depth.max() < 5


def _expert_episode(world, task, index):
    world.reset(task, index, seed=1000)
    frames = []
    for _ in range(task.max_steps):
        world.step(expert_action(task, world))
        if world.tick % 10 == 0:
            frames.append(world.render_rgb("wrist_left", 32))
        if world.success(task):
            break
    return world.tick, world.state_digest(), frames


def test_two_runs_of_a_seed_are_identical():
    task = get_task("clutter/put_blue_cube_on_tray")
    first = _expert_episode(MujocoWorld("clutter"), task, 3)
    again = _expert_episode(MujocoWorld("clutter"), task, 3)  # fresh world
    reused = MujocoWorld.for_task(task)
    _expert_episode(reused, get_task("clutter/push_red_cube_to_pad"), 5)
    third = _expert_episode(reused, task, 3)  # after another episode
    for other in (again, third):
        assert other[:2] == first[:2]
        assert all(np.array_equal(a, b) for a, b in zip(first[2], other[2]))
    # A snapshot continues bitwise as the world it was taken from.
    world = MujocoWorld("clutter").reset(task, 3, seed=1000)
    for _ in range(15):
        world.step(expert_action(task, world))
    saved = world.save()
    for _ in range(10):
        world.step(expert_action(task, world))
    after = world.state_digest()
    world.restore(saved)
    for _ in range(10):
        world.step(expert_action(task, world))
    assert world.state_digest() == after


def test_initial_states_are_the_kinematic_cohort_placed_in_the_physics():
    for task in all_tasks():
        scene = task.initial_state(7)
        world = MujocoWorld.for_task(task).reset(task, 7, seed=1000)
        placed = world.scene()
        q = world.robot_state()
        np.testing.assert_allclose(q[:3], scene.effector.position, atol=1e-6)
        assert q[6] == pytest.approx(0.04)  # open
        for cube in scene.cubes:
            p, yaw = world.cube_pose(cube.name)
            np.testing.assert_allclose(p, cube.position, atol=2e-4)
            assert S.quarter_turn_error(cube.yaw, yaw) == pytest.approx(
                0, abs=1e-6)
        assert not world.success(task)
        assert placed.tray("tray").contains(scene.tray("tray").center)
    # The same cohort, so the same digest as the kinematic world's.
    digest = cohort_digest(all_tasks(), 50)
    assert digest == ("sha256:1d5aa028832b6e85eb721c12fcdaa59f4c5203aaf8e5"
                      "07f73c9c92ce797dba74")


def test_the_expert_meets_its_rate_on_a_sample_of_states():
    """The first 8 protocol states of every task (16 per family): >= 95 %
    per family (docs/EVAL.md has all 300)."""
    done = {f: [] for f in FAMILIES}
    for task in all_tasks():
        world = MujocoWorld.for_task(task)
        for i in range(8):
            world.reset(task, i, seed=1000)
            ok = False
            for _ in range(task.max_steps):
                world.step(expert_action(task, world))
                if world.success(task):
                    ok = True
                    break
            done[task.family].append(ok)
    for family, outcomes in done.items():
        assert np.mean(outcomes) >= 0.95, (family, outcomes)


def test_pick_and_place_succeeds_only_once_released_and_resting():
    task = get_task("tabletop/put_red_cube_on_tray")
    world = MujocoWorld.for_task(task).reset(task, 0, seed=1000)
    held_over_tray = False
    for _ in range(task.max_steps):
        world.step(expert_action(task, world))
        cube, _ = world.cube_pose("red")
        if world.gripped("red") and world.scene().tray("tray").contains(
                cube[:2]):
            held_over_tray = True
            assert not world.success(task)  # not while held
        if world.success(task):
            break
    assert held_over_tray and world.success(task)
    assert world.finger_contacts("red") == 0
    cube, _ = world.cube_pose("red")
    assert cube[2] == pytest.approx(S.TRAY_HEIGHT_M + S.CUBE_HALF_M,
                                    abs=0.003)


def test_eval_runs_the_expert_in_the_mujoco_world(tmp_path, capsys):
    out = tmp_path / "expert.json"
    assert sim_eval.main(["--expert", "--world", "mujoco", "--suites",
                          "tabletop", "--initial_states", "2", "--quiet",
                          "--out", str(out)]) == 0
    capsys.readouterr()
    results = json.loads(out.read_text())
    assert results["protocol"]["world"] == "mujoco"
    assert results["model"] == {"policy": "expert"}
    assert [e["success"] for e in results["episodes"]] == [True] * 6


def test_server_policy_sends_the_three_views(server, tmp_path, capsys):
    """The embedded tiny package (random weights) driven from the MuJoCo
    world: all three camera slots are sent, and a replan happens every 5
    ticks."""
    out = tmp_path / "served.json"
    assert sim_eval.main([
        "--address", server.address, "--world", "mujoco", "--suites",
        "clutter", "--tasks", "reach_yellow_cube", "--initial_states", "2",
        "--max_steps", "10", "--ablations", "off", "--quiet",
        "--out", str(out)]) == 0
    capsys.readouterr()
    results = json.loads(out.read_text())
    assert results["model"]["views_sent"] == list(VIEWS)
    assert results["protocol"]["world"] == "mujoco"
    assert [e["replans"] for e in results["episodes"]] == [2, 2]


SHIPPED_MUJOCO_REACH = os.path.join(REPO, "sim", "packages",
                                    "tiny-mujoco-reach")


def test_shipped_mujoco_reach_policy_reaches_the_cube_when_served(
        start_server, tmp_path, capsys):
    """sim/packages/tiny-mujoco-reach (the recipe on the MuJoCo world's
    reach tasks) served by gcvla_server, closed loop in the physics on
    held-out states of both reach tasks: it reaches the cube where random
    weights do not (96 of 100 on the protocol; a rate, not bits, so it
    holds on any CPU)."""
    served = start_server("--model_dir", SHIPPED_MUJOCO_REACH,
                          "--intra_op_threads", "1")
    out = tmp_path / "reach.json"
    assert sim_eval.main([
        "--address", served.address, "--world", "mujoco", "--tasks",
        "reach_red_cube,reach_yellow_cube", "--seed", "3000",
        "--initial_states", "5", "--ablations", "off",
        "--episodes_in_parallel", "4", "--quiet", "--out", str(out)]) == 0
    capsys.readouterr()
    results = json.loads(out.read_text())
    assert results["model"]["config_name"] == "tiny-mujoco-reach"
    assert len(results["episodes"]) == 10
    assert sum(e["success"] for e in results["episodes"]) >= 7, \
        results["episodes"]
