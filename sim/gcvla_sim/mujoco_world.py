"""The MuJoCo world: the same tasks, initial states, actions, robot state
and views as the kinematic scene, with contact physics (sim/mujoco/README.md).

    world = MujocoWorld.for_task(task)        # one per thread: not shared
    world.reset(task, 0, seed=PROTOCOL_SEED)  # the cohort's state 0
    world.step([dx, dy, dz, 0, 0, drz, gripper])
    world.render_rgb("wrist_left", 32); world.success(task)

The physics is gcvla_mujoco's (the C++ library over libmujoco in
sim/mujoco, built by the project's CMake into build/sim/mujoco; that
directory must be on PYTHONPATH). Initial
states are the kinematic cohort's (tasks.Task.initial_state), so the
cohort and its digest are the same in both worlds: the effector's grasp
point, yaw and open gripper, each cube's centre and yaw, the pad's and the
tray's centres. Nothing snaps: a cube is held only by the fingers' friction,
falls under gravity, and moves only when something touches it.

Success is read from the simulated state after each tick:
- reach: the grasp point within REACH_TOL_XY_M of the cube's centre
  horizontally and the fingertips at most REACH_TOL_Z_M above its top;
- push: the cube's centre over the pad, its bottom on the table, not
  gripped (not touched by both fingers);
- pick_place: the cube's centre over the tray, its bottom on the tray,
  touched by neither finger and slower than REST_SPEED_M_S, for
  REST_TICKS consecutive ticks.

A MujocoWorld belongs to one thread at a time (episodes on several threads
each take their own: `MujocoWorld.for_task` keeps one per thread and
scene).
"""

import hashlib
import json
import math
import os
import threading

import numpy as np

from . import scene as S
from .tasks import REACH_TOL_XY_M, REACH_TOL_Z_M

# The MJCF scenes are package data (pip installs them with gcvla_sim); the
# C++ library's tests and example read the same files.
SCENE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                         "mujoco_scenes")
SUITE_SCENES = {"tabletop": "tabletop.xml", "clutter": "clutter.xml"}
VIEWS = ("head", "wrist_left", "wrist_right")
SUBSTEPS_PER_TICK = 25  # x 2 ms: a 50 ms control tick (20 Hz)
REST_TICKS = 3
REST_SPEED_M_S = 0.02
RESTING_TOL_M = 0.005  # a cube's bottom this close to a surface rests on it
# Cubes start 0.1 mm into what they rest on: MuJoCo 2.2.2's box-box
# collision gives a spurious kick (~0.7 m/s) to a turned box whose face
# exactly touches another's at distance 0.
PLACE_DEPTH_M = 1e-4
FINGER_OPEN_OFFSET_M = 0.04  # finger offset from the axis, open
FINGER_SHUT_OFFSET_M = 0.006  # ... shut on nothing
FINGERS = ("finger_left", "finger_right")


def _import_module():
    """gcvla_mujoco, the compiled module: the CMake build puts it in
    build/sim/mujoco, which must be on PYTHONPATH."""
    try:
        import gcvla_mujoco
    except ImportError as e:
        raise ImportError(
            "gcvla_mujoco is not importable: install libmujoco-dev "
            "(deploy/install-deps.sh), build it (cmake --build build "
            "--target gcvla_mujoco) and put build/sim/mujoco on PYTHONPATH"
        ) from e
    return gcvla_mujoco


