"""Scripted-expert demonstrations in the MuJoCo world, as gcvla_sim.train
consumes them (`--world mujoco`): the same rows as train.collect, with the
world's three views (head, wrist_left, wrist_right).

Per kept tick: the three RGB views at the model's size, the 8-entry state,
the label chunk = the expert's next H_A actions from this state (an
open-loop roll-out of the stateless expert from a snapshot of the world,
then restored), the GC features of the depth change to the frame
gc_horizon ticks ahead on that roll-out, and the grounding targets (what
each view shows of the instructed cube, from the segmentation render; the
cube's centre relative to the grasp point). Half the episodes run with
Gaussian noise on the executed action (the labels stay the expert's).
Deterministic for the rng on one machine.
"""

import numpy as np

from .mujoco_expert import expert_action
from .mujoco_world import VIEWS, MujocoWorld

GC_GRID, GC_SUB, GC_CLIP_M = 10, 4, 0.1


def gc_features(depth_now, depth_future):
    """(S, S) depth at S = 10 * GC_SUB -> (100, GC_SUB**2) clipped deltas."""
    d = np.clip(depth_future - depth_now, -GC_CLIP_M, GC_CLIP_M)
    d = d.reshape(GC_GRID, GC_SUB, GC_GRID, GC_SUB).transpose(0, 2, 1, 3)
    return d.reshape(GC_GRID * GC_GRID, GC_SUB * GC_SUB).astype(np.float32)


def demo_row(world, task, image_size, horizon, gc_horizon):
    size_gc = GC_GRID * GC_SUB
    depth_now = {v: world.render_depth(v, size_gc) for v in VIEWS}
    row = {
        "images": np.stack([world.render_rgb(v, image_size) for v in VIEWS]),
        "state": world.robot_state(),
        "target_mask": np.stack([world.render_mask(v, image_size,
                                                   task.target)
                                 for v in VIEWS]),
        "target_rel": (world.cube_pose(task.target)[0] -
                       world.grasp_point()).astype(np.float32),
    }
    snapshot = world.save()
    chunk, future = [], None
    for k in range(max(horizon, gc_horizon)):
        a = expert_action(task, world)
        if k < horizon:
            chunk.append(a)
        world.step(a)
        if k + 1 == gc_horizon:
            future = {v: world.render_depth(v, size_gc) for v in VIEWS}
    world.restore(snapshot)
    row["chunk"] = np.stack(chunk)
    row["gc"] = np.stack([gc_features(depth_now[v], future[v])
                          for v in VIEWS])
    return row


def collect(tasks, states_per_task, seed, image_size, horizon, gc_horizon,
            noise_m, rng, t0, keep_fraction=1.0, log=print):
    """-> dict of arrays, one row per kept tick (train.collect's keys)."""
    rows = {"images": [], "state": [], "chunk": [], "gc": [],
            "target_mask": [], "target_rel": [], "task": []}
    episodes = successes = 0
    for ti, task in enumerate(tasks):
        world = MujocoWorld.for_task(task)
        for i in range(states_per_task):
            world.reset(task, i, seed)
            noisy = i % 2 == 1
            for _ in range(task.max_steps):
                if rng.random() < keep_fraction:
                    row = demo_row(world, task, image_size, horizon,
                                   gc_horizon)
                    for key, value in row.items():
                        rows[key].append(value)
                    rows["task"].append(ti)
                    action = row["chunk"][0].copy()
                else:
                    action = expert_action(task, world)
                if noisy:
                    action[:3] += rng.normal(0.0, noise_m, 3)
                world.step(action)
                if world.success(task):
                    successes += 1
                    break
            episodes += 1
        log(f"demos (mujoco): {task.task_id}: {states_per_task} episodes, "
            f"{len(rows['task'])} ticks so far")
    out = {k: np.stack(v) for k, v in rows.items()}
    out["episodes"] = episodes
    out["successes"] = successes
    return out
