"""Demonstrations: the scripted expert's episode as arrays, one row per
control tick (the observation before the action, and the action), for
training a policy on the simulator.

    demo = expert_demo(get_task("clutter/put_blue_cube_on_tray"), 0, 32,
                       seed=HELD_OUT_SEED)
    demo.images["head"]   # (T, 32, 32, 3) uint8
    demo.depth["head"]    # (T, 32, 32) float32 metres (GC targets)
    demo.states           # (T, 8) Scene.robot_state()
    demo.actions          # (T, 7) [dx dy dz drx dry drz gripper]

Train on HELD_OUT_SEED (or other seeds), not on PROTOCOL_SEED: that cohort
is the evaluation's. No server; thread-safe (no shared state).
"""

import dataclasses
from typing import Dict

import numpy as np

from . import render
from .expert import expert_action
from .tasks import HELD_OUT_SEED


@dataclasses.dataclass
class Demo:
    task_id: str
    instruction: str
    initial_state: int
    seed: int
    images: Dict[str, np.ndarray]
    depth: Dict[str, np.ndarray]
    states: np.ndarray
    actions: np.ndarray
    success: bool  # the last action solved the task


def expert_demo(task, initial_state, image_size, seed=HELD_OUT_SEED,
                depth=True, views=render.VIEWS):
    scene = task.initial_state(initial_state, seed)
    images = {v: [] for v in views}
    depths = {v: [] for v in views} if depth else {}
    states, actions = [], []
    success = False
    for _ in range(task.max_steps):
        for v in views:
            images[v].append(render.render_rgb(scene, v, image_size))
            if depth:
                depths[v].append(render.render_depth(scene, v, image_size))
        states.append(scene.robot_state())
        action = expert_action(task, scene)
        actions.append(action)
        scene.step(action)
        if task.success(scene):
            success = True
            break
    return Demo(task.task_id, task.instruction, initial_state, seed,
                {v: np.stack(x) for v, x in images.items()},
                {v: np.stack(x) for v, x in depths.items()},
                np.stack(states), np.stack(actions).astype(np.float32),
                success)
