"""Random observations for the tests: RGB8 views and a robot state, from a
seed."""

import numpy as np

VIEWS = ("head", "wrist_left", "wrist_right")


def observation(seed, size=32, views=VIEWS, state_scale=2.0):
    rng = np.random.default_rng(seed)
    images = {v: rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
              for v in VIEWS}
    state = (rng.normal(size=8) * state_scale).astype(np.float32)
    return {v: images[v] for v in views}, state


def libero_observation(seed, size=32, prompt="open the drawer",
                       wrist=True):
    """An observation as openpi's LIBERO example sends it (HxWx3 uint8
    views, an 8-d float32 state, the prompt); the views and state are
    observation(seed)'s head and wrist_left, so a gRPC request can carry
    the same ones."""
    images, state = observation(seed, size, views=("head", "wrist_left"))
    obs = {"observation/image": images["head"], "observation/state": state,
           "prompt": prompt}
    if wrist:
        obs["observation/wrist_image"] = images["wrist_left"]
    return obs, images, state


def aloha_observation(seed, size=32, prompt="fold the towel"):
    """An observation as openpi's ALOHA example sends it: "images" maps
    camera names to 3xHxW uint8, "state" 14 floats. -> (obs, the same
    views as HxWx3 by slot, state)."""
    rng = np.random.default_rng(seed)
    hwc = {slot: rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
           for slot in VIEWS}
    cameras = {"cam_high": "head", "cam_left_wrist": "wrist_left",
               "cam_right_wrist": "wrist_right"}
    state = rng.normal(size=14).astype(np.float32)
    obs = {"images": {cam: np.ascontiguousarray(hwc[slot].transpose(2, 0, 1))
                      for cam, slot in cameras.items()},
           "state": state, "prompt": prompt}
    return obs, hwc, state
