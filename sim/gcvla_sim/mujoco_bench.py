"""The MuJoCo world's cost per replan, simulator side: the three views at
the model's image size plus the ticks between replans (the physics, the
robot state, the success check), from a scripted-expert episode.

    LP_NUM_THREADS=1 taskset -c 0 python3 -m gcvla_sim.mujoco_bench \\
        --sizes 32,64,224 --out docs/eval/mujoco_sim_cost.json

LP_NUM_THREADS=1 keeps Mesa's llvmpipe rasterizer on one thread and taskset
pins the process to one core: the figure is one core's. Prints and writes
JSON: per image size, the median and p95 of wall and CPU milliseconds per
replan (5 ticks + 3 views) and their split.
"""

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

from .mujoco_expert import expert_action
from .mujoco_world import VIEWS, MujocoWorld
from .tasks import get_task

TASK = "clutter/put_blue_cube_on_tray"


def measure(size, replans, ticks_per_replan=5):
    task = get_task(TASK)
    world = MujocoWorld(task.suite)
    world.render_rgb("head", size)  # the first render builds the GL context
    render_ms, physics_ms, cpu_ms, wall_ms = [], [], [], []
    state = 0
    while len(wall_ms) < replans:
        world.reset(task, state, seed=2000)
        state += 1
        for _ in range(task.max_steps // ticks_per_replan):
            c0, w0 = time.process_time(), time.perf_counter()
            for v in VIEWS:
                world.render_rgb(v, size)
            world.robot_state()
            w1 = time.perf_counter()
            done = False
            for _ in range(ticks_per_replan):
                world.step(expert_action(task, world))
                done = world.success(task)
                if done:
                    break
            w2 = time.perf_counter()
            render_ms.append((w1 - w0) * 1e3)
            physics_ms.append((w2 - w1) * 1e3)
            wall_ms.append((w2 - w0) * 1e3)
            cpu_ms.append((time.process_time() - c0) * 1e3)
            if done or len(wall_ms) >= replans:
                break

    def stats(x):
        return {"p50": round(float(np.percentile(x, 50)), 3),
                "p95": round(float(np.percentile(x, 95)), 3)}

    return {"image_size": size, "replans": len(wall_ms),
            "wall_ms": stats(wall_ms), "cpu_ms": stats(cpu_ms),
            "views_ms": stats(render_ms),
            "ticks_ms (physics + expert + success)": stats(physics_ms)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="32,64,224")
    p.add_argument("--replans", type=int, default=200)
    p.add_argument("--out", default="")
    args = p.parse_args(argv)
    results = {
        "task": TASK, "views": list(VIEWS), "ticks_per_replan": 5,
        "substeps_per_tick": 25, "supersample": "2 x 2 up to 64 px",
        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", ""),
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "machine": platform.processor() or platform.machine(),
        "load_average_at_start": os.getloadavg(),
        "sizes": [measure(int(s), args.replans)
                  for s in args.sizes.split(",")]}
    text = json.dumps(results, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
