"""Scene: a kinematic tabletop with one top-down gripper, cubes, a flat
target pad and a raised tray.

Frame: metres, z up, the table top at z = 0 spanning x, y in
[-TABLE_HALF_M, TABLE_HALF_M]; the robot stands at -y, the head camera
looks at the table from there. The effector is a point (the grasp point
between the fingertips) with a yaw about z and a gripper aperture in [0, 1]
(1 = open). Cubes are axis-aligned in z with a yaw; pads are flat squares;
the tray is a low square box a cube can be placed on but not pushed onto.

Rules (deterministic, no randomness after construction):
- motion: the commanded delta is clipped per axis (MAX_STEP_M, MAX_YAW_RAD)
  and applied in substeps of at most SUBSTEP_M, so nothing tunnels;
- the fingertips sit FINGER_REACH_M below the grasp point and cannot enter
  the table, the tray or a cube, except that an open gripper whose yaw is
  aligned with a cube (within GRASP_YAW_TOL_RAD, modulo 90 degrees)
  straddles it;
- push: below a cube's top, the effector is a disc of radius PUSHER_RADIUS_M
  and a cube a disc of radius CUBE_HALF_M; the effector shoves overlapping
  cubes out along the line of centres (cubes shove cubes the same way); a
  cube is clipped to the table and cannot be pushed onto the tray;
- grasp: when the aperture crosses below 0.5 while closing, the nearest cube
  within GRASP_TOL_XY_M / GRASP_TOL_Z_M of the grasp point with an aligned
  yaw is held: it moves and turns with the effector;
- release: when the aperture rises to 0.5 or more, the held cube drops onto
  whatever is under its centre (tray, another cube, or the table).

A Scene is mutable and belongs to one thread; copy() for a snapshot,
to_dict() / from_dict() for a JSON round trip.
"""

import dataclasses
import math
from typing import List, Optional

import numpy as np

TABLE_HALF_M = 0.30
CUBE_HALF_M = 0.02
PAD_HALF_M = 0.05
PAD_HEIGHT_M = 0.002
TRAY_HALF_M = 0.06
TRAY_HEIGHT_M = 0.02
FINGER_REACH_M = 0.02  # fingertips below the grasp point
PUSHER_RADIUS_M = 0.012
FINGER_MAX_HALF_WIDTH_M = 0.04  # finger offset from the grasp point, open
WORKSPACE_HALF_M = 0.28  # effector x, y limit
WORKSPACE_TOP_M = 0.35  # effector z limit
MAX_STEP_M = 0.04  # per axis per tick
MAX_YAW_RAD = 0.3  # per tick
SUBSTEP_M = 0.005
GRIPPER_RATE = 0.4  # aperture change per tick
GRASP_TOL_XY_M = 0.015
GRASP_TOL_Z_M = 0.015
GRASP_YAW_TOL_RAD = 0.35

COLORS = {  # RGB of each named color, for rendering
    "red": (200, 40, 40), "blue": (40, 80, 210), "yellow": (225, 205, 40),
    "purple": (150, 60, 185), "green": (40, 175, 70), "white": (232, 232, 226),
}


