"""Pictures of the MuJoCo world for docs/EVAL.md: the three views of one
protocol state, and a strip of a scripted-expert pick-and-place episode
(head view every few ticks, with the wrist_left view under it).

    PYTHONPATH=client/python:sim:build/sim/mujoco /usr/bin/python3 \\
        -m gcvla_sim.mujoco_figure --views docs/mujoco_views.png \\
        --strip docs/mujoco_episode.png

Needs python3-pil.
"""

import argparse
import sys

import numpy as np
from PIL import Image

from .mujoco_expert import expert_action
from .mujoco_world import VIEWS, MujocoWorld
from .tasks import get_task

TASK = "clutter/put_blue_cube_on_tray"


def views_picture(world, size, gap=6):
    tiles = [world.render_rgb(v, size) for v in VIEWS]
    out = np.full((size, len(tiles) * (size + gap) - gap, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        out[:, i * (size + gap):i * (size + gap) + size] = t
    return out


def episode_strip(task, world, size, every, gap=4):
    world.reset(task, 0, seed=1000)
    columns = []
    for _ in range(task.max_steps):
        if world.tick % every == 0:
            columns.append(np.concatenate(
                [world.render_rgb("head", size),
                 np.full((gap, size, 3), 255, np.uint8),
                 world.render_rgb("wrist_left", size)], 0))
        world.step(expert_action(task, world))
        if world.success(task):
            break
    columns.append(np.concatenate(
        [world.render_rgb("head", size), np.full((gap, size, 3), 255,
                                                  np.uint8),
         world.render_rgb("wrist_left", size)], 0))
    out = np.full((columns[0].shape[0],
                   len(columns) * (size + gap) - gap, 3), 255, np.uint8)
    for i, c in enumerate(columns):
        out[:, i * (size + gap):i * (size + gap) + size] = c
    return out, world.tick


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--views", required=True)
    p.add_argument("--strip", required=True)
    p.add_argument("--size", type=int, default=160)
    p.add_argument("--every", type=int, default=4)
    args = p.parse_args(argv)
    task = get_task(TASK)
    world = MujocoWorld(task.suite).reset(task, 0, seed=1000)
    Image.fromarray(views_picture(world, args.size)).save(args.views)
    strip, ticks = episode_strip(task, world, args.size * 3 // 4, args.every)
    Image.fromarray(strip).save(args.strip)
    print(f"{args.views}: {TASK} state 0, views {', '.join(VIEWS)}; "
          f"{args.strip}: the expert's episode, {ticks} ticks, every "
          f"{args.every}th")
    return 0


if __name__ == "__main__":
    sys.exit(main())
