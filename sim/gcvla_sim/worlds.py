"""The two worlds an episode can run in, behind one episode interface:

- `kinematic` (the default; numpy only): scene.Scene's rules and
  render.py's ray casting; head and wrist_left views.
- `mujoco`: mujoco_world.MujocoWorld, contact physics through libmujoco
  (built in sim/mujoco); head, wrist_left and wrist_right views.

Both take the same tasks, the same initial-state cohorts (so the same
digest), the same action rows and the same 8-entry robot state.

    episode = start_episode("mujoco", task, initial_state=0, seed=1000)
    episode.render_rgb("head", 32); episode.robot_state()
    episode.step(action); episode.success()

An episode belongs to the thread that started it.
"""

import hashlib
import json

from . import expert, render

WORLDS = ("kinematic", "mujoco")


def world_views(world):
    """The camera slots a world renders, in slot order."""
    if world == "kinematic":
        return render.VIEWS
    if world == "mujoco":
        from .mujoco_world import VIEWS
        return VIEWS
    raise ValueError(f"world={world!r}; worlds are {', '.join(WORLDS)}")


def start_episode(world, task, initial_state, seed):
    if world == "kinematic":
        return KinematicEpisode(task, initial_state, seed)
    if world == "mujoco":
        return MujocoEpisode(task, initial_state, seed)
    raise ValueError(f"world={world!r}; worlds are {', '.join(WORLDS)}")


class KinematicEpisode:
    def __init__(self, task, initial_state, seed):
        self.task = task
        self.scene = task.initial_state(initial_state, seed)

    def step(self, action):
        self.scene.step(action)

    def success(self):
        return self.task.success(self.scene)

    def robot_state(self):
        return self.scene.robot_state()

    def render_rgb(self, view, size):
        return render.render_rgb(self.scene, view, size)

    def expert_action(self):
        return expert.expert_action(self.task, self.scene)

    def final_state(self):
        text = json.dumps(self.scene.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(text).hexdigest()[:16]


class MujocoEpisode:
    def __init__(self, task, initial_state, seed):
        from .mujoco_world import MujocoWorld
        self.task = task
        self.world = MujocoWorld.for_task(task).reset(task, initial_state,
                                                      seed)

    def step(self, action):
        self.world.step(action)

    def success(self):
        return self.world.success(self.task)

    def robot_state(self):
        return self.world.robot_state()

    def render_rgb(self, view, size):
        return self.world.render_rgb(view, size)

    def expert_action(self):
        from .mujoco_expert import expert_action
        return expert_action(self.task, self.world)

    def final_state(self):
        return self.world.state_digest()
