"""Render: RGB (uint8) and depth (float32, metres) views of a Scene by ray
casting against boxes, in numpy.

Two cameras, as on a single-arm LIBERO robot:
- `head`: fixed, in front of the table (at -y) above it, looking down at
  the table at about 45 degrees; sees the table, the objects and the arm.
- `wrist_left`: on the gripper, 5 cm behind and 8 cm above the grasp point
  in the gripper's frame, looking at the fingertips; turns with the yaw.
  (The single arm's wrist camera goes in the server's wrist_left slot;
  wrist_right stays empty and the server masks it.)

Every object is a box (the table, the pad, the tray, cubes, fingers, palm
and arm) above the room's floor plane, shaded with one directional light.
RGB is rendered with k x k rays per pixel, averaged (k = 2 up to 64 x 64,
where objects are a few pixels wide, else 1); depth is the distance along
the camera's optical axis of the ray through each pixel centre, inf where
it hits nothing (for training targets: the server never sees it). Pure
functions; thread-safe.
"""

import dataclasses
import functools
import math

import numpy as np

from . import scene as S

VIEWS = ("head", "wrist_left")
HEAD_EYE_M = (0.0, -0.78, 0.72)
HEAD_TARGET_M = (0.0, -0.02, 0.0)
HEAD_FOV_DEG = 40.0
WRIST_OFFSET_M = (0.0, -0.05, 0.08)  # gripper frame, from the grasp point
WRIST_FOV_DEG = 75.0
ARM_TOP_M = 0.9
LIGHT = np.array([0.3, -0.5, 1.0]) / np.linalg.norm([0.3, -0.5, 1.0])

_TABLE_RGB = (165, 125, 85)
_FLOOR_RGB = (62, 62, 68)
_FINGER_RGB = (70, 70, 80)
_PALM_RGB = (110, 110, 120)
_ARM_RGB = (150, 150, 158)


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera: eye, orthonormal axes (right, down, forward) in the
    table frame, vertical field of view."""
    eye: np.ndarray
    right: np.ndarray
    down: np.ndarray
    forward: np.ndarray
    fov_deg: float

    @classmethod
    def look_at(cls, eye, target, up, fov_deg):
        eye = np.asarray(eye, float)
        forward = np.asarray(target, float) - eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(up, float))
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        return cls(eye, right, down, forward, fov_deg)

    def focal_px(self, size):
        return 0.5 * size / math.tan(math.radians(self.fov_deg) / 2)

    def intrinsics(self, size):
        """3x3 K for a size x size image (pixel centres at i + 0.5)."""
        f = self.focal_px(size)
        return np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])

    def rays(self, size, supersample=1):
        """-> (size*k, size*k, 3) unit directions, k = supersample."""
        c = _unit_camera_rays(size, supersample, self.fov_deg)
        return (c[..., 0:1] * self.right + c[..., 1:2] * self.down +
                c[..., 2:3] * self.forward)


@functools.lru_cache(maxsize=16)
def _unit_camera_rays(size, supersample, fov_deg):
    """Unit ray directions in the camera frame (right, down, forward), the
    same for every pose: computed once per image size."""
    n = size * supersample
    f = 0.5 * size / math.tan(math.radians(fov_deg) / 2) * supersample
    c = (np.arange(n) + 0.5 - n / 2) / f
    u, v = np.meshgrid(c, c)  # u right, v down
    d = np.stack([u, v, np.ones_like(u)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    d.setflags(write=False)
    return d


def head_camera():
    return Camera.look_at(HEAD_EYE_M, HEAD_TARGET_M, (0, 0, 1), HEAD_FOV_DEG)


def wrist_camera(scene):
    e = scene.effector
    c, s = math.cos(e.yaw), math.sin(e.yaw)
    ox, oy, oz = WRIST_OFFSET_M
    eye = e.position + np.array([c * ox - s * oy, s * ox + c * oy, oz])
    fingertips = e.position - np.array([0, 0, S.FINGER_REACH_M])
    up = np.array([-s, c, 0.0])  # the gripper's forward (+y) is image up
    return Camera.look_at(eye, fingertips, up, WRIST_FOV_DEG)


def camera(scene, view):
    if view == "head":
        return head_camera()
    if view == "wrist_left":
        return wrist_camera(scene)
    raise ValueError(f"view={view!r}; views are {VIEWS}")


# ---- the scene as boxes ------------------------------------------------------

def scene_boxes(scene, with_arm=True):
    """-> (centers (N,3), halves (N,3), yaws (N,), colors (N,3) floats);
    the floor below the table is not a box (see cast)."""
    boxes = [((0, 0, -0.025), (S.TABLE_HALF_M, S.TABLE_HALF_M, 0.025), 0,
              _TABLE_RGB)]
    for p in scene.pads:
        boxes.append(((*p.center, S.PAD_HEIGHT_M / 2),
                      (p.half, p.half, S.PAD_HEIGHT_M / 2), 0,
                      S.COLORS[p.name]))
    for t in scene.trays:
        boxes.append(((*t.center, t.height / 2), (t.half, t.half,
                                                  t.height / 2), 0,
                      S.COLORS["white"]))
    for c in scene.cubes:
        boxes.append((tuple(c.position), (S.CUBE_HALF_M,) * 3, c.yaw,
                      S.COLORS[c.name]))
    boxes.extend(_gripper_boxes(scene.effector, with_arm))
    centers, halves, yaws, colors = zip(*boxes)
    return (np.array(centers, float), np.array(halves, float),
            np.array(yaws, float), np.array(colors, float))


def cube_box_index(scene, cube_name):
    """The index of the named cube among scene_boxes(scene): after the
    table, the pads and the trays. KeyError naming the scene's cubes."""
    target = scene.cube(cube_name)
    cube = next(i for i, c in enumerate(scene.cubes) if c is target)
    return 1 + len(scene.pads) + len(scene.trays) + cube


