"""Tasks, suites, fixed initial states and success predicates.

A task is one instruction in one scene layout family: `reach` (fingertips on
a cube), `push` (slide a cube onto a pad), `pick_place` (lift a cube and put
it on the tray). A suite is a set of tasks sharing the objects on the table,
as LIBERO's suites do. Every task has a fixed cohort of initial states:
state i of task T under seed s is drawn from
numpy.random.default_rng([s, crc32(T.task_id), i]), so it is the same on
every machine, does not depend on how many states are drawn, and differs
between tasks. PROTOCOL_SEED (1000, the paper's) gives the evaluation
cohort; HELD_OUT_SEED (2000) a disjoint one for tuning.

Everything here is immutable and thread-safe.
"""

import dataclasses
import hashlib
import json
import math
import zlib
from typing import Dict, Tuple

import numpy as np

from . import scene as S

PROTOCOL_SEED = 1000
HELD_OUT_SEED = 2000
FAMILIES = ("reach", "push", "pick_place")

# Episode length limits per family, in control ticks (one action each):
# about three times the scripted expert's longest episode on the protocol
# cohort (13, 35 and 33 ticks; docs/EVAL.md).
MAX_STEPS = {"reach": 40, "push": 100, "pick_place": 100}

# Success tolerances.
REACH_TOL_XY_M = 0.03  # grasp point within this of the cube's axis ...
REACH_TOL_Z_M = 0.01  # ... and fingertips at most this above its top


@dataclasses.dataclass(frozen=True)
class Task:
    suite: str
    name: str
    family: str  # one of FAMILIES
    instruction: str
    target: str  # cube name
    goal: str = ""  # pad (push) or tray (pick_place) name
    cubes: Tuple[str, ...] = ("red", "blue")  # every cube on the table

    @property
    def task_id(self):
        return f"{self.suite}/{self.name}"

    @property
    def max_steps(self):
        return MAX_STEPS[self.family]

    def success(self, scene):
        """The task's success predicate on a scene."""
        cube = scene.cube(self.target)
        held = scene.effector.held == cube.name
        if self.family == "reach":
            e = scene.effector.position
            dxy = float(np.linalg.norm(e[:2] - cube.position[:2]))
            fingertip_z = float(e[2]) - S.FINGER_REACH_M
            return dxy <= REACH_TOL_XY_M and \
                fingertip_z <= cube.top + REACH_TOL_Z_M
        if self.family == "push":
            return (not held and cube.position[2] < 2 * S.CUBE_HALF_M and
                    scene.pad(self.goal).contains(cube.position[:2]))
        tray = scene.tray(self.goal)
        return (not held and tray.contains(cube.position[:2]) and
                cube.position[2] - S.CUBE_HALF_M >= tray.height - 1e-9)

    def initial_state(self, index, seed=PROTOCOL_SEED):
        """Initial state `index` of this task's cohort under `seed`."""
        rng = np.random.default_rng([seed, zlib.crc32(
            self.task_id.encode()), index])
        return _sample_scene(self, rng)

    def initial_states(self, count=50, seed=PROTOCOL_SEED):
        return [self.initial_state(i, seed) for i in range(count)]


def _suite(name, cubes, specs):
    return {s[0]: Task(suite=name, name=s[0], family=s[1], instruction=s[2],
                       target=s[3], goal=s[4] if len(s) > 4 else "",
                       cubes=cubes) for s in specs}


SUITES: Dict[str, Dict[str, Task]] = {
    # Two cubes, a pad and a tray.
    "tabletop": _suite("tabletop", ("red", "blue"), [
        ("reach_red_cube", "reach", "reach the red cube", "red"),
        ("push_blue_cube_to_pad", "push",
         "push the blue cube onto the green pad", "blue", "green"),
        ("put_red_cube_on_tray", "pick_place", "put the red cube on the tray",
         "red", "tray"),
    ]),
    # Four cubes: the named one among three distractors.
    "clutter": _suite("clutter", ("red", "blue", "yellow", "purple"), [
        ("reach_yellow_cube", "reach", "touch the yellow cube", "yellow"),
        ("push_red_cube_to_pad", "push",
         "push the red cube onto the green pad", "red", "green"),
        ("put_blue_cube_on_tray", "pick_place",
         "pick up the blue cube and place it on the tray", "blue", "tray"),
    ]),
}


