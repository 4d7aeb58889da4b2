"""Scripted experts for the MuJoCo world: one action per tick from the
measured state, stateless like the kinematic ones (expert.py), so they
recover from whatever a policy or a slip leaves behind.

- reach: at hover height over the cube, then down with the gripper shut
  until the fingertips are just above its top.
- push: shut gripper at fingertip height 5 mm above the table behind the
  cube on the line from the pad's centre through it; push towards the
  pad, re-aiming every tick; lift and come again when the cube has slid
  off the line.
- pick_place: turn the open gripper to the cube's yaw over it, descend
  around it, close until both fingers grip, lift, carry over the tray,
  lower it to 4 mm above the tray and open; once it rests there, rise and
  stay open. Fingers that shut on nothing open again (a retry).
"""

import numpy as np

from . import scene as S
from .expert import CLOSE, HOVER_M, OPEN, _action, _travel

PUSH_Z_M = S.FINGER_REACH_M + 0.005  # grasp point: fingertips 5 mm up
PUSH_STEP_M = 0.015
GRASP_DZ_M = 0.003  # grasp point above the cube's centre
PLACE_CLEARANCE_M = 0.004


def expert_action(task, world):
    """The expert's next action for `task` in a MujocoWorld."""
    scene = world.scene()
    if task.family == "reach":
        return _reach(task, scene)
    if task.family == "push":
        return _push(task, scene)
    return _pick_place(task, world, scene)


def _reach(task, scene):
    cube = scene.cube(task.target)
    touch_z = cube.top + S.FINGER_REACH_M + 0.004
    delta, _ = _travel(scene.effector.position, cube.position[:2], touch_z,
                       tol_xy=0.01)
    return _action(delta, gripper=CLOSE)


def _push(task, scene):
    p = scene.effector.position
    cube = scene.cube(task.target)
    pad = scene.pad(task.goal)
    to_pad = pad.center - cube.position[:2]
    u = to_pad / max(float(np.linalg.norm(to_pad)), 1e-9)
    rel = p[:2] - cube.position[:2]
    along = float(rel @ u)
    lateral = float(rel @ np.array([-u[1], u[0]]))
    contact = S.CUBE_HALF_M + 0.012  # cube half + the shut fingers' half
    low = p[2] < PUSH_Z_M + 0.01
    behind = along < -contact + 0.008 and abs(lateral) < 0.012
    if low and behind:
        aim = cube.position[:2] - u * (contact - 0.012) - p[:2]
        norm = float(np.linalg.norm(aim))
        step = aim * min(1.0, PUSH_STEP_M / max(norm, 1e-9))
        return _action([step[0], step[1], PUSH_Z_M - p[2]], gripper=CLOSE)
    if low:  # beside or in front of the cube: get out and come again
        return _action([0.0, 0.0, HOVER_M - p[2]], gripper=CLOSE)
    start = cube.position[:2] - u * (contact + 0.02)
    delta, _ = _travel(p, start, PUSH_Z_M)
    return _action(delta, gripper=CLOSE)


def _pick_place(task, world, scene):
    e = scene.effector
    p = e.position
    cube = scene.cube(task.target)
    tray = scene.tray(task.goal)
    bottom = float(cube.position[2]) - S.CUBE_HALF_M
    on_tray = tray.contains(cube.position[:2]) and \
        abs(bottom - tray.height) < 0.005
    gripped = world.gripped(task.target)
    if on_tray and not gripped:  # placed: let go and rise
        return _action([0.0, 0.0, HOVER_M - p[2]], gripper=OPEN)
    if gripped:
        place_z = tray.height + S.CUBE_HALF_M + PLACE_CLEARANCE_M + \
            GRASP_DZ_M
        delta, above = _travel(p, tray.center, place_z, tol_xy=0.008)
        lowered = above and p[2] <= place_z + 0.004
        return _action(delta, gripper=OPEN if lowered else CLOSE)
    if e.held is not None:  # another cube in the fingers
        return _action([0.0, 0.0, 0.0], gripper=OPEN)
    yaw_error = S.quarter_turn_error(cube.yaw, e.yaw)
    grasp_z = float(cube.position[2]) + GRASP_DZ_M
    if abs(yaw_error) >= 0.05:  # turn first, at hover height
        delta, _ = _travel(p, cube.position[:2], HOVER_M)
        return _action(delta, yaw=yaw_error, gripper=OPEN)
    delta, above = _travel(p, cube.position[:2], grasp_z)
    at_grasp = above and abs(p[2] - grasp_z) < 0.005
    if at_grasp:
        shut_on_nothing = e.aperture < 0.15
        return _action(delta * 0.5, yaw=yaw_error,
                       gripper=OPEN if shut_on_nothing else CLOSE)
    return _action(delta, yaw=yaw_error, gripper=OPEN)