def _gripper_boxes(e, with_arm):
    c, s = math.cos(e.yaw), math.sin(e.yaw)
    x, y, z = e.position
    spread = 0.006 + e.aperture * (S.FINGER_MAX_HALF_WIDTH_M - 0.006)
    out = []
    for side in (-1.0, 1.0):  # fingers along the gripper's x axis
        out.append(((x + side * spread * c, y + side * spread * s,
                     z + 0.005), (0.004, 0.009, 0.025), e.yaw, _FINGER_RGB))
    if with_arm:
        out.append(((x, y, z + 0.04), (0.05, 0.015, 0.01), e.yaw, _PALM_RGB))
        bottom = z + 0.05
        out.append(((x, y, (bottom + ARM_TOP_M) / 2),
                    (0.012, 0.012, (ARM_TOP_M - bottom) / 2), e.yaw,
                    _ARM_RGB))
    return out


# ---- ray casting -------------------------------------------------------------

FLOOR_Z_M = -0.75  # the room's floor: what rays that miss the table hit
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1)
                     for z in (-1, 1)], float)


def cast(cam, dirs, boxes):
    """Nearest hit of each ray of an (n, n) grid of directions from cam.eye.
    Each box is tested only against the rays inside its screen-space
    bounding rectangle. -> (t (n,n), inf where a ray hits nothing; box
    index (n,n), -1 for the floor)."""
    n = dirs.shape[0]
    dz = dirs[..., 2]
    with np.errstate(divide="ignore"):
        t_best = np.where(dz < -1e-9, (FLOOR_Z_M - cam.eye[2]) / dz, np.inf)
    index = np.full((n, n), -1)
    centers, halves, yaws, _ = boxes
    for i in range(len(yaws)):
        rows, cols = _screen_rect(cam, n, centers[i], halves[i], yaws[i])
        if rows.start >= rows.stop or cols.start >= cols.stop:
            continue
        t = _ray_box(cam.eye, dirs[rows, cols], centers[i], halves[i],
                     yaws[i])
        better = t < t_best[rows, cols]
        t_best[rows, cols][better] = t[better]  # views: writes through
        index[rows, cols][better] = i
    return t_best, index


def normals(cam, dirs, t, index, boxes):
    """Outward normal (n,n,3) at each ray's hit: the box face whose plane
    the hit point lies on (the floor's is +z)."""
    centers, halves, yaws, _ = boxes
    i = np.maximum(index, 0)
    hit = cam.eye + np.where(np.isfinite(t), t, 0.0)[..., None] * dirs
    rel = hit - centers[i]
    c, s = np.cos(yaws[i]), np.sin(yaws[i])
    local = np.stack([c * rel[..., 0] + s * rel[..., 1],
                      -s * rel[..., 0] + c * rel[..., 1], rel[..., 2]], -1)
    axis = (np.abs(local) / halves[i]).argmax(-1)
    face = np.where(axis[..., None] == np.arange(3), np.sign(local), 0.0)
    out = np.stack([c * face[..., 0] - s * face[..., 1],
                    s * face[..., 0] + c * face[..., 1], face[..., 2]], -1)
    out[index < 0] = (0.0, 0.0, 1.0)
    return out