def get_task(task_id):
    suite, _, name = task_id.partition("/")
    try:
        return SUITES[suite][name]
    except KeyError:
        raise KeyError(f"no task {task_id!r}; tasks are "
                       f"{[t.task_id for t in all_tasks()]}") from None


def all_tasks(suites=None):
    names = list(SUITES) if suites is None else list(suites)
    for s in names:
        if s not in SUITES:
            raise KeyError(f"no suite {s!r}; suites are {list(SUITES)}")
    return [t for s in names for t in SUITES[s].values()]


def cohort_digest(tasks, count, seed=PROTOCOL_SEED):
    """sha256 of the initial states (their JSON): two runs evaluated the
    same cohort iff their digests match."""
    h = hashlib.sha256()
    for task in tasks:
        for scene in task.initial_states(count, seed):
            h.update(json.dumps(scene.to_dict(), sort_keys=True).encode())
    return "sha256:" + h.hexdigest()


# ---- initial-state sampler -------------------------------------------------

_MAX_TRIES = 10000
_CUBE_SPACING_M = 0.08
_SURFACE_MARGIN_M = 0.03  # cube edge to a pad's or the tray's edge
_PUSH_DISTANCE_M = (0.12, 0.26)  # target cube to the pad's centre
_PUSH_CLEARANCE_M = 0.07  # other cubes to the push path


def _sample_scene(task, rng):
    """Rejection sampling from rng only: the same rng state gives the same
    scene."""
    effector = S.Effector(
        position=np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.22, -0.10),
                           rng.uniform(0.14, 0.22)]),
        yaw=float(rng.uniform(-0.6, 0.6)), aperture=1.0)
    for _ in range(_MAX_TRIES):
        pad_xy = rng.uniform(-0.18, 0.18, 2)
        tray_xy = rng.uniform(-0.18, 0.18, 2)
        if np.abs(pad_xy - tray_xy).max() < S.PAD_HALF_M + S.TRAY_HALF_M + \
                0.05:
            continue
        pad = S.Pad("green", pad_xy)
        tray = S.Tray("tray", tray_xy)
        cubes = _place_cubes(task, rng, pad, tray)
        if cubes is not None:
            return S.Scene(effector, cubes, [pad], [tray])
    raise RuntimeError(f"{task.task_id}: no valid layout in {_MAX_TRIES} "
                       "tries")


def _place_cubes(task, rng, pad, tray):
    cubes = []
    for name in task.cubes:
        for _ in range(100):
            xy = rng.uniform(-0.24, 0.24, 2)
            yaw = float(rng.uniform(-math.pi / 4, math.pi / 4))
            if _cube_fits(xy, cubes, pad, tray):
                cubes.append(S.Cube(name, np.array([*xy, S.CUBE_HALF_M]),
                                    yaw))
                break
        else:
            return None
    if task.family == "push" and not _push_path_clear(task, cubes, pad, tray):
        return None
    return cubes


def _cube_fits(xy, cubes, pad, tray):
    for surface in (pad, tray):
        reach = surface.half + S.CUBE_HALF_M + _SURFACE_MARGIN_M
        if np.abs(xy - surface.center).max() < reach:
            return False
    return all(np.linalg.norm(xy - c.position[:2]) >= _CUBE_SPACING_M
               for c in cubes)


def _push_path_clear(task, cubes, pad, tray):
    """The target cube is a push away from the pad, the pusher has room
    behind it, and no other cube or the tray is on the way."""
    target = next(c for c in cubes if c.name == task.target)
    start = target.position[:2]
    dist = float(np.linalg.norm(pad.center - start))
    if not _PUSH_DISTANCE_M[0] <= dist <= _PUSH_DISTANCE_M[1]:
        return False
    u = (pad.center - start) / dist
    behind = start - u * 0.06
    if np.abs(behind).max() > S.WORKSPACE_HALF_M - 0.01:
        return False
    for c in cubes:
        if c is not target and _segment_distance(
                c.position[:2], behind, pad.center) < _PUSH_CLEARANCE_M:
            return False
    samples = np.linspace(0.0, 1.0, 25)[:, None] * (pad.center - behind) + \
        behind
    reach = tray.half + S.CUBE_HALF_M + 0.02
    return bool((np.abs(samples - tray.center).max(axis=1) >= reach).all())


def _segment_distance(point, a, b):
    ab = b - a
    t = float(np.clip(np.dot(point - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(point - (a + t * ab)))