def yaw_quaternion(yaw):
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def quaternion_yaw(q):
    """Yaw of a body's x axis projected on the table, from (w, x, y, z)."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class MujocoWorld:
    """One suite's MJCF scene with the gantry arm; reset per episode."""

    _per_thread = threading.local()

    def __init__(self, suite):
        if suite not in SUITE_SCENES:
            raise KeyError(f"no MuJoCo scene for suite {suite!r}; scenes: "
                           f"{sorted(SUITE_SCENES)}")
        gm = _import_module()
        self.suite = suite
        self.sim = gm.World(os.path.join(SCENE_DIR, SUITE_SCENES[suite]))
        self.arm = gm.GantryArm(self.sim, SUBSTEPS_PER_TICK)
        self.cubes = ()
        self.pad_center = self.tray_center = None
        self.tick = 0
        self._resting = {}

    @classmethod
    def for_task(cls, task):
        """This thread's world for the task's suite (made on first use)."""
        cache = cls._per_thread.__dict__.setdefault("worlds", {})
        if task.suite not in cache:
            cache[task.suite] = cls(task.suite)
        return cache[task.suite]

    # ---- episode -----------------------------------------------------------

    def reset(self, task, index, seed):
        """The cohort's initial state `index` of `task` under `seed`."""
        return self.reset_to(task.initial_state(index, seed))

    def reset_to(self, scene):
        """Places a kinematic Scene's objects: effector, cubes, pad, tray."""
        names = tuple(c.name for c in scene.cubes)
        self.sim.reset()
        e = scene.effector
        self.arm.reset([float(v) for v in e.position], float(e.yaw),
                       e.is_open)
        for c in scene.cubes:
            x, y, z = (float(v) for v in c.position)
            self.sim.set_joint_position(
                f"cube_{c.name}",
                [x, y, z - PLACE_DEPTH_M, *yaw_quaternion(c.yaw)])
        self.pad_center = np.array(scene.pads[0].center, float)
        self.tray_center = np.array(scene.trays[0].center, float)
        self.sim.set_mocap_pose("pad", [*self.pad_center, 0.0],
                                [1.0, 0, 0, 0])
        self.sim.set_mocap_pose("tray", [*self.tray_center, 0.0],
                                [1.0, 0, 0, 0])
        self.sim.forward()
        self.cubes = names
        self.tick = 0
        self._resting = dict.fromkeys(names, 0)
        return self

    def step(self, action):
        """One control tick of [dx, dy, dz, drx, dry, drz, gripper]."""
        a = np.asarray(action, np.float64).ravel()
        if a.size != 7 or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 7 finite floats, got {a}")
        self.arm.act([float(v) for v in a])
        self.tick += 1
        for name in self.cubes:
            self._resting[name] = self._resting[name] + 1 \
                if self._rests_on_tray(name) else 0

    def save(self):
        """A snapshot restore() continues from bitwise (the whole mjData,
        servo targets included, and the rest counters)."""
        return self.sim.save(), self.tick, dict(self._resting)

    def restore(self, snapshot):
        sim, self.tick, resting = snapshot
        self.sim.restore(sim)
        self._resting = dict(resting)

    # ---- reading the state -------------------------------------------------

    def robot_state(self):
        return self.arm.robot_state().astype(np.float32)

    def grasp_point(self):
        return self.sim.body_pose("wrist")[0]

    def cube_pose(self, name):
        """-> (centre (3,), yaw)."""
        p, q = self.sim.body_pose(f"cube_{name}")
        return p, quaternion_yaw(q)

    def finger_contacts(self, name):
        """How many of the two fingers touch the cube."""
        return sum(self.sim.contact_between(f, f"cube_{name}")[0] > 0
                   for f in FINGERS)

    def gripped(self, name):
        return self.finger_contacts(name) == 2

    def _on_tray(self, name):
        p, _ = self.cube_pose(name)
        inside = np.abs(p[:2] - self.tray_center).max() <= S.TRAY_HALF_M
        bottom = float(p[2]) - S.CUBE_HALF_M
        return bool(inside and abs(bottom - S.TRAY_HEIGHT_M) <= RESTING_TOL_M)

    def _rests_on_tray(self, name):
        if not self._on_tray(name) or self.finger_contacts(name):
            return False
        v = self.sim.body_linear_velocity(f"cube_{name}")
        return float(np.linalg.norm(v)) < REST_SPEED_M_S

    def success(self, task):
        p, _ = self.cube_pose(task.target)
        if task.family == "reach":
            g = self.grasp_point()
            dxy = float(np.linalg.norm(g[:2] - p[:2]))
            fingertip_z = float(g[2]) - S.FINGER_REACH_M
            return dxy <= REACH_TOL_XY_M and \
                fingertip_z <= float(p[2]) + S.CUBE_HALF_M + REACH_TOL_Z_M
        if task.family == "push":
            on_pad = np.abs(p[:2] - self.pad_center).max() <= S.PAD_HALF_M
            on_table = float(p[2]) - S.CUBE_HALF_M <= RESTING_TOL_M
            return bool(on_pad and on_table and not self.gripped(task.target))
        return self._resting[task.target] >= REST_TICKS

    def scene(self):
        """The measured state as a kinematic Scene (for the experts, the
        digest and JSON): effector, cubes (centre, yaw), pad, tray; `held`
        names a cube both fingers touch."""
        q = self.robot_state()
        aperture = (float(q[6]) - FINGER_SHUT_OFFSET_M) / (
            FINGER_OPEN_OFFSET_M - FINGER_SHUT_OFFSET_M)
        held = next((n for n in self.cubes if self.gripped(n)), None)
        effector = S.Effector(self.grasp_point().copy(), float(q[5]),
                              float(np.clip(aperture, 0.0, 1.0)), held)
        cubes = []
        for name in self.cubes:
            p, yaw = self.cube_pose(name)
            cubes.append(S.Cube(name, p.copy(), yaw))
        return S.Scene(effector, cubes, [S.Pad("green", self.pad_center)],
                       [S.Tray("tray", self.tray_center)], tick=self.tick)

    def state_digest(self):
        """sha256 prefix of the measured state's JSON (final_state)."""
        text = json.dumps(self.scene().to_dict(), sort_keys=True).encode()
        return hashlib.sha256(text).hexdigest()[:16]

    # ---- views -------------------------------------------------------------

    def render_rgb(self, view, size):
        """(size, size, 3) uint8; 2 x 2 supersampled up to 64 x 64, where
        a cube is a few pixels wide (as the kinematic renderer)."""
        return self.sim.render(view, size, 2 if size <= 64 else 1)[0]

    def render_depth(self, view, size):
        """(size, size) float32 metres along the optical axis."""
        return self.sim.render(view, size, 1, depth=True)[1]

    def render_mask(self, view, size, cube_name):
        """(size, size) float32: the fraction of each pixel that shows the
        cube (2 x 2 samples per pixel up to 64 x 64)."""
        k = 2 if size <= 64 else 1
        ids = self.sim.render(view, size * k, 1, segmentation=True)[2]
        hit = (ids == self.sim.geom_id(f"cube_{cube_name}"))
        return hit.reshape(size, k, size, k).mean(axis=(1, 3)).astype(
            np.float32)
