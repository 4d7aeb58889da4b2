"""gcvla_sim: a numpy tabletop simulator and the closed-loop evaluation
harness for gcvla-serve.

    from gcvla_sim import get_task, render_views, expert_action
    task = get_task("tabletop/put_red_cube_on_tray")
    scene = task.initial_state(0)            # fixed cohort, seed 1000
    views = render_views(scene, 32)          # {"head": HxWx3 uint8, ...}
    scene.step(expert_action(task, scene))   # [dx dy dz drx dry drz grip]
    task.success(scene)

The eval runner: `python3 -m gcvla_sim.eval` (console script gcvla-eval).
"""

__version__ = "0.1.0"

from .expert import expert_action  # noqa: F401
from .render import VIEWS, render_depth, render_rgb, render_views  # noqa
from .scene import Scene  # noqa: F401
from .stats import mcnemar_exact_p, wilson_interval  # noqa: F401
from .tasks import (HELD_OUT_SEED, PROTOCOL_SEED, SUITES, Task,  # noqa: F401
                    all_tasks, get_task)

__all__ = ["expert_action", "VIEWS", "render_depth", "render_rgb",
           "render_views", "Scene", "mcnemar_exact_p", "wilson_interval",
           "HELD_OUT_SEED", "PROTOCOL_SEED", "SUITES", "Task", "all_tasks",
           "get_task"]
