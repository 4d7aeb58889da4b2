"""Scripted experts: one action per tick from the true scene state.

Each family's expert is a stateless function of the scene (it keeps no
memory between ticks), so it recovers from any state a policy leaves
behind, which is what makes it usable for the rollout loop of later stages
(relabelling, DAgger-style corrections). Actions are the simulator's action
vector [dx, dy, dz, drx, dry, drz, gripper] (see scene.Scene.step).

- reach: travel at hover height above the cube, descend until the
  fingertips touch its top.
- push: travel at hover height to a point behind the cube on the line from
  the pad's centre through the cube, descend to table level with the gripper
  closed, push towards the pad's centre re-aiming every tick; lift and
  approach again when the cube slides off the line.
- pick_place: travel above the cube turning the gripper to the cube's yaw,
  descend open, close, lift to hover height, travel above the tray, lower
  the cube onto it and open.
"""

import numpy as np

from . import scene as S

HOVER_M = 0.12  # grasp-point height for travel
PUSH_STEP_M = 0.02  # pushing speed per tick (slower than MAX_STEP_M)
OPEN, CLOSE = -1.0, 1.0


def expert_action(task, scene):
    """The expert's next action for `task` in `scene` (7 floats)."""
    if task.family == "reach":
        return _reach(task, scene)
    if task.family == "push":
        return _push(task, scene)
    return _pick_place(task, scene)


def _action(delta_xyz, yaw=0.0, gripper=OPEN):
    d = np.clip(np.asarray(delta_xyz, float), -S.MAX_STEP_M, S.MAX_STEP_M)
    return np.array([d[0], d[1], d[2], 0.0, 0.0,
                     np.clip(yaw, -S.MAX_YAW_RAD, S.MAX_YAW_RAD), gripper],
                    np.float32)


def _travel(p, goal_xy, goal_z, tol_xy=0.004):
    """Delta towards (goal_xy, goal_z): lift to hover height before moving
    sideways, move sideways at hover height, then descend. -> (delta,
    arrived above goal)."""
    exy = goal_xy - p[:2]
    far = float(np.linalg.norm(exy)) > tol_xy
    if far and p[2] < HOVER_M - 0.005:
        return np.array([0.0, 0.0, HOVER_M - p[2]]), False
    if far:
        return np.array([exy[0], exy[1], HOVER_M - p[2]]), False
    return np.array([exy[0], exy[1], goal_z - p[2]]), True


def _reach(task, scene):
    cube = scene.cube(task.target)
    touch_z = cube.top + S.FINGER_REACH_M
    delta, _ = _travel(scene.effector.position, cube.position[:2], touch_z,
                       tol_xy=0.01)
    return _action(delta, gripper=CLOSE)


def _push(task, scene):
    e = scene.effector
    p = e.position
    cube = scene.cube(task.target)
    pad = scene.pad(task.goal)
    to_pad = pad.center - cube.position[:2]
    u = to_pad / max(float(np.linalg.norm(to_pad)), 1e-9)
    rel = p[:2] - cube.position[:2]
    along = float(rel @ u)
    lateral = float(rel @ np.array([-u[1], u[0]]))
    contact = S.PUSHER_RADIUS_M + S.CUBE_HALF_M
    push_z = S.FINGER_REACH_M
    low = p[2] < push_z + 0.01
    behind = along < -contact + 0.006 and abs(lateral) < 0.012
    if low and behind:
        # Aim the effector 1 cm into the cube along the line to the pad: the
        # contact then shoves the cube towards the pad.
        aim = cube.position[:2] - u * (contact - 0.01) - p[:2]
        norm = float(np.linalg.norm(aim))
        step = aim * min(1.0, PUSH_STEP_M / max(norm, 1e-9))
        return _action([step[0], step[1], push_z - p[2]], gripper=CLOSE)
    if low:  # beside or in front of the cube: get out and come again
        return _action([0.0, 0.0, HOVER_M - p[2]], gripper=CLOSE)
    start = cube.position[:2] - u * (contact + 0.015)
    delta, _ = _travel(p, start, push_z)
    return _action(delta, gripper=CLOSE)


def _pick_place(task, scene):
    e = scene.effector
    p = e.position
    cube = scene.cube(task.target)
    if e.held is not None and e.held != cube.name:
        return _action([0.0, 0.0, 0.0], gripper=OPEN)
    if e.held == cube.name:
        tray = scene.tray(task.goal)
        place_z = tray.height + S.CUBE_HALF_M
        delta, above = _travel(p, tray.center, place_z, tol_xy=0.01)
        lowered = above and p[2] <= place_z + 0.003
        return _action(delta, gripper=OPEN if lowered else CLOSE)
    yaw_error = S.quarter_turn_error(cube.yaw, e.yaw)
    aligned = abs(yaw_error) < 0.05
    if not aligned:  # turn first (and do not descend) until aligned
        delta, _ = _travel(p, cube.position[:2], HOVER_M)
        return _action(delta, yaw=yaw_error, gripper=OPEN)
    delta, above = _travel(p, cube.position[:2], cube.position[2])
    at_grasp = above and abs(p[2] - cube.position[2]) < 0.004
    if at_grasp and e.aperture > 0.2:
        return _action([0.0, 0.0, 0.0], yaw=yaw_error, gripper=CLOSE)
    return _action(delta, yaw=yaw_error, gripper=OPEN)