def wrap_angle(a):
    """-> a in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def quarter_turn_error(target_yaw, yaw):
    """Signed yaw error to the nearest of target_yaw + k * 90 degrees, in
    [-pi/4, pi/4): a cube looks (and grasps) the same every quarter turn."""
    q = math.pi / 2
    return (target_yaw - yaw + q / 2) % q - q / 2


@dataclasses.dataclass
class Effector:
    position: np.ndarray  # (3,) grasp point, metres
    yaw: float = 0.0  # radians about z
    aperture: float = 1.0  # 1 open, 0 closed
    held: Optional[str] = None  # name of the held cube
    grasp_yaw_offset: float = 0.0  # held cube's yaw minus the effector's

    @property
    def is_open(self):
        return self.aperture >= 0.5


@dataclasses.dataclass
class Cube:
    name: str  # its color: "red", "blue", ...
    position: np.ndarray  # (3,) centre
    yaw: float = 0.0

    @property
    def top(self):
        return float(self.position[2]) + CUBE_HALF_M


@dataclasses.dataclass
class Pad:
    """A flat colored square on the table (a push target)."""
    name: str
    center: np.ndarray  # (2,)
    half: float = PAD_HALF_M

    def contains(self, xy, inset=0.0):
        d = np.abs(np.asarray(xy, float) - self.center)
        return bool(d.max() <= self.half - inset)


@dataclasses.dataclass
class Tray:
    """A low square box on the table (a place target)."""
    name: str
    center: np.ndarray  # (2,)
    half: float = TRAY_HALF_M
    height: float = TRAY_HEIGHT_M

    def contains(self, xy, inset=0.0):
        d = np.abs(np.asarray(xy, float) - self.center)
        return bool(d.max() <= self.half - inset)


@dataclasses.dataclass
class Scene:
    effector: Effector
    cubes: List[Cube]
    pads: List[Pad]
    trays: List[Tray]
    tick: int = 0

    # ---- lookup ----------------------------------------------------------

    def cube(self, name):
        for c in self.cubes:
            if c.name == name:
                return c
        raise KeyError(f"no cube {name!r}; the scene has "
                       f"{[c.name for c in self.cubes]}")

    def pad(self, name):
        return next(p for p in self.pads if p.name == name)

    def tray(self, name):
        return next(t for t in self.trays if t.name == name)

    def held_cube(self):
        e = self.effector
        return None if e.held is None else self.cube(e.held)

    def robot_state(self):
        """LIBERO's 8 entries: grasp point (3), axis-angle (3; the gripper
        points down and turns about z only, so [0, 0, yaw]), finger
        positions (2; +-half opening)."""
        e = self.effector
        w = e.aperture * FINGER_MAX_HALF_WIDTH_M
        return np.array([*e.position, 0.0, 0.0, e.yaw, w, -w], np.float32)

    # ---- geometry --------------------------------------------------------

    def support_height(self, xy, exclude=None):
        """Height a cube centred at xy rests on (its bottom face)."""
        height = 0.0
        for t in self.trays:
            if t.contains(xy):
                height = max(height, t.height)
        for c in self.cubes:
            if c.name == exclude or c.name == self.effector.held:
                continue
            if np.abs(c.position[:2] - xy).max() < 2 * CUBE_HALF_M * 0.9:
                height = max(height, c.top)
        return height

    def _straddles(self, cube):
        e = self.effector
        return e.is_open and abs(quarter_turn_error(cube.yaw, e.yaw)) < \
            GRASP_YAW_TOL_RAD

    def effector_floor(self, xy, below=None):
        """Lowest grasp-point height at xy: fingertips on the table, the
        tray, or (unless straddled) the top of a cube in `below` (default:
        all cubes); with a held cube, that cube on whatever is below it."""
        e = self.effector
        if e.held is not None:
            return self.support_height(xy, exclude=e.held) + CUBE_HALF_M
        floor = 0.0
        for t in self.trays:
            if t.contains(xy):
                floor = max(floor, t.height)
        for c in self.cubes if below is None else below:
            near = np.linalg.norm(c.position[:2] - xy) < \
                PUSHER_RADIUS_M + CUBE_HALF_M
            if near and not self._straddles(c):
                floor = max(floor, c.top)
        return floor + FINGER_REACH_M

    # ---- dynamics --------------------------------------------------------

    def step(self, action):
        """Applies one action [dx, dy, dz, drx, dry, drz, gripper]: deltas
        in metres / radians in the table frame (drx, dry are ignored: the
        gripper always points down); gripper > 0 closes, <= 0 opens."""
        a = np.asarray(action, dtype=np.float64).ravel()
        if a.size != 7 or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 7 finite floats, got {a}")
        e = self.effector
        delta = np.clip(a[:3], -MAX_STEP_M, MAX_STEP_M)
        e.yaw = wrap_angle(e.yaw + float(np.clip(a[5], -MAX_YAW_RAD,
                                                 MAX_YAW_RAD)))
        substeps = max(1, int(math.ceil(np.abs(delta).max() / SUBSTEP_M)))
        for _ in range(substeps):
            self._move(delta / substeps)
        self._actuate_gripper(closing=a[6] > 0)
        self._settle()
        self.tick += 1

    def _move(self, delta):
        """One substep. Cubes whose top the fingertips were above before it
        are floors (the gripper lands on them); the others, obstacles it
        shoves."""
        e = self.effector
        fingertip_z = e.position[2] - FINGER_REACH_M
        below = [c for c in self.cubes if fingertip_z >= c.top - 1e-9]
        p = e.position + delta
        p[:2] = np.clip(p[:2], -WORKSPACE_HALF_M, WORKSPACE_HALF_M)
        p[2] = min(p[2], WORKSPACE_TOP_M)
        if e.held is None:
            below_ids = {id(c) for c in below}
            beside = [c for c in self.cubes if id(c) not in below_ids]
            p[:2] = self._push(p[:2], beside)
        p[2] = max(p[2], self.effector_floor(p[:2], below))
        e.position = p
        held = self.held_cube()
        if held is not None:
            held.position = p.copy()

    def _push(self, xy, obstacles):
        """Shoves the obstacle cubes the effector disc overlaps; -> the
        effector's xy, moved back where a blocked cube stops it."""
        xy = xy.copy()
        contact = PUSHER_RADIUS_M + CUBE_HALF_M
        for c in obstacles:
            if self._straddles(c):
                continue
            d = c.position[:2] - xy
            dist = float(np.linalg.norm(d))
            if dist >= contact:
                continue
            u = d / dist if dist > 1e-9 else np.array([0.0, 1.0])
            c.position[:2] = xy + u * contact
            self._resolve_cube(c, depth=0)
            d = c.position[:2] - xy
            if float(np.linalg.norm(d)) < contact:  # blocked: effector stops
                xy = c.position[:2] - u * contact
        return xy

    def _resolve_cube(self, cube, depth):
        """Keeps a shoved cube on the table, off the tray's sides, and out of
        the cubes beside it (which it shoves in turn, a few levels deep)."""
        limit = TABLE_HALF_M - CUBE_HALF_M
        cube.position[:2] = np.clip(cube.position[:2], -limit, limit)
        for t in self.trays:
            if cube.position[2] - CUBE_HALF_M >= t.height - 1e-9:
                continue
            rel = cube.position[:2] - t.center
            reach = t.half + CUBE_HALF_M
            if np.abs(rel).max() < reach:
                axis = int(np.argmax(np.abs(rel)))
                rel[axis] = math.copysign(reach, rel[axis] or 1.0)
                cube.position[:2] = t.center + rel
        if depth >= 3:
            return
        for other in self.cubes:
            if other is cube or other.name == self.effector.held:
                continue
            if abs(other.position[2] - cube.position[2]) >= CUBE_HALF_M:
                continue
            d = other.position[:2] - cube.position[:2]
            dist = float(np.linalg.norm(d))
            if dist < 2 * CUBE_HALF_M:
                u = d / dist if dist > 1e-9 else np.array([1.0, 0.0])
                other.position[:2] = cube.position[:2] + u * 2 * CUBE_HALF_M
                self._resolve_cube(other, depth + 1)

    def _actuate_gripper(self, closing):
        e = self.effector
        was_open = e.is_open
        target = 0.0 if closing else 1.0
        step = float(np.clip(target - e.aperture, -GRIPPER_RATE,
                             GRIPPER_RATE))
        e.aperture = float(np.clip(e.aperture + step, 0.0, 1.0))
        if e.held is not None and e.is_open:
            self._release()
        elif e.held is None and was_open and not e.is_open:
            self._try_grasp()

    def _try_grasp(self):
        e = self.effector
        best, best_dist = None, None
        for c in self.cubes:
            dxy = float(np.linalg.norm(c.position[:2] - e.position[:2]))
            dz = abs(float(c.position[2] - e.position[2]))
            aligned = abs(quarter_turn_error(c.yaw, e.yaw)) < \
                GRASP_YAW_TOL_RAD
            if dxy < GRASP_TOL_XY_M and dz < GRASP_TOL_Z_M and aligned:
                if best is None or dxy < best_dist:
                    best, best_dist = c, dxy
        if best is not None:
            e.held = best.name
            e.grasp_yaw_offset = wrap_angle(best.yaw - e.yaw)
            best.position = e.position.copy()

    def _release(self):
        cube = self.held_cube()
        self.effector.held = None
        cube.position[2] = self.support_height(cube.position[:2],
                                               exclude=cube.name) + CUBE_HALF_M

    def _settle(self):
        """Held cube turns with the effector; free cubes rest on what is
        under them (a cube shoved off the tray or off another cube falls)."""
        e = self.effector
        held = self.held_cube()
        if held is not None:
            held.yaw = wrap_angle(e.yaw + e.grasp_yaw_offset)
        for c in sorted(self.cubes, key=lambda c: c.position[2]):
            if c is held:
                continue
            c.position[2] = self.support_height(c.position[:2],
                                                exclude=c.name) + CUBE_HALF_M

    # ---- copies ----------------------------------------------------------

    def copy(self):
        return Scene.from_dict(self.to_dict())

    def to_dict(self):
        e = self.effector
        return {
            "tick": self.tick,
            "effector": {"position": [float(v) for v in e.position],
                         "yaw": float(e.yaw), "aperture": float(e.aperture),
                         "held": e.held,
                         "grasp_yaw_offset": float(e.grasp_yaw_offset)},
            "cubes": [{"name": c.name,
                       "position": [float(v) for v in c.position],
                       "yaw": float(c.yaw)} for c in self.cubes],
            "pads": [{"name": p.name, "center": [float(v) for v in p.center],
                      "half": p.half} for p in self.pads],
            "trays": [{"name": t.name, "center": [float(v) for v in t.center],
                       "half": t.half, "height": t.height}
                      for t in self.trays],
        }

    @classmethod
    def from_dict(cls, d):
        e = d["effector"]
        scene = cls(
            effector=Effector(np.array(e["position"], float), e["yaw"],
                              e["aperture"], e.get("held"),
                              e.get("grasp_yaw_offset", 0.0)),
            cubes=[Cube(c["name"], np.array(c["position"], float), c["yaw"])
                   for c in d["cubes"]],
            pads=[Pad(p["name"], np.array(p["center"], float), p["half"])
                  for p in d["pads"]],
            trays=[Tray(t["name"], np.array(t["center"], float), t["half"],
                        t["height"]) for t in d["trays"]],
            tick=d.get("tick", 0))
        return scene