def _screen_rect(cam, n, center, half, yaw):
    """Pixel rows and columns (slices of the n x n grid) the box can
    cover; the whole grid when part of it is behind the camera."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = _CORNERS * half
    pts = center + np.stack([c * local[:, 0] - s * local[:, 1],
                             s * local[:, 0] + c * local[:, 1],
                             local[:, 2]], -1)
    rel = pts - cam.eye
    depth = rel @ cam.forward
    if depth.min() <= 1e-3:
        return slice(0, n), slice(0, n)
    f = 0.5 * n / math.tan(math.radians(cam.fov_deg) / 2)
    u = f * (rel @ cam.right) / depth + n / 2
    v = f * (rel @ cam.down) / depth + n / 2
    return (slice(max(0, int(math.floor(v.min()))),
                  min(n, int(math.ceil(v.max())))),
            slice(max(0, int(math.floor(u.min()))),
                  min(n, int(math.ceil(u.max())))))


def _ray_box(eye, dirs, center, half, yaw):
    """Slab test of rays dirs (..., 3) from eye against one box. -> t
    (...), inf where missed."""
    # Elementwise, not matmul: a BLAS call here would wake OpenBLAS's
    # thread pool on every box and compete with the server for the cores.
    c, s = math.cos(yaw), math.sin(yaw)
    rel = eye - center
    o = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]])
    d = np.empty(dirs.shape)
    d[..., 0] = c * dirs[..., 0] + s * dirs[..., 1]
    d[..., 1] = c * dirs[..., 1] - s * dirs[..., 0]
    d[..., 2] = dirs[..., 2]
    d[np.abs(d) < 1e-12] = 1e-12
    inv = 1.0 / d
    t1 = (-half - o) * inv
    t2 = (half - o) * inv
    t_near = np.minimum(t1, t2).max(-1)
    t_far = np.maximum(t1, t2).min(-1)
    return np.where((t_far >= t_near) & (t_near > 1e-6), t_near, np.inf)


def _boxes_for(scene, view):
    # The wrist camera sits on the palm: it sees the fingers, not the arm.
    return scene_boxes(scene, with_arm=(view == "head"))


def _supersample(size):
    """Rays per pixel side: objects are a few pixels wide up to 64 x 64."""
    return 2 if size <= 64 else 1


def render_rgb(scene, view, size, supersample=None):
    """-> (size, size, 3) uint8."""
    if supersample is None:
        supersample = _supersample(size)
    cam = camera(scene, view)
    boxes = _boxes_for(scene, view)
    dirs = cam.rays(size, supersample)
    t, index = cast(cam, dirs, boxes)
    normal = normals(cam, dirs, t, index, boxes)
    shade = 0.55 + 0.45 * np.clip((normal * LIGHT).sum(-1), 0.0, 1.0)
    rgb = boxes[3][np.maximum(index, 0)] * shade[..., None]
    rgb[index < 0] = _FLOOR_RGB
    k = supersample
    rgb = rgb.reshape(size, k, size, k, 3).mean(axis=(1, 3))
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def render_depth(scene, view, size):
    """-> (size, size) float32 metres along the optical axis."""
    cam = camera(scene, view)
    dirs = cam.rays(size)
    t, _ = cast(cam, dirs, _boxes_for(scene, view))
    return (t * (dirs * cam.forward).sum(-1)).astype(np.float32)


def render_mask(scene, view, size, cube_name):
    """-> (size, size) float32, the fraction of each pixel's k x k rays
    (k as render_rgb's) that first hit the cube named cube_name: what the
    view shows of it. For training targets only."""
    k = _supersample(size)
    cam = camera(scene, view)
    box = cube_box_index(scene, cube_name)
    _, index = cast(cam, cam.rays(size, k), _boxes_for(scene, view))
    hit = index == box
    return hit.reshape(size, k, size, k).mean(axis=(1, 3)).astype(np.float32)


def render_views(scene, size, views=VIEWS, depth=False, supersample=None):
    """-> {view: rgb} (depth=False) or ({view: rgb}, {view: depth})."""
    rgb = {v: render_rgb(scene, v, size, supersample) for v in views}
    if not depth:
        return rgb
    return rgb, {v: render_depth(scene, v, size) for v in views}
